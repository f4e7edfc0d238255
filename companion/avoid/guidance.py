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
(B,) and (B, K) component arrays, reduces over K with column loops (rowwise.py) and
gathers with flat ``take``; there is no loop over lanes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.avoid.cpa import ThreatBatch, assess, most_urgent, track_radius
from companion.avoid.fields import attractive, obstacle_geometry, repulsive, swirl_side, unit_xy
from companion.avoid.limits import coordinated_roll, limit_turn
from companion.avoid.path import PathBatch, advance, legs, waypoint_radius
from companion.avoid.rowwise import any_k, first_k, min_k, pick, sum_k
from companion.batch import EgoBatch, Guidance, TrackBatch
from companion.config import AvoidanceConfig, Config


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


def _repel(sel: slice | np.ndarray, thr: ThreatBatch, frozen: np.ndarray,
           latched: np.ndarray, dpx: np.ndarray, dpy: np.ndarray, radius: np.ndarray,
           gx: np.ndarray, gy: np.ndarray, av: AvoidanceConfig) -> tuple[np.ndarray, ...]:
    """Eq. 8 for the lanes ``sel``: (side, Σfrx, Σfry, inner?, away course, driver slot).

    ``sel`` is every lane (a slice, when most lanes have a latched track) or the indices
    of the lanes that have one; the per-element arithmetic is the same either way.
    """
    gx1, gy1 = gx[sel][:, None], gy[sel][:, None]
    dx, dy, d = obstacle_geometry(dpx[sel], dpy[sel], thr.distance[sel], radius[sel], gx1, gy1)
    lat, fro = latched[sel], frozen[sel]
    side = np.where(fro != 0.0, fro, swirl_side(gx1, gy1, dx, dy, av.head_on_side)) * lat
    frx, fry, acting, inner = repulsive(dx, dy, d, side, gx1, gy1, lat, av)
    # "Infinite" inner zone: straight away from the nearest obstacle inside R_c.
    d_in = np.where(inner, d, np.inf)
    near = first_k(d_in == min_k(d_in)[:, None])
    any_inner = any_k(inner)
    away = np.arctan2(pick(dy, near), pick(dx, near))
    first, engaged = most_urgent(acting, thr.conflict[sel], thr.t_cpa[sel], thr.d_cpa[sel])
    return (side, sum_k(frx), sum_k(fry), any_inner, away, np.where(any_inner, near, first),
            engaged)


def guidance_step(state: AvoidState, ego: EgoBatch, tracks: TrackBatch, path: PathBatch,
                  dt: float, cfg: Config, sensor_range_m: float | np.ndarray
                  ) -> tuple[Guidance, AvoidState]:
    """Advance the path, apply the fields, limit the turn; returns (Guidance, new state)."""
    av = cfg.avoidance
    b = ego.size
    pos, heading, speed = ego.pos, ego.heading, ego.speed
    px, py = pos[:, 0], pos[:, 1]
    hx, hy = np.cos(heading), np.sin(heading)

    wp = advance(path, state.waypoint, pos, waypoint_radius(cfg, speed))
    pcx, pcy, pnx, pny, has_next = legs(path, wp)
    fax, fay = attractive(px, py, pcx, pcy, pnx, pny, has_next, av.alpha_pf)
    gx, gy, _ = unit_xy(fax, fay, hx, hy)  # ĝ; the current heading if the field vanishes

    x = tracks.x
    ox, ovx, oy, ovy = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    ids = tracks.track_id
    dpx, dpy = ox - px[:, None], oy - py[:, None]
    radius = track_radius(tracks)
    eligible = tracks.active & tracks.confirmed
    thr = assess(dpx, dpy, ovx - (speed * hx)[:, None], ovy - (speed * hy)[:, None],
                 radius, eligible, av, sensor_range_m)

    frozen = _frozen_side(state, ids)
    latched = eligible & (thr.distance - radius < av.r_a_m) & (thr.conflict | (frozen != 0.0))
    side = np.zeros(ids.shape)
    frx = np.zeros(b)
    fry = np.zeros(b)
    any_inner = np.zeros(b, dtype=bool)
    engaged = np.zeros(b, dtype=bool)
    away = np.zeros(b)
    slot = np.zeros(b, dtype=np.int64)
    hot = np.flatnonzero(any_k(latched))
    if hot.size:  # Eq. 8 only where some track is latched; far lanes skip it entirely
        sel = slice(None) if 2 * hot.size > b else hot
        (side[sel], frx[sel], fry[sel], any_inner[sel], away[sel], slot[sel],
         engaged[sel]) = _repel(sel, thr, frozen, latched, dpx, dpy, radius, gx, gy, av)

    fx, fy, _ = unit_xy(fax + frx, fay + fry, hx, hy)
    course_cmd = np.where(any_inner, away, np.arctan2(fy, fx))
    course_cmd = np.where(np.isfinite(course_cmd), course_cmd, heading)
    turn_rate, course = limit_turn(heading, course_cmd, dt, cfg.airframe.max_yaw_rate_rad_s)
    guidance = Guidance(course=course, turn_rate=turn_rate,
                        roll=coordinated_roll(turn_rate, speed), engaged=engaged,
                        track_id=np.where(engaged, pick(ids, slot), -1).astype(np.int64))
    new_state = AvoidState(waypoint=wp, swirl_side=side,
                           swirl_track=np.where(latched, ids, -1).astype(np.int64))
    return guidance, new_state
