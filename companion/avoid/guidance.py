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
from typing import NamedTuple

import numpy as np

from companion.avoid.cpa import ThreatBatch, most_urgent, threats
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


class Encounter(NamedTuple):
    """What Eq. 8 reads: the threats (with their geometry), the tracks, ``frozen`` (B, K)
    each slot's frozen side (0: none), ĝ = (``gx``, ``gy``) (B,) and ``speed`` (B,) V."""

    threats: ThreatBatch
    tracks: TrackBatch
    frozen: np.ndarray
    gx: np.ndarray
    gy: np.ndarray
    speed: np.ndarray


class Repelled(NamedTuple):
    """Eq. 8 for the latched tracks only, 1-D over them: their ``lane``, swirl ``side``,
    force (``frx``, ``fry``), whether it ``acting`` and in the ``inner`` zone, unit d0
    (``dx``, ``dy``) and the distance ``d`` to the surface."""

    lane: np.ndarray
    side: np.ndarray
    frx: np.ndarray
    fry: np.ndarray
    acting: np.ndarray
    inner: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    d: np.ndarray


class Repulsion(NamedTuple):
    """Σ f_rep per lane and what follows from it: ``frx``, ``fry``, ``engaged``, the
    driving ``slot``, ``any_inner`` and the ``away`` course (B,), and ``side`` (B, K)."""

    frx: np.ndarray
    fry: np.ndarray
    side: np.ndarray
    engaged: np.ndarray
    slot: np.ndarray
    any_inner: np.ndarray
    away: np.ndarray

    @classmethod
    def none(cls, b: int, k: int) -> Repulsion:
        """Nothing latched in any lane: no force, no side, not engaged."""
        zero = np.zeros(b)
        off = np.zeros(b, dtype=bool)
        return cls(frx=zero, fry=zero, side=np.zeros((b, k)), engaged=off,
                   slot=np.zeros(b, dtype=np.int64), any_inner=off, away=zero)


def _repel(idx: np.ndarray, enc: Encounter, av: AvoidanceConfig) -> Repelled:
    """Eq. 8 for the latched tracks only: ``idx`` are their flat (lane-major) indices.

    Latched tracks are few (most lanes have none at any step), so working on them alone
    instead of on all B x K slots is what keeps the step within its budget. A new side
    comes from ĝ alone (``swirl_side: goal``) or from the CPA with the track's velocity
    (``cpa``, fields.cpa_swirl_side); a frozen one is kept.
    """
    thr = enc.threats
    lane = idx // enc.frozen.shape[1]
    gxl, gyl = enc.gx.take(lane), enc.gy.take(lane)
    radius = thr.radius.ravel().take(idx)
    dx, dy, d = obstacle_geometry(thr.dpx.ravel().take(idx), thr.dpy.ravel().take(idx),
                                  thr.distance.ravel().take(idx), radius, gxl, gyl)
    fro = enc.frozen.ravel().take(idx)
    if av.swirl_side == "cpa":
        xs, ps = enc.tracks.x.reshape(-1, 4), enc.tracks.P.reshape(-1, 16)  # P_v: [1,1] [1,3] [3,3]
        vx, vy = significant_velocity(xs[:, 1].take(idx), xs[:, 3].take(idx),
                                      ps[:, 5].take(idx), ps[:, 7].take(idx),
                                      ps[:, 15].take(idx))
        fresh = cpa_swirl_side(gxl, gyl, enc.speed.take(lane), vx, vy, dx, dy,
                               thr.distance.ravel().take(idx),
                               radius + av.r_s_m, av.head_on_side)
    else:
        fresh = swirl_side(gxl, gyl, dx, dy, av.head_on_side)
    side = np.where(fro != 0.0, fro, fresh)
    frx, fry, acting, inner = repulsive(dx, dy, d, side, gxl, gyl, np.True_, av)
    return Repelled(lane, side, frx, fry, acting, inner, dx, dy, d)


def _dense(b: int, k: int, idx: np.ndarray, values: np.ndarray, fill: float | bool) -> np.ndarray:
    """(B, K) array holding ``values`` at the flat indices ``idx`` and ``fill`` elsewhere."""
    out = np.full(b * k, fill, dtype=values.dtype)
    out[idx] = values
    return out.reshape(b, k)


def _repulsion(idx: np.ndarray, enc: Encounter, av: AvoidanceConfig) -> Repulsion:
    """Σ f_rep per lane and what follows from it, for the latched tracks ``idx``.

    Sums are per lane in slot order (bincount adds in index order), so they do not depend
    on the batch.
    """
    b, k = enc.frozen.shape
    lane, side, frx, fry, acting, inner, dx, dy, d = _repel(idx, enc, av)
    acting_bk = _dense(b, k, idx, acting, False)
    engaged = any_k(acting_bk)
    if np.count_nonzero(acting) > np.count_nonzero(engaged):  # some lane has a choice
        slot, _ = most_urgent(acting_bk, enc.threats)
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
    return Repulsion(np.bincount(lane, frx, minlength=b), np.bincount(lane, fry, minlength=b),
                     _dense(b, k, idx, side, 0.0), engaged, slot, any_inner, away)


def guidance_step(state: AvoidState, ego: EgoBatch, tracks: TrackBatch, path: PathBatch,
                  dt: float, cfg: Config, sensor_range_m: float | np.ndarray
                  ) -> tuple[Guidance, AvoidState]:
    """Advance the path, apply the fields, limit the turn; returns (Guidance, new state)."""
    av = cfg.avoidance
    pos, heading, speed = ego.pos, ego.heading, ego.speed
    px, py = pos[:, 0], pos[:, 1]
    hx, hy = ego.heading_unit

    wp = advance(path, state.waypoint, pos, waypoint_radius(cfg, speed))
    leg = legs(path, wp)
    fax, fay = attractive(px, py, leg.x, leg.y, leg.ux, leg.uy, leg.has_next, av.alpha_pf)
    gx, gy, _ = unit_xy(fax, fay, hx, hy)  # ĝ; the current heading if the field vanishes

    ids = tracks.track_id.astype(np.int64, copy=False)
    b, k = ids.shape
    thr = threats(ego, tracks, av, sensor_range_m)
    frozen = _frozen_side(state, ids)
    latched = (thr.eligible & (thr.distance - thr.radius < av.r_a_m)
               & (thr.conflict | (frozen != 0.0)))
    idx = np.flatnonzero(latched)
    if idx.size:
        rep = _repulsion(idx, Encounter(threats=thr, tracks=tracks, frozen=frozen, gx=gx,
                                        gy=gy, speed=speed), av)
    else:  # nothing latched in any lane: the attraction alone (same arithmetic below)
        rep = Repulsion.none(b, k)
    fx, fy, _ = unit_xy(fax + rep.frx, fay + rep.fry, hx, hy)
    course_cmd = np.where(rep.any_inner, rep.away, np.arctan2(fy, fx))
    course_cmd = np.where(np.isfinite(course_cmd), course_cmd, heading)

    turn_rate, course = limit_turn(heading, course_cmd, dt, cfg.airframe.max_yaw_rate_rad_s)
    guidance = Guidance(course=course, turn_rate=turn_rate,
                        roll=coordinated_roll(turn_rate, speed), engaged=rep.engaged,
                        track_id=np.where(rep.engaged, pick(ids, rep.slot), -1))
    new_state = AvoidState(waypoint=wp, swirl_side=rep.side,
                           swirl_track=np.where(latched, ids, -1))
    return guidance, new_state
