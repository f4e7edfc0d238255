"""One guidance step: tracks -> threats (CPA) -> potential fields -> limited course.

THE avoidance step the aircraft, the SITL and the fast-time simulator all call. Pure:
the state goes in and a new one comes out; time enters only as ``dt``.

Which obstacles repel. A confirmed track repels (Eq. 8) when the CPA test (cpa.py)
flags it as a conflict, or when it is *latched*: once a conflicting track is inside
R_a its swirl side is frozen and it keeps repelling until it leaves R_a, even if the
CPA prediction clears meanwhile. Without the latch the first few degrees of swerve
clear the conflict, the attraction turns the UAV back into it, and the command chatters
along the conflict boundary. The side is keyed by track id, so a slot reused by a new
track never inherits an old side.

Precedence: the "infinite" zone (d ≤ R_c, in front) overrides everything with a course
straight away from the nearest such obstacle; else the course is the direction of
f_at + Σ f_rep. The driving track is the acting one that comes first in the threat
order (t_cpa, then d_cpa). The turn towards the course is limited to ω_max and
``Guidance.course`` is the limited course one ``dt`` ahead, so no setpoint ever asks
for more than the airframe can turn.

Performance: ~400 calls per optimiser generation at B = 1500, so the body works on
(B,) and (B, K) component arrays, reduces over K with column loops (companion/rowwise.py),
gathers with flat ``take``, and evaluates Eq. 8 only for the latched tracks (compacted
to 1-D; most lanes have none at any step). There is no loop over lanes or tracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.avoid.cpa import ThreatBatch, assess, most_urgent, track_radius
from companion.avoid.fields import (
    attractive,
    cpa_swirl_side,
    obstacle_geometry,
    repulsive,
    significant_velocity,
    swirl_side,
    unit_xy,
)
from companion.avoid.limits import coordinated_roll, limit_turn
from companion.avoid.path import PathBatch, advance, legs, waypoint_radius
from companion.batch import EgoBatch, Guidance, TrackBatch
from companion.config import AvoidanceConfig, Config
from companion.rowwise import any_k, first_k, min_k, pick


@dataclass(frozen=True)
class AvoidState:
    """Guidance memory per lane.

    ``waypoint`` (B,) index of the current waypoint P_c. ``swirl_side`` (B, K): the
    frozen side (+1 right, −1 left) of the track whose id is in ``swirl_track`` (B, K);
    0 and −1 where nothing is frozen.
    """

    waypoint: np.ndarray
    swirl_side: np.ndarray
    swirl_track: np.ndarray


def init_avoid_state(path: PathBatch, cfg: Config) -> AvoidState:
    """Start at the first waypoint with no frozen sides (K = cfg.fusion.max_tracks)."""
    b, k = path.size, cfg.fusion.max_tracks
    return AvoidState(waypoint=np.zeros(b, dtype=np.int64), swirl_side=np.zeros((b, k)),
                      swirl_track=np.full((b, k), -1, dtype=np.int64))


def _frozen_side(state: AvoidState, ids: np.ndarray) -> np.ndarray:
    """(B, K) frozen side of the track now in each slot, found by id in any slot (0: none).

    Free entries hold side 0, so matching ids is enough. When every frozen track is still
    in its slot (the usual case) one comparison gives the answer; otherwise every slot
    pair is compared. Both give identical values, so the shortcut cannot couple lanes.
    """
    held = state.swirl_track
    if np.array_equal(held == ids, held >= 0):
        return np.where(held == ids, state.swirl_side, 0.0)
    out = np.zeros(ids.shape)
    for j in range(held.shape[1]):
        out += np.where(ids == held[:, j:j + 1], state.swirl_side[:, j:j + 1], 0.0)
    return out


def _repel(idx: np.ndarray, k: int, thr: ThreatBatch, frozen: np.ndarray, dpx: np.ndarray,
           dpy: np.ndarray, radius: np.ndarray, gx: np.ndarray, gy: np.ndarray,
           speed: np.ndarray, tracks: TrackBatch, av: AvoidanceConfig
           ) -> tuple[np.ndarray, ...]:
    """Eq. 8 for the latched tracks only: ``idx`` are their flat (lane-major) indices.

    Returns 1-D arrays over those tracks: (lane, side, frx, fry, acting, inner, d̂x, d̂y,
    d). Latched tracks are few (most lanes have none at any step), so working on them
    alone instead of on all B x K slots is what keeps the step within its budget. A new
    side comes from ĝ alone (``swirl_side: goal``) or from the CPA with the track's
    velocity (``cpa``, fields.cpa_swirl_side); a frozen one is kept.
    """
    lane = idx // k
    gxl, gyl = gx.take(lane), gy.take(lane)
    dx, dy, d = obstacle_geometry(dpx.ravel().take(idx), dpy.ravel().take(idx),
                                  thr.distance.ravel().take(idx), radius.ravel().take(idx),
                                  gxl, gyl)
    fro = frozen.ravel().take(idx)
    if av.swirl_side == "cpa":
        xs, ps = tracks.x.reshape(-1, 4), tracks.P.reshape(-1, 16)  # P_v: [1,1] [1,3] [3,3]
        vx, vy = significant_velocity(xs[:, 1].take(idx), xs[:, 3].take(idx),
                                      ps[:, 5].take(idx), ps[:, 7].take(idx),
                                      ps[:, 15].take(idx))
        fresh = cpa_swirl_side(gxl, gyl, speed.take(lane), vx, vy, dx, dy,
                               thr.distance.ravel().take(idx),
                               radius.ravel().take(idx) + av.r_s_m, av.head_on_side)
    else:
        fresh = swirl_side(gxl, gyl, dx, dy, av.head_on_side)
    side = np.where(fro != 0.0, fro, fresh)
    frx, fry, acting, inner = repulsive(dx, dy, d, side, gxl, gyl, np.True_, av)
    return lane, side, frx, fry, acting, inner, dx, dy, d


def _dense(b: int, k: int, idx: np.ndarray, values: np.ndarray, fill: float | bool) -> np.ndarray:
    """(B, K) array holding ``values`` at the flat indices ``idx`` and ``fill`` elsewhere."""
    out = np.full(b * k, fill, dtype=values.dtype)
    out[idx] = values
    return out.reshape(b, k)


def _repulsion(idx: np.ndarray, thr: ThreatBatch, frozen: np.ndarray, dpx: np.ndarray,
               dpy: np.ndarray, radius: np.ndarray, gx: np.ndarray, gy: np.ndarray,
               speed: np.ndarray, tracks: TrackBatch, av: AvoidanceConfig
               ) -> tuple[np.ndarray, ...]:
    """Σ f_rep per lane and what follows from it, for the latched tracks ``idx``.

    Returns (Σfrx, Σfry, side (B, K), engaged, driver slot, inner?, away course), all per
    lane except ``side``. Sums are per lane in slot order (bincount adds in index order),
    so they do not depend on the batch.
    """
    b, k = frozen.shape
    lane, side, frx, fry, acting, inner, dx, dy, d = _repel(idx, k, thr, frozen, dpx, dpy,
                                                            radius, gx, gy, speed, tracks, av)
    acting_bk = _dense(b, k, idx, acting, False)
    engaged = any_k(acting_bk)
    if np.count_nonzero(acting) > np.count_nonzero(engaged):  # some lane has a choice
        slot, _ = most_urgent(acting_bk, thr.conflict, thr.t_cpa, thr.d_cpa)
    else:
        slot = first_k(acting_bk)
    any_inner = np.zeros(b, dtype=bool)
    away = np.zeros(b)
    if inner.any():  # "infinite" zone: straight away from the nearest obstacle inside R_c
        d_in = _dense(b, k, idx, np.where(inner, d, np.inf), np.inf)
        near = first_k(d_in == min_k(d_in)[:, None])
        any_inner = any_k(d_in < np.inf)
        away = np.arctan2(pick(_dense(b, k, idx, dy, 0.0), near),
                          pick(_dense(b, k, idx, dx, 0.0), near))
        slot = np.where(any_inner, near, slot)
    return (np.bincount(lane, frx, minlength=b), np.bincount(lane, fry, minlength=b),
            _dense(b, k, idx, side, 0.0), engaged, slot, any_inner, away)


def guidance_step(state: AvoidState, ego: EgoBatch, tracks: TrackBatch, path: PathBatch,
                  dt: float, cfg: Config, sensor_range_m: float | np.ndarray
                  ) -> tuple[Guidance, AvoidState]:
    """Advance the path, apply the fields, limit the turn; returns (Guidance, new state)."""
    av = cfg.avoidance
    pos, heading, speed = ego.pos, ego.heading, ego.speed
    px, py = pos[:, 0], pos[:, 1]
    hx, hy = np.cos(heading), np.sin(heading)

    wp = advance(path, state.waypoint, pos, waypoint_radius(cfg, speed))
    pcx, pcy, lx, ly, has_next = legs(path, wp)
    fax, fay = attractive(px, py, pcx, pcy, lx, ly, has_next, av.alpha_pf)
    gx, gy, _ = unit_xy(fax, fay, hx, hy)  # ĝ; the current heading if the field vanishes

    x = tracks.x
    ids = tracks.track_id.astype(np.int64, copy=False)
    b, k = ids.shape
    dpx, dpy = x[..., 0] - px[:, None], x[..., 2] - py[:, None]
    radius = track_radius(tracks)
    eligible = tracks.active & tracks.confirmed
    thr = assess(dpx, dpy, x[..., 1] - (speed * hx)[:, None], x[..., 3] - (speed * hy)[:, None],
                 radius, eligible, av, sensor_range_m)

    frozen = _frozen_side(state, ids)
    latched = eligible & (thr.distance - radius < av.r_a_m) & (thr.conflict | (frozen != 0.0))
    idx = np.flatnonzero(latched)
    if idx.size:
        frx, fry, side, engaged, slot, any_inner, away = _repulsion(
            idx, thr, frozen, dpx, dpy, radius, gx, gy, speed, tracks, av)
    else:  # nothing latched in any lane: the attraction alone (same arithmetic below)
        frx = fry = away = np.zeros(b)
        side = np.zeros((b, k))
        engaged = any_inner = np.zeros(b, dtype=bool)
        slot = np.zeros(b, dtype=np.int64)
    fx, fy, _ = unit_xy(fax + frx, fay + fry, hx, hy)
    course_cmd = np.where(any_inner, away, np.arctan2(fy, fx))
    course_cmd = np.where(np.isfinite(course_cmd), course_cmd, heading)

    turn_rate, course = limit_turn(heading, course_cmd, dt, cfg.airframe.max_yaw_rate_rad_s)
    guidance = Guidance(course=course, turn_rate=turn_rate,
                        roll=coordinated_roll(turn_rate, speed), engaged=engaged,
                        track_id=np.where(engaged, pick(ids, slot), -1))
    new_state = AvoidState(waypoint=wp, swirl_side=side,
                           swirl_track=np.where(latched, ids, -1))
    return guidance, new_state
