"""Typed measurements: what every driver emits and what fusion consumes.

The flow is one way: bytes --codec--> ``Return``/``Scan`` --fusion--> tracks. Each
measurement carries its sensor id, its timestamp (the companion's monotonic clock, in
seconds, stamped by the shell; the core never reads a clock) and its own noise.

Angles are radians, counter-clockwise from the sensor boresight (ENU convention of
``docs/maths.md``). A sector-only sensor (a µSharp Patch radar) reports the sector
centre as bearing and a bearing σ from the sector width.

"No return" is never a distance: drivers map lost-signal and out-of-range encodings to
``range_m = None`` (``Return``) or NaN (``Scan``), and count them in their health.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Return:
    """One range (and bearing) detection from one sensor at one instant."""

    sensor_id: str
    t: float
    range_m: float | None  # None: no return (lost signal, beyond range)
    bearing_rad: float = 0.0
    sigma_range_m: float = 0.0
    sigma_bearing_rad: float = 0.0
    snr: float | None = None
    radial_speed_mps: float | None = None  # + away from the sensor (T-79)
    target_id: int | None = None

    def __post_init__(self) -> None:
        if self.range_m is not None and not (math.isfinite(self.range_m) and self.range_m >= 0):
            raise ValueError(
                f"range_m must be None or a finite distance >= 0, got {self.range_m!r}")


@dataclass(frozen=True)
class Scan:
    """A set of returns of one sensor taken as one look (a LIDAR sweep, a radar frame).

    ``bearings_rad`` and ``ranges_m`` have the same length; NaN range = no return at that
    bearing. ``t`` is the time of the last sample (the scan is treated as instantaneous,
    as the study does).
    """

    sensor_id: str
    t: float
    bearings_rad: np.ndarray
    ranges_m: np.ndarray
    sigma_range_m: float
    sigma_bearing_rad: float
    snr: np.ndarray | None = None
    radial_speed_mps: np.ndarray | None = None
    target_ids: np.ndarray | None = None
    meta: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        b = np.asarray(self.bearings_rad, dtype=float)
        r = np.asarray(self.ranges_m, dtype=float)
        if b.shape != r.shape or b.ndim != 1:
            raise ValueError(f"bearings {b.shape} and ranges {r.shape} must be equal 1-D shapes")
        object.__setattr__(self, "bearings_rad", b)
        object.__setattr__(self, "ranges_m", r)

    @classmethod
    def from_returns(cls, sensor_id: str, t: float, returns: list[Return],
                     sigma_range_m: float, sigma_bearing_rad: float) -> Scan:
        """Bundle single returns (e.g. one radar frame) as a scan."""
        return cls(
            sensor_id=sensor_id, t=t,
            bearings_rad=np.array([r.bearing_rad for r in returns], dtype=float),
            ranges_m=np.array([np.nan if r.range_m is None else r.range_m for r in returns]),
            sigma_range_m=sigma_range_m, sigma_bearing_rad=sigma_bearing_rad,
            snr=np.array([np.nan if r.snr is None else r.snr for r in returns]),
        )
