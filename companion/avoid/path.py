"""The global path: waypoints per lane, waypoint switching, closest point.

The attractive field (fields.py) pulls towards the *current* waypoint P_c and along the
leg to the next one P_n (docs/maths.md (e)). The current waypoint advances when the aircraft
comes within R_wp of it, or when it has passed the line through P_c square to the leg it
is flying (an avoidance manoeuvre can push it wide of the R_wp circle; without the
second rule it would turn back to hit a waypoint it no longer needs). At most one switch
happens per guidance step, which is enough because steps are much shorter than legs.

Lanes have different numbers of waypoints: ``waypoints`` is padded to a common W and
``n_waypoints`` says how many are real.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from companion.avoid.fields import unit_xy
from companion.config import Config


@dataclass(frozen=True)
class PathBatch:
    """Global path per lane: ``waypoints`` (B, W, 2) m, ``n_waypoints`` (B,) in [1, W]."""

    waypoints: np.ndarray
    n_waypoints: np.ndarray

    def __post_init__(self) -> None:
        wp, n = self.waypoints, self.n_waypoints
        if wp.ndim != 3 or wp.shape[-1] != 2 or wp.shape[1] < 1:
            raise ValueError(f"waypoints must be (B, W>=1, 2), got {wp.shape}")
        if n.shape != (wp.shape[0],) or not np.issubdtype(n.dtype, np.integer):
            raise ValueError(f"n_waypoints must be an integer array of shape ({wp.shape[0]},)")
        if np.any(n < 1) or np.any(n > wp.shape[1]):
            raise ValueError(f"n_waypoints must lie in [1, {wp.shape[1]}], got {n}")
        if not np.all(np.isfinite(wp)):
            raise ValueError("waypoints must be finite (pad unused slots with any finite value)")

    @property
    def size(self) -> int:
        return self.waypoints.shape[0]

    @cached_property
    def last(self) -> np.ndarray:
        """(B,) index of each lane's last waypoint."""
        return self.n_waypoints.astype(np.int64) - 1

    @cached_property
    def _table(self) -> tuple[np.ndarray, ...]:
        """Per-waypoint flat (B·W,) arrays, computed once per path and read with ``take``
        (~10x cheaper than 2-D fancy indexing in the per-step hot path):
        x, y; the unit leg to the next waypoint (0 at the last one and on zero-length
        legs); the incoming leg vector (0 at the first); has-next; and the lane offsets.
        """
        wp = self.waypoints
        b, w = wp.shape[:2]
        real = np.arange(w)[None, :] < self.last[:, None]  # waypoint j has a next one
        nxt = np.concatenate([wp[:, 1:], wp[:, -1:]], axis=1) - wp
        nxt = np.where(real[..., None], nxt, 0.0)
        lx, ly, _ = unit_xy(nxt[..., 0], nxt[..., 1], 0.0, 0.0)
        inc = np.concatenate([np.zeros((b, 1, 2)), nxt[:, :-1]], axis=1)
        return (*(np.ascontiguousarray(a).ravel() for a in
                  (wp[..., 0], wp[..., 1], lx, ly, inc[..., 0], inc[..., 1], real)),
                np.arange(b, dtype=np.int64) * w)


def waypoint_radius(cfg: Config, speed: np.ndarray) -> np.ndarray:
    """R_wp per lane: the configured value, else max(R_s, V/ω_max) (the turn radius)."""
    if cfg.avoidance.waypoint_radius_m is not None:
        return np.full(np.shape(speed), cfg.avoidance.waypoint_radius_m)
    return np.maximum(cfg.avoidance.r_s_m, speed / cfg.airframe.max_yaw_rate_rad_s)


class Leg(NamedTuple):
    """The current leg per lane (B,): waypoint P_c (``x``, ``y``), the unit leg P_c → P_n
    (``ux``, ``uy``; 0 at the last waypoint) and whether P_n exists (``has_next``)."""

    x: np.ndarray
    y: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    has_next: np.ndarray


def legs(path: PathBatch, index: np.ndarray) -> Leg:
    """The ``Leg`` at the current waypoint index (B,).

    Components, not (B, 2) stacks: this runs every guidance step.
    """
    x, y, lx, ly, _, _, real, base = path._table
    flat = base + index
    return Leg(x.take(flat), y.take(flat), lx.take(flat), ly.take(flat), real.take(flat))


def advance(path: PathBatch, index: np.ndarray, pos: np.ndarray,
            r_wp: np.ndarray) -> np.ndarray:
    """The new current-waypoint index (B,) after at most one switch (see module doc)."""
    x, y, _, _, ix, iy, real, base = path._table
    flat = base + index
    tx, ty = x.take(flat) - pos[:, 0], y.take(flat) - pos[:, 1]
    reached = tx * tx + ty * ty < r_wp * r_wp
    # Passed: beyond P_c along the incoming leg (zero, so never, at the first waypoint).
    passed = ix.take(flat) * tx + iy.take(flat) * ty < 0.0
    return np.where((reached | passed) & real.take(flat), index + 1, index)
