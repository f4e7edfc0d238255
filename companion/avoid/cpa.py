"""Collision detection at the closest point of approach (docs/maths.md (d), Albaker & Rahim 2010).

Both bodies are projected at constant velocity. With Δp = p_o − p_u and Δv = v_o − v_u,
t_cpa = −(Δp·Δv)/‖Δv‖² and d_cpa = ‖Δp + Δv t_cpa‖. t_cpa is *not* clamped (it is
negative when the bodies diverge: DAIDALUS's ``actual_tcpa``); the conflict test decides
what a negative value means. Swapping the two bodies flips both Δp and Δv, so t_cpa and
d_cpa are unchanged, as they are under any rotation or translation of the frame.

Everything is vectorised over the leading (lane, track-slot) axes; the tracker's K slots
are one array, never a loop. d_cpa is evaluated as ‖Δp + Δv t_cpa‖ (the expanded
√(‖Δp‖² − (Δp·Δv)²/‖Δv‖²) is cheaper but loses ~1e-8 of the range to cancellation).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from companion.batch import EgoBatch, TrackBatch
from companion.config import AvoidanceConfig
from companion.rowwise import any_k, first_k, min_k

# ‖Δv‖² below this (m²/s²) counts as "no relative motion": t_cpa = 0, d_cpa = ‖Δp‖.
REL_SPEED2_EPS = 1e-12


class ThreatBatch(NamedTuple):
    """Per lane and track slot: the CPA figures and the conflict decision, all (B, K).

    ``eligible`` = active and confirmed (only those can be threats). ``distance`` is the
    current centre-to-centre range ‖Δp‖, (``dpx``, ``dpy``) = Δp = P_obs − P and
    ``radius`` the obstacle's D/2 (``track_radius``): the geometry the fields reuse.
    """

    conflict: np.ndarray  # bool
    t_cpa: np.ndarray  # s, negative = diverging
    d_cpa: np.ndarray  # m
    distance: np.ndarray  # m
    eligible: np.ndarray  # bool
    dpx: np.ndarray  # m
    dpy: np.ndarray  # m
    radius: np.ndarray  # m


def most_urgent(mask: np.ndarray, thr: ThreatBatch) -> tuple[np.ndarray, np.ndarray]:
    """(slot (B,), found (B,)): the most urgent slot of ``mask`` (confirmed tracks only).

    The threat order: conflicts first, by t_cpa then d_cpa, then the other tracks by the
    same keys; ties go to the lowest slot. Done with a few masked minima per key instead
    of a sort (the guidance hot path); ``found`` is False (slot 0) where the mask is empty.
    """
    hot = mask & thr.conflict
    cand = np.where(any_k(hot)[:, None], hot, mask)
    for key in (thr.t_cpa, thr.d_cpa):
        v = np.where(cand, key, np.inf)
        cand &= v == min_k(v)[:, None]
    return first_k(cand), any_k(mask)


def _cpa_xy(dpx: np.ndarray, dpy: np.ndarray, dvx: np.ndarray, dvy: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t_cpa, d_cpa, ‖Δp‖, ‖Δv‖²) from components; the one implementation of the CPA.

    ‖Δv‖² < ``REL_SPEED2_EPS`` gives t_cpa = 0 (the range never changes, so "now" is the
    closest point) instead of a division by zero.
    """
    dv2 = dvx * dvx
    dv2 += dvy * dvy
    dist = dpx * dpx
    dist += dpy * dpy
    np.sqrt(dist, out=dist)
    dot = dpx * dvx
    dot += dpy * dvy
    den = np.maximum(dv2, REL_SPEED2_EPS)
    np.negative(den, out=den)
    t = np.where(dv2 >= REL_SPEED2_EPS, dot / den, 0.0)  # no relative motion: t_cpa = 0
    ex = dvx * t
    ex += dpx
    ey = dvy * t
    ey += dpy
    ex *= ex
    ey *= ey
    ex += ey
    # The closest distance over all times can never exceed today's: the min only removes
    # rounding, so d_cpa ≤ ‖Δp‖ holds exactly in floating point too.
    return t, np.minimum(np.sqrt(ex, out=ex), dist, out=ex), dist, dv2


def track_radius(tracks: TrackBatch) -> np.ndarray:
    """(B, K) obstacle radius D/2; an unknown diameter (NaN, radar-only track) counts as 0.

    A radar cannot size a target, so such a track is treated as a point and the safety
    margins alone protect the aircraft (docs/avoidance.md).
    """
    dia = tracks.diameter
    return np.where(dia > 0.0, 0.5 * dia, 0.0)


def threats(ego: EgoBatch, tracks: TrackBatch, av: AvoidanceConfig,
            sensor_range_m: float | np.ndarray) -> ThreatBatch:
    """The conflict test of docs/maths.md (d) for every track, (B, K): what guidance acts on.

    Δp = P_obs − P and Δv = v_obs − v_uav with v_uav = V (cos ψ, sin ψ); only active,
    confirmed tracks can be threats. ``sensor_range_m`` is a float or (B,) (lanes may fly
    different layouts). Conflict: 0 ≤ t_cpa ≤ T_look and d_cpa < R_conf, or
    ‖Δp‖ < R_conf already, with R_conf = R_s + D/2 and T_look = min(R_sensor/‖Δv‖,
    look_ahead_s). The sensor-range bound is tested as t²‖Δv‖² ≤ R_sensor² (no division,
    no square root).
    """
    x, pos, speed = tracks.x, ego.pos, ego.speed
    hx, hy = ego.heading_unit
    dpx, dpy = x[..., 0] - pos[:, 0:1], x[..., 2] - pos[:, 1:2]
    radius = track_radius(tracks)
    eligible = tracks.active & tracks.confirmed
    t, d, dist, dv2 = _cpa_xy(dpx, dpy, x[..., 1] - (speed * hx)[:, None],
                              x[..., 3] - (speed * hy)[:, None])
    r_conf = av.r_s_m + radius
    rng = np.asarray(sensor_range_m, dtype=float).reshape(-1, 1)
    reach = t * t
    reach *= dv2
    ahead = (t >= 0.0) & (t <= av.look_ahead_s) & (reach <= rng * rng) & (d < r_conf)
    conflict = eligible & (ahead | (dist < r_conf))
    return ThreatBatch(conflict=conflict, t_cpa=t, d_cpa=d, distance=dist, eligible=eligible,
                       dpx=dpx, dpy=dpy, radius=radius)
