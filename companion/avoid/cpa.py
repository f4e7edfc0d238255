"""Collision detection at the closest point of approach (math.md (d), Albaker & Rahim 2010).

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

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from companion.batch import EgoBatch, TrackBatch
from companion.config import AvoidanceConfig, Config
from companion.rowwise import any_k, first_k, min_k

# ‖Δv‖² below this (m²/s²) counts as "no relative motion": t_cpa = 0, d_cpa = ‖Δp‖.
REL_SPEED2_EPS = 1e-12


@dataclass(frozen=True)
class ThreatBatch:
    """Per lane and track slot: the CPA figures and the conflict decision, all (B, K).

    ``eligible`` = active and confirmed (only those can be threats). ``distance`` is the
    current centre-to-centre range ‖Δp‖.
    """

    conflict: np.ndarray  # bool
    t_cpa: np.ndarray  # s, negative = diverging
    d_cpa: np.ndarray  # m
    distance: np.ndarray  # m
    eligible: np.ndarray  # bool

    @cached_property
    def order(self) -> np.ndarray:
        """(B, K) slot indices most urgent first: conflicts by t_cpa then d_cpa, then the
        other confirmed tracks (same keys), then the rest; ties keep slot order."""
        klass = np.where(self.conflict, 0, np.where(self.eligible, 1, 2))
        return np.lexsort((self.d_cpa, self.t_cpa, klass), axis=-1)

    def first(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(slot (B,), found (B,)): the slot of ``mask`` that comes first in ``order``."""
        return most_urgent(mask, self.conflict, self.t_cpa, self.d_cpa)


def most_urgent(mask: np.ndarray, conflict: np.ndarray, t_cpa: np.ndarray,
                d_cpa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(slot (B,), found (B,)): among ``mask`` (confirmed tracks only), the first slot in
    ``ThreatBatch.order``.

    Same result as scanning the lexsort but without a sort (the guidance hot path);
    ``found`` is False (slot 0) where the mask is empty.
    """
    hot = mask & conflict
    cand = np.where(any_k(hot)[:, None], hot, mask)
    for key in (t_cpa, d_cpa):
        v = np.where(cand, key, np.inf)
        cand &= v == min_k(v)[:, None]
    return first_k(cand), any_k(mask)


def _cpa_xy(dpx: np.ndarray, dpy: np.ndarray, dvx: np.ndarray, dvy: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t_cpa, d_cpa, ‖Δp‖, ‖Δv‖²) from components; the one implementation of the CPA."""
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


def cpa(dp: np.ndarray, dv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """t_cpa and d_cpa for relative position ``dp`` and velocity ``dv`` of shape (..., 2).

    ‖Δv‖² < ``REL_SPEED2_EPS`` gives t_cpa = 0 (the range never changes, so "now" is the
    closest point) instead of a division by zero.
    """
    dp = np.asarray(dp, dtype=float)
    dv = np.asarray(dv, dtype=float)
    if dp.shape[-1:] != (2,) or dv.shape[-1:] != (2,):
        raise ValueError(f"cpa expects (..., 2) arrays, got {dp.shape} and {dv.shape}")
    dp, dv = np.broadcast_arrays(dp, dv)
    lead = dp.shape[:-1]
    dp, dv = dp.reshape(-1, 2), dv.reshape(-1, 2)  # 1-D work arrays, also for one pair
    t, d, _, _ = _cpa_xy(dp[:, 0], dp[:, 1], dv[:, 0], dv[:, 1])
    return t.reshape(lead), d.reshape(lead)


def track_radius(tracks: TrackBatch) -> np.ndarray:
    """(B, K) obstacle radius D/2; an unknown diameter (NaN, radar-only track) counts as 0.

    A radar cannot size a target, so such a track is treated as a point and the safety
    margins alone protect the aircraft (docs/avoidance.md).
    """
    dia = tracks.diameter
    return np.where(dia > 0.0, 0.5 * dia, 0.0)


def assess(dpx: np.ndarray, dpy: np.ndarray, dvx: np.ndarray, dvy: np.ndarray,
           radius: np.ndarray, eligible: np.ndarray, av: AvoidanceConfig,
           sensor_range_m: float | np.ndarray) -> ThreatBatch:
    """The conflict test on relative components (B, K); ``threats`` minus the unpacking.

    Conflict: 0 ≤ t_cpa ≤ T_look and d_cpa < R_conf, or ‖Δp‖ < R_conf already, with
    R_conf = R_s + D/2 and T_look = min(R_sensor/‖Δv‖, look_ahead_s). The sensor-range
    bound is tested as t²‖Δv‖² ≤ R_sensor² (no division, no square root).
    """
    t, d, dist, dv2 = _cpa_xy(dpx, dpy, dvx, dvy)
    r_conf = av.r_s_m + radius
    rng = np.asarray(sensor_range_m, dtype=float).reshape(-1, 1)
    reach = t * t
    reach *= dv2
    ahead = (t >= 0.0) & (t <= av.look_ahead_s) & (reach <= rng * rng) & (d < r_conf)
    conflict = eligible & (ahead | (dist < r_conf))
    return ThreatBatch(conflict=conflict, t_cpa=t, d_cpa=d, distance=dist, eligible=eligible)


def threats(ego: EgoBatch, tracks: TrackBatch, cfg: Config,
            sensor_range_m: float | np.ndarray) -> ThreatBatch:
    """Conflict test of math.md (d) for every confirmed track (see ``assess``).

    ``sensor_range_m`` is a float or (B,) (lanes may fly different layouts).
    """
    x = tracks.x
    vx = ego.speed * np.cos(ego.heading)
    vy = ego.speed * np.sin(ego.heading)
    return assess(x[..., 0] - ego.pos[:, 0:1], x[..., 2] - ego.pos[:, 1:2],
                  x[..., 1] - vx[:, None], x[..., 3] - vy[:, None], track_radius(tracks),
                  tracks.active & tracks.confirmed, cfg.avoidance, sensor_range_m)
