"""The global path: waypoints per lane, waypoint switching, closest point.

The attractive field (fields.py) pulls towards the *current* waypoint P_c and along the
leg to the next one P_n (math.md (e)). The current waypoint advances when the aircraft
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

import numpy as np

from companion.config import Config

_TINY = 1e-12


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
    def _flat(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, lane base offset): flat copies for ``take``, which is ~10x faster than
        2-D fancy indexing in the per-step hot path."""
        w = self.waypoints.shape[1]
        return (np.ascontiguousarray(self.waypoints[..., 0]).ravel(),
                np.ascontiguousarray(self.waypoints[..., 1]).ravel(),
                np.arange(self.size, dtype=np.int64) * w)

    def at(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of waypoint ``index`` (B,) of each lane (the caller keeps it in range)."""
        fx, fy, base = self._flat
        flat = base + index
        return fx.take(flat), fy.take(flat)


def waypoint_radius(cfg: Config, speed: np.ndarray) -> np.ndarray:
    """R_wp per lane: the configured value, else max(R_s, V/ω_max) (the turn radius)."""
    if cfg.avoidance.waypoint_radius_m is not None:
        return np.full(np.shape(speed), cfg.avoidance.waypoint_radius_m)
    return np.maximum(cfg.avoidance.r_s_m, speed / cfg.airframe.max_yaw_rate_rad_s)


def legs(path: PathBatch, index: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(P_c x, y, P_n x, y, has_next) for the current index (B,); P_n = P_c at the last one.

    Components, not (B, 2) stacks: this runs every guidance step.
    """
    last = path.last
    pcx, pcy = path.at(index)
    pnx, pny = path.at(np.minimum(index + 1, last))
    return pcx, pcy, pnx, pny, index < last


def advance(path: PathBatch, index: np.ndarray, pos: np.ndarray,
            r_wp: np.ndarray) -> np.ndarray:
    """The new current-waypoint index (B,) after at most one switch (see module doc)."""
    last = path.last
    pcx, pcy = path.at(index)
    qx, qy = path.at(np.maximum(index - 1, 0))
    tx, ty = pcx - pos[:, 0], pcy - pos[:, 1]
    reached = tx * tx + ty * ty < r_wp * r_wp
    # Passed: beyond P_c along the incoming leg (only defined from the second waypoint on).
    passed = (index > 0) & ((pcx - qx) * tx + (pcy - qy) * ty < 0.0)
    return np.where((reached | passed) & (index < last), index + 1, index)


def closest_point(path: PathBatch, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest point of each lane's polyline to ``pos`` (B, 2): (point, distance, leg index).

    Zero-length legs are handled (their closest point is the waypoint); a one-waypoint
    path is that point. Used for cross-track error and the "back on the path" checks.
    """
    wp = path.waypoints
    if wp.shape[1] == 1:
        pt = wp[:, 0]
        return pt, np.hypot(*(pos - pt).T), np.zeros(path.size, dtype=np.int64)
    a = wp[:, :-1]
    real = np.arange(wp.shape[1] - 1)[None, :] < (path.n_waypoints - 1)[:, None]
    ab = np.where(real[..., None], wp[:, 1:] - a, 0.0)  # padding legs collapse to a point
    ab2 = np.einsum("bwi,bwi->bw", ab, ab)
    u = np.einsum("bwi,bwi->bw", pos[:, None, :] - a, ab) / np.maximum(ab2, _TINY)
    pts = a + u.clip(0.0, 1.0)[..., None] * ab
    dist = np.hypot(*(pos[:, None, :] - pts).transpose(2, 0, 1))
    dist = np.where(real | (np.arange(wp.shape[1] - 1) == 0)[None, :], dist, np.inf)
    k = np.argmin(dist, axis=1)
    lanes = np.arange(path.size)
    return pts[lanes, k], dist[lanes, k], k
