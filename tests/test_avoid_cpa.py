"""CPA and the conflict test (docs/maths.md (d)): invariants and the conflict decisions."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.avoid.cpa import REL_SPEED2_EPS, most_urgent, threats
from companion.config import AvoidanceConfig, Config
from tests.avoid_helpers import cpa, ego, truth_tracks

coord = st.floats(-500.0, 500.0, allow_nan=False)
vel = st.floats(-40.0, 40.0, allow_nan=False)
vec = st.tuples(coord, coord)
vvec = st.tuples(vel, vel)
CFG = Config(avoidance=AvoidanceConfig(r_c_m=2.0, r_s_m=3.0, r_a_m=6.0, look_ahead_s=10.0))


@given(vec, vvec)
def test_closing_gives_positive_t_and_d_at_most_the_range(dp, dv):
    dp, dv = np.array(dp), np.array(dv)
    t, d = cpa(dp, dv)
    if dp @ dv < -1e-9 and dv @ dv > 1e-9:
        assert t > 0.0
        assert d <= np.linalg.norm(dp)
    assert d >= 0.0 and np.isfinite(t) and np.isfinite(d)


@given(vec, vvec)
def test_diverging_gives_negative_t(dp, dv):
    dp, dv = np.array(dp), np.array(dv)
    t, _ = cpa(dp, dv)
    if dp @ dv > 1e-9 and dv @ dv > 1e-9:
        assert t < 0.0


@given(vec, vvec)
def test_d_cpa_is_the_minimum_distance_of_the_straight_line_motion(dp, dv):
    dp, dv = np.array(dp), np.array(dv)
    t, d = cpa(dp, dv)
    assert np.linalg.norm(dp + dv * t) == pytest.approx(d, abs=1e-6)
    # below REL_SPEED2_EPS the motion counts as none (t = 0), else d is the true minimum
    slack = 1e-6 + (60.0 * np.linalg.norm(dv) if dv @ dv < REL_SPEED2_EPS else 0.0)
    s = np.linspace(-60.0, 60.0, 241)
    assert np.min(np.linalg.norm(dp + np.outer(s, dv), axis=1)) >= d - slack


@given(vec, vvec)
def test_swapping_the_two_bodies_changes_nothing(dp, dv):
    dp, dv = np.array(dp), np.array(dv)
    assert cpa(-dp, -dv) == cpa(dp, dv)


@given(vec, vvec, vec, vvec, st.floats(-np.pi, np.pi), vec)
def test_invariant_under_rotation_and_translation(pu, vu, po, vo, angle, shift):
    pu, vu, po, vo, shift = map(np.array, (pu, vu, po, vo, shift))
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    t0, d0 = cpa(po - pu, vo - vu)
    t1, d1 = cpa(rot @ (po + shift) - rot @ (pu + shift), rot @ vo - rot @ vu)
    scale = 1.0 + np.abs(t0)
    assert t1 == pytest.approx(t0, abs=1e-6 * scale)
    assert d1 == pytest.approx(d0, abs=1e-6 * (1.0 + np.linalg.norm(po - pu) + np.abs(t0) * 80))


@given(vec)
def test_zero_relative_velocity_is_now(dp):
    t, d = cpa(np.array(dp), np.zeros(2))
    assert t == 0.0
    assert d == pytest.approx(np.hypot(*dp), rel=1e-12, abs=1e-12)


def test_batched_lanes_and_slots_are_independent():
    rng = np.random.default_rng(2)
    obs = rng.normal(0, 30, (3, 5, 5))
    tr = truth_tracks([[tuple(o) for o in lane] for lane in obs], k=5)
    thr = threats(ego([[0.0, 0.0]] * 3, [0.0] * 3, 0.0), tr, CFG.avoidance, 120.0)
    assert thr.t_cpa.shape == thr.d_cpa.shape == (3, 5)
    for b in range(3):
        for k in range(5):
            ox, oy, vx, vy, _ = obs[b, k]
            assert (thr.t_cpa[b, k], thr.d_cpa[b, k]) == cpa((ox, oy), (vx, vy))


def _one(obstacle, heading=0.0, speed=12.0, rng=120.0, cfg=CFG, confirmed=True):
    tr = truth_tracks([[obstacle]], confirmed=confirmed)
    return threats(ego([[0.0, 0.0]], [heading], speed), tr, cfg.avoidance, rng)


def test_conflict_ahead_within_look_ahead():
    th = _one((60.0, 1.0, 0.0, 0.0, 1.0))
    assert th.conflict[0, 0]
    assert th.t_cpa[0, 0] == pytest.approx(5.0)
    assert th.d_cpa[0, 0] == pytest.approx(1.0)


def test_no_conflict_beyond_look_ahead_or_sensor_range():
    assert not _one((130.0, 0.0, 0.0, 0.0, 1.0), rng=200.0).conflict[0, 0]  # t_cpa 10.8 s > 10
    assert _one((110.0, 0.0, 0.0, 0.0, 1.0), rng=200.0).conflict[0, 0]
    # T_look = range/|dv| = 50/12 s: the same obstacle at 60 m is beyond what the sensor sees
    assert not _one((60.0, 0.0, 0.0, 0.0, 1.0), rng=50.0).conflict[0, 0]


def test_miss_distance_against_r_s_plus_radius():
    # r_s = 3 m; the obstacle's radius is added: 3.4 m lateral misses a point, hits a 2 m disc
    assert not _one((60.0, 3.4, 0.0, 0.0, 0.0)).conflict[0, 0]
    assert _one((60.0, 3.4, 0.0, 0.0, 2.0)).conflict[0, 0]
    # radar-only track: unknown (NaN) diameter counts as a point
    assert not _one((60.0, 3.4, 0.0, 0.0, float("nan"))).conflict[0, 0]


def test_diverging_is_no_threat_unless_already_inside():
    assert not _one((-20.0, 0.0, 0.0, 0.0, 1.0)).conflict[0, 0]  # behind, t_cpa < 0
    th = _one((-2.0, 0.5, 0.0, 0.0, 1.0))
    assert th.t_cpa[0, 0] < 0 and th.conflict[0, 0]  # within R_conf = 3.5 m already


def test_unconfirmed_tracks_are_never_threats():
    assert not _one((60.0, 0.0, 0.0, 0.0, 1.0), confirmed=False).conflict[0, 0]


def test_moving_obstacle_head_on():
    th = _one((120.0, 0.0, -12.0, 0.0, 2.0))
    assert th.conflict[0, 0] and th.t_cpa[0, 0] == pytest.approx(5.0)
    cfg = replace(CFG, avoidance=replace(CFG.avoidance, look_ahead_s=4.0))
    assert not _one((120.0, 0.0, -12.0, 0.0, 2.0), cfg=cfg).conflict[0, 0]


def _order(th, lane=0):
    """The threat order as a sort: conflicts by t_cpa then d_cpa, then the other confirmed
    tracks (same keys), then the rest; ties keep slot order."""
    klass = np.where(th.conflict[lane], 0, np.where(th.eligible[lane], 1, 2))
    return list(np.lexsort((th.d_cpa[lane], th.t_cpa[lane], klass)))


def test_most_urgent_takes_conflicts_by_t_cpa_then_d_cpa():
    obstacles = [(90.0, 0.0, 0.0, 0.0, 1.0),   # t 7.5, conflict
                 (30.0, 2.0, 0.0, 0.0, 1.0),   # t 2.5, d 2, conflict
                 (30.0, 1.0, 0.0, 0.0, 1.0),   # t 2.5, d 1, conflict
                 (40.0, 30.0, 0.0, 0.0, 1.0)]  # t 3.3, no conflict
    th = threats(ego([[0.0, 0.0]], [0.0]), truth_tracks([obstacles]), CFG.avoidance, 120.0)
    assert th.conflict[0].tolist() == [True, True, True, False]
    picked = []
    mask = th.eligible.copy()
    while mask.any():
        slot, found = most_urgent(mask, th)
        assert found[0]
        picked.append(int(slot[0]))
        mask[0, slot[0]] = False
    assert picked == [2, 1, 0, 3] == _order(th)
    assert not most_urgent(mask, th)[1][0]


track = st.tuples(st.floats(-80, 80), st.floats(-80, 80), st.floats(-15, 15), st.floats(-15, 15),
                  st.floats(0.0, 4.0))


@settings(max_examples=60, deadline=None)
@given(st.lists(track, min_size=0, max_size=4), st.lists(st.booleans(), min_size=4, max_size=4),
       st.floats(-np.pi, np.pi))
def test_most_urgent_is_the_first_of_the_sorted_threat_order(obstacles, mask, heading):
    th = threats(ego([[0.0, 0.0]], [np.degrees(heading)]), truth_tracks([obstacles]),
                 CFG.avoidance, 120.0)
    m = np.array([mask]) & th.eligible
    slot, found = most_urgent(m, th)
    in_order = [k for k in _order(th) if m[0, k]]
    assert found[0] == bool(in_order)
    if in_order:
        assert slot[0] == in_order[0]


def test_sensor_range_per_lane():
    tracks = truth_tracks([[(60.0, 0.0, 0.0, 0.0, 1.0)]] * 2)
    th = threats(ego([[0.0, 0.0], [0.0, 0.0]], [0.0, 0.0]), tracks, CFG.avoidance,
                 np.array([50.0, 100.0]))
    assert th.conflict[:, 0].tolist() == [False, True]
