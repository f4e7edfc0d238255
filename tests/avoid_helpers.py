"""Shared builders for the avoidance tests: ground-truth tracks, paths, ego states."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from companion.avoid.cpa import threats
from companion.avoid.path import PathBatch
from companion.batch import EgoBatch, TrackBatch
from companion.config import AvoidanceConfig

# One obstacle: (x, y, vx, vy, diameter)
Obstacle = tuple[float, float, float, float, float]


def truth_tracks(lanes: Sequence[Sequence[Obstacle]], k: int = 4,
                 ids: Sequence[Sequence[int]] | None = None,
                 confirmed: bool = True) -> TrackBatch:
    """A TrackBatch holding the given obstacles exactly (ground truth), one list per lane."""
    b = len(lanes)
    x = np.zeros((b, k, 4))
    dia = np.full((b, k), np.nan)
    act = np.zeros((b, k), dtype=bool)
    tid = np.full((b, k), -1, dtype=np.int64)
    for i, obstacles in enumerate(lanes):
        for j, (ox, oy, vx, vy, d) in enumerate(obstacles):
            x[i, j] = [ox, vx, oy, vy]
            dia[i, j] = d
            act[i, j] = True
            tid[i, j] = ids[i][j] if ids is not None else j
    return TrackBatch(x=x, P=np.tile(np.eye(4), (b, k, 1, 1)), active=act,
                      confirmed=act & confirmed, diameter=dia, track_id=tid,
                      last_update=np.zeros((b, k)))


def ego(pos: Sequence[Sequence[float]], heading_deg: Sequence[float],
        speed: Sequence[float] | float = 12.0) -> EgoBatch:
    b = len(pos)
    return EgoBatch(pos=np.asarray(pos, dtype=float),
                    heading=np.radians(np.asarray(heading_deg, dtype=float)),
                    speed=np.broadcast_to(np.asarray(speed, dtype=float), (b,)).copy())


def path(*lanes: Sequence[Sequence[float]]) -> PathBatch:
    """A PathBatch from per-lane waypoint lists (padded with the last waypoint)."""
    w = max(len(p) for p in lanes)
    wp = np.array([list(p) + [p[-1]] * (w - len(p)) for p in lanes], dtype=float)
    return PathBatch(wp, np.array([len(p) for p in lanes], dtype=np.int64))


def cpa(dp: Sequence[float], dv: Sequence[float]) -> tuple[float, float]:
    """(t_cpa, d_cpa) of one relative position Δp and velocity Δv from ``cpa.threats`` (what
    guidance calls): a UAV at rest at the origin and a track at Δp moving at Δv."""
    tr = truth_tracks([[(float(dp[0]), float(dp[1]), float(dv[0]), float(dv[1]), 0.0)]], k=1)
    thr = threats(ego([[0.0, 0.0]], [0.0], 0.0), tr, AvoidanceConfig(), 120.0)
    return float(thr.t_cpa[0, 0]), float(thr.d_cpa[0, 0])


def closest_point(path: PathBatch, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest point of each lane's polyline to ``pos`` (B, 2): (point, distance, leg index).

    Zero-length legs are handled (their closest point is the waypoint); a one-waypoint
    path is that point. A test measure (the "back on the path" checks): the guidance
    itself never needs it, so it lives here, not in companion/avoid/path.py.
    """
    wp = path.waypoints
    if wp.shape[1] == 1:
        pt = wp[:, 0]
        return pt, np.hypot(*(pos - pt).T), np.zeros(path.size, dtype=np.int64)
    a = wp[:, :-1]
    real = np.arange(wp.shape[1] - 1)[None, :] < (path.n_waypoints - 1)[:, None]
    ab = np.where(real[..., None], wp[:, 1:] - a, 0.0)  # padding legs collapse to a point
    ab2 = np.einsum("bwi,bwi->bw", ab, ab)
    u = np.einsum("bwi,bwi->bw", pos[:, None, :] - a, ab) / np.maximum(ab2, 1e-12)
    pts = a + u.clip(0.0, 1.0)[..., None] * ab
    dist = np.hypot(*(pos[:, None, :] - pts).transpose(2, 0, 1))
    dist = np.where(real | (np.arange(wp.shape[1] - 1) == 0)[None, :], dist, np.inf)
    k = np.argmin(dist, axis=1)
    lanes = np.arange(path.size)
    return pts[lanes, k], dist[lanes, k], k
