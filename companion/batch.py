"""Batch-axis array types that cross the pure core's boundaries.

Every array has a leading batch axis B: 1 on the aircraft, every (scenario x layout)
lane in the fast-time simulator. Lane k of any core function depends only on lane k of
its inputs, so running lane k alone gives bit-for-bit the same result (tested).

World frame: local ENU-style 2-D, metres, x east, y north, angles CCW from +x in
radians. Tracks have a fixed capacity K per lane; unused slots have ``active = False``
and their other fields are don't-care (kept finite).

These are plain dataclasses of numpy arrays; the core functions return new instances
rather than mutating their inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class EgoBatch:
    """Own-ship state per lane (from the autopilot over MAVLink, or the simulator)."""

    pos: np.ndarray  # (B, 2) m
    heading: np.ndarray  # (B,) rad, course over ground
    speed: np.ndarray  # (B,) m/s

    @cached_property
    def heading_unit(self) -> tuple[np.ndarray, np.ndarray]:
        """(cos ψ, sin ψ), each (B,): worked out once per EgoBatch, which fusion and
        guidance share in a step (arrays are never changed in place, so it cannot go
        stale)."""
        return np.cos(self.heading), np.sin(self.heading)

    @property
    def vel(self) -> np.ndarray:
        """(B, 2) ground velocity."""
        return self.speed[:, None] * np.stack(self.heading_unit, -1)

    @property
    def size(self) -> int:
        return self.pos.shape[0]


@dataclass(frozen=True)
class SensorFrameBatch:
    """One sensor's look for every lane at one time step, in the sensor's polar frame.

    ``ranges`` (B, N): NaN = no return. ``bearings`` (N,) or (B, N), radians CCW from the
    sensor boresight. ``fresh`` (B,) marks lanes where this sensor produced a new look this
    step (sensors run at their own rates). ``mount_yaw`` is from the layout, per lane (B,)
    because the optimiser batches different layouts. ``t`` is when the look was measured
    (s, the shell's monotonic clock, from the driver's ``Return.t``/``Scan.t``); None (the
    simulators) means at the step's own time.
    """

    kind: str  # "laser" | "lidar" | "radar"
    sensor_index: int  # position in the layout (0..S-1), used for per-sensor fusion weights
    ranges: np.ndarray
    bearings: np.ndarray
    mount_yaw: np.ndarray  # (B,)
    sigma_r: float
    sigma_a: float
    fresh: np.ndarray  # (B,) bool
    t: float | None = None


@dataclass(frozen=True)
class TrackBatch:
    """Confirmed-or-tentative obstacle tracks, K slots per lane.

    ``x`` is [x, vx, y, vy] (filterpy's order_by_dim layout), ``P`` its covariance.
    ``track_id`` is unique per lane for the life of the track (-1 in free slots).
    """

    x: np.ndarray  # (B, K, 4)
    P: np.ndarray  # (B, K, 4, 4)
    active: np.ndarray  # (B, K) bool
    confirmed: np.ndarray  # (B, K) bool
    diameter: np.ndarray  # (B, K) m, filtered (Eq. 1)
    track_id: np.ndarray  # (B, K) int64
    last_update: np.ndarray  # (B, K) s

    @property
    def pos(self) -> np.ndarray:
        return self.x[..., [0, 2]]

    @property
    def vel(self) -> np.ndarray:
        return self.x[..., [1, 3]]


@dataclass(frozen=True)
class Guidance:
    """What avoidance commands, per lane: the typed guidance record."""

    course: np.ndarray  # (B,) rad, commanded course over ground
    turn_rate: np.ndarray  # (B,) rad/s, limited by ω_max
    roll: np.ndarray  # (B,) rad, coordinated-turn bank φ = atan(ωV/g)
    engaged: np.ndarray  # (B,) bool, a repulsive field is acting
    track_id: np.ndarray  # (B,) int64, track driving the manoeuvre, -1 if none
