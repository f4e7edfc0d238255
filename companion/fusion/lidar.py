"""LIDAR / laser circle model of Fayad & Cherfaoui 2007 (docs/maths.md (a), docs/model.md §3).

A scan is cut into clusters of consecutive returns with an adaptive breakpoint
(Borges & Aldon), and each cluster is read as the front half of a circle: the segment between
its first and last points is the diameter, its midpoint the centre. A fixed single-beam
laser is the one-point case. Everything is in the sensor frame; ``detections.py`` rotates
the result into the world.

Batched over lanes: ``ranges`` (B, N) with NaN for "no return". A lane yields at most N
clusters, so the outputs have the fixed shape (B, N): cluster c of lane b sits in column c,
``valid`` marks the columns that hold a cluster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.fusion.conversions import polar_to_cartesian


@dataclass(frozen=True)
class Circles:
    """Circle detections in the sensor frame, one per column (first clusters first)."""

    centre: np.ndarray  # (B, N, 2) m
    R: np.ndarray  # (B, N, 2, 2) m², covariance of the centre
    diameter: np.ndarray  # (B, N) m
    valid: np.ndarray  # (B, N) bool


def breaks(points: np.ndarray, ranges: np.ndarray, bearings: np.ndarray, valid: np.ndarray,
           sigma_r: float, lam: float) -> np.ndarray:
    """(B, N−1) True where returns j and j+1 belong to different clusters.

    Split when either is missing (a gap) or the adaptive breakpoint of Borges & Aldon
    (2004) is exceeded: ‖p_{j+1} − p_j‖ > 3σ_r + min(r_j, r_{j+1})·sin Δφ / sin(λ − Δφ).
    λ is the most grazing surface angle still read as one surface. docs/maths.md's Dietmayer
    form C1 = √(2(1 − cos Δφ)) is the λ → 90° limit, which splits every circle near its
    tangent points (docs/fusion.md); λ = 10° keeps a circle whole at any distance.
    """
    dphi = np.abs(np.diff(bearings, axis=-1))
    if np.any(dphi >= lam):
        raise ValueError(f"LIDAR breakpoint angle {lam!r} rad must exceed the beam step")
    c1 = np.sin(dphi) / np.sin(lam - dphi)
    gap = np.hypot(points[:, 1:, 0] - points[:, :-1, 0], points[:, 1:, 1] - points[:, :-1, 1])
    with np.errstate(invalid="ignore"):
        far = gap > 3.0 * sigma_r + c1 * np.fmin(ranges[:, 1:], ranges[:, :-1])
    return far | ~(valid[:, 1:] & valid[:, :-1])


def extract_circles(ranges: np.ndarray, bearings: np.ndarray, sigma_r: float, sigma_a: float,
                    single_width: float, min_diameter: float,
                    breakpoint_lambda: float = math.radians(10.0)) -> Circles:
    """Circles from a batch of scans.

    ``bearings`` (N,) or (B, N), ascending, rad in the sensor frame. A one-point cluster
    (and so every fixed-laser return) gets D = max(r·``single_width``, ``min_diameter``),
    ``single_width`` being the beam step (LIDAR) or the beam divergence (fixed laser).
    The centre covariance is (R_lin(first) + R_lin(last))/4, the mean of two independent
    end points, or R_lin itself for one point (the same point is not independent of itself).
    """
    ranges = np.asarray(ranges, dtype=float)
    if ranges.ndim != 2:
        raise ValueError(f"ranges must be (B, N), got shape {ranges.shape}")
    B, N = ranges.shape
    bearings = np.broadcast_to(np.asarray(bearings, dtype=float), (B, N))
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(ranges) & (ranges > 0.0)
    r = np.where(valid, ranges, np.nan)
    pts, R_lin = polar_to_cartesian(r, bearings, sigma_r, sigma_a, "standard")
    if N == 1:
        first = last = np.zeros((B, 1), dtype=np.int64)
        out_valid = valid
    else:
        split = breaks(pts, r, bearings, valid, sigma_r, breakpoint_lambda)
        edge = np.ones((B, 1), dtype=bool)
        start = valid & np.concatenate([edge, split], axis=1)
        end = valid & np.concatenate([split, edge], axis=1)
        first = np.zeros((B, N), dtype=np.int64)
        last = np.zeros((B, N), dtype=np.int64)
        # The c-th start and the c-th end of a lane bound its c-th cluster.
        bs, js = np.nonzero(start)
        first[bs, np.cumsum(start, axis=1)[bs, js] - 1] = js
        be, je = np.nonzero(end)
        last[be, np.cumsum(end, axis=1)[be, je] - 1] = je
        out_valid = np.arange(N)[None, :] < start.sum(axis=1)[:, None]
    lane = np.arange(B)[:, None]
    pf, pl = pts[lane, first], pts[lane, last]
    single = first == last
    with np.errstate(invalid="ignore"):
        chord = np.hypot(pl[..., 0] - pf[..., 0], pl[..., 1] - pf[..., 1])
        spot = np.maximum(r[lane, first] * single_width, min_diameter)
    diameter = np.where(single, spot, chord)
    R = np.where(single[..., None, None], R_lin[lane, first],
                 0.25 * (R_lin[lane, first] + R_lin[lane, last]))
    centre = 0.5 * (pf + pl)
    keep = out_valid[..., None]
    return Circles(centre=np.where(keep, centre, 0.0),
                   R=np.where(keep[..., None], R, np.eye(2)),
                   diameter=np.where(out_valid, diameter, np.nan), valid=out_valid)
