"""Potential fields (docs/maths.md (e), Eq. 7-8): zones, cut-off, swirl side, NaN safety."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.avoid.fields import (
    attractive,
    cpa_swirl_side,
    obstacle_geometry,
    repulsive,
    scaled_radii,
    significant_velocity,
    swirl_side,
    unit_xy,
)
from companion.config import Airframe, AvoidanceConfig
from tests.avoid_helpers import cpa

AV = AvoidanceConfig(r_c_m=2.0, r_s_m=3.0, r_a_m=6.0, swirl_gain=2.0)


def field_at(uav, obstacle, goal=(1.0, 0.0), diameter=0.0, side=None, av=AV, head_on="right"):
    """The repulsive vector on a UAV at ``uav`` from an obstacle centre, desired dir ``goal``."""
    g = np.array(goal, dtype=float) / np.linalg.norm(goal)
    gx, gy = np.array([[g[0]]]), np.array([[g[1]]])
    dpx = np.array([[obstacle[0] - uav[0]]])
    dpy = np.array([[obstacle[1] - uav[1]]])
    dx, dy, d = obstacle_geometry(dpx, dpy, np.hypot(dpx, dpy), np.array([[diameter / 2]]), gx, gy)
    s = swirl_side(gx, gy, dx, dy, head_on) if side is None else np.array([[side]])
    fx, fy, acting, inner = repulsive(dx, dy, d, s, gx, gy, np.array([[True]]), av)
    return np.array([fx[0, 0], fy[0, 0]]), bool(acting[0, 0]), bool(inner[0, 0]), float(d[0, 0])


def test_zero_beyond_r_a_measured_from_the_surface():
    f, acting, _, _ = field_at((0, 0), (6.5, 0.0))
    assert not acting and np.all(f == 0.0)
    f, acting, _, d = field_at((0, 0), (6.5, 0.0), diameter=2.0)  # surface at 5.5 m
    assert acting and d == pytest.approx(5.5) and np.linalg.norm(f) > 0


def test_zero_behind_and_abeam_cut_off():
    for obstacle in [(-4.0, 0.0), (-3.0, 3.0), (0.0, 4.0), (0.0, -4.0)]:
        f, acting, _, _ = field_at((0, 0), obstacle)
        assert not acting and np.all(f == 0.0), obstacle
    f, acting, _, _ = field_at((0, 0), (0.2, 4.0))  # just in front of abeam: θ > 90°
    assert acting and np.linalg.norm(f) > 0


def test_zone_magnitudes_full_then_linear_decay():
    for dist, expected in [(2.5, 2.0), (3.0, 2.0), (4.5, 1.0), (5.7, 0.2)]:
        f, acting, _, _ = field_at((0, 0), (dist, 0.0))
        assert acting and np.linalg.norm(f) == pytest.approx(expected), dist


def test_swirl_is_perpendicular_to_d0():
    f, _, _, _ = field_at((0, 0), (3.0, 2.0))
    d0 = np.array([-3.0, -2.0])
    assert f @ d0 == pytest.approx(0.0, abs=1e-12)


def test_inner_zone_is_flagged_and_points_away():
    _, acting, inner, _ = field_at((0, 0), (1.5, 0.3))
    assert acting and inner
    _, _, inner, _ = field_at((0, 0), (2.5, 0.0))
    assert not inner
    # obstacle radius counts: centre 3.5 m away, radius 2 m -> surface 1.5 m -> inner
    _, _, inner, d = field_at((0, 0), (3.5, 0.0), diameter=4.0)
    assert inner and d == pytest.approx(1.5)


def test_head_on_passes_on_the_configured_side():
    # UAV flying east, obstacle dead ahead: "right" means the push is to the south (−y)
    f, _, _, _ = field_at((0, 0), (4.0, 0.0), head_on="right")
    assert f[1] < 0 and abs(f[0]) < 1e-12
    f, _, _, _ = field_at((0, 0), (4.0, 0.0), head_on="left")
    assert f[1] > 0
    # within the ±2° band the configured side wins even if slightly off-centre
    f, _, _, _ = field_at((0, 0), (4.0, 4.0 * math.tan(math.radians(1.0))), head_on="right")
    assert f[1] < 0


@given(st.floats(-170.0, 170.0).filter(lambda a: abs(a) > 3.0), st.floats(2.5, 5.9))
def test_swirl_takes_the_shorter_way_round(bearing_deg, dist):
    """Obstacle left of the goal line -> pass right (push −y), and vice versa."""
    b = math.radians(bearing_deg)
    if abs(bearing_deg) >= 90:  # behind: cut off, nothing to check
        return
    f, acting, _, _ = field_at((0, 0), (dist * math.cos(b), dist * math.sin(b)))
    assert acting
    assert np.sign(f[1]) == -np.sign(bearing_deg)


def test_frozen_side_is_used_as_given():
    f_right, _, _, _ = field_at((0, 0), (4.0, 1.0), side=1.0)
    f_left, _, _, _ = field_at((0, 0), (4.0, 1.0), side=-1.0)
    assert np.allclose(f_right, -f_left) and f_right[1] < 0


def test_attractive_eq7_and_last_waypoint():
    z, one = np.zeros(1), np.ones(1)
    # waypoint 10 m east, next leg north: 0.7 * east + 0.3 * north
    fx, fy = attractive(z, z, 10 * one, z, z, one, np.array([True]), 0.7)
    assert fx[0] == pytest.approx(0.7) and fy[0] == pytest.approx(0.3)
    fx, fy = attractive(z, z, 10 * one, z, z, z, np.array([False]), 0.7)
    assert fx[0] == pytest.approx(1.0) and fy[0] == pytest.approx(0.0)


@given(st.floats(-100, 100), st.floats(-100, 100), st.floats(0.0, 1.0))
def test_attractive_norm_at_most_one(px, py, alpha):
    leg = np.array([40.0, -10.0]) / np.hypot(40.0, -10.0)
    fx, fy = attractive(np.array([px]), np.array([py]), np.array([20.0]), np.array([5.0]),
                        leg[:1], leg[1:], np.array([True]), alpha)
    assert math.hypot(fx[0], fy[0]) <= 1.0 + 1e-12


def test_no_nan_for_coincident_points_and_zero_length_legs():
    z = np.zeros(1)
    fx, fy = attractive(z, z, z, z, z, z, np.array([False]), 0.7)  # on the last waypoint
    assert fx[0] == 0.0 and fy[0] == 0.0
    ux, uy, n = unit_xy(np.zeros(2), np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    assert ux.tolist() == [1.0, 0.0] and uy.tolist() == [0.0, 1.0] and n.tolist() == [0, 0]
    f, acting, inner, _ = field_at((5.0, 5.0), (5.0, 5.0))  # UAV at the obstacle centre
    assert np.all(np.isfinite(f)) and acting and inner


def test_scaled_radii_keep_2_3_6_and_turn_radius():
    paper = scaled_radii(Airframe(speed_mps=1.0, max_yaw_rate_rad_s=10.0, wingspan_m=0.0), 2.0)
    assert paper == pytest.approx((2.0, 3.0, 6.0))
    a = Airframe(speed_mps=15.0, max_yaw_rate_rad_s=math.radians(45.0), wingspan_m=2.4)
    r_c, r_s, r_a = scaled_radii(a, 0.5)
    r_min = 15.0 / math.radians(45.0)
    assert r_c == pytest.approx(1.7)
    assert r_s == pytest.approx(1.7 + r_min)
    assert r_a == pytest.approx(r_s + r_min + 15.0)


def cpa_side(uav_v, obstacle, v_obs, goal=(1.0, 0.0), radius=0.0, r_s=3.0, head_on="right"):
    """σ of the ``swirl_side: cpa`` rule for one UAV at the origin moving at ``uav_v`` m/s."""
    g = np.array(goal, dtype=float) / np.linalg.norm(goal)
    gx, gy = np.array([g[0]]), np.array([g[1]])
    dpx, dpy = np.array([obstacle[0]]), np.array([obstacle[1]])
    dist = np.hypot(dpx, dpy)
    dx, dy, _ = obstacle_geometry(dpx, dpy, dist, np.array([radius]), gx, gy)
    return float(cpa_swirl_side(gx, gy, np.array([uav_v]), np.array([v_obs[0]]),
                                np.array([v_obs[1]]), dx, dy, dist, np.array([radius + r_s]),
                                head_on)[0])


@pytest.mark.parametrize("head_on", ["right", "left"])
def test_cpa_side_passes_behind_a_crossing_obstacle(head_on):
    """UAV east at 8 m/s; obstacle 40 m ahead-ish crossing at 10 m/s.

    From the right (south, moving north) behind = pass right, σ = +1 (swirl pushes south);
    from the left (north, moving south) behind = pass left, σ = −1. Both on an exact
    collision course (m = 0, t_cpa = 4 s) and with the obstacle crossing 1 m in front of
    the UAV, whatever the head-on default.
    """
    for lead in (0.0, 1.0):
        # collision course: obstacle at (32, ∓40) reaches (32, 0) at t = 4 s with the UAV
        assert cpa_side(8.0, (32.0 + lead, -40.0), (0.0, 10.0), head_on=head_on) == 1.0
        assert cpa_side(8.0, (32.0 + lead, 40.0), (0.0, -10.0), head_on=head_on) == -1.0
    # the goal rule alone (ĝ only) would take the shorter way round: in front of it
    assert swirl_side(np.array([1.0]), np.zeros(1), np.array([-32.0]) / math.hypot(32, 40),
                      np.array([40.0]) / math.hypot(32, 40), "right")[0] == -1.0


def test_cpa_side_keeps_a_clear_offset_and_moves_away_from_the_cpa():
    """An obstacle that will clearly pass behind the UAV (the UAV crosses first, m large):
    σ makes s·(−m) > 0, i.e. the UAV keeps crossing ahead instead of turning into it."""
    obstacle, v_obs = (32.0, -46.0), (0.0, 10.0)  # reaches y = 0 at 4.6 s, UAV at 36.8 m
    sigma = cpa_side(8.0, obstacle, v_obs)
    dp, dv = np.array(obstacle), np.array(v_obs) - (8.0, 0.0)
    t, _ = cpa(dp, dv)
    m = dp + dv * t
    d = -dp / np.linalg.norm(dp)
    s = sigma * np.array([-d[1], d[0]])
    assert float(s @ -m) > 0.0 and np.linalg.norm(m) > 3.0
    assert sigma == -1.0  # left: ahead of the obstacle coming from the right


@given(st.floats(-85.0, 85.0), st.floats(5.0, 60.0), st.floats(0.0, 15.0),
       st.floats(-1.0, 1.0))
def test_cpa_side_for_a_static_obstacle_is_the_goal_rule(bearing_deg, dist, speed, gy):
    """v_o = 0: û = ĝ, so the cpa rule is the goal rule (the head-on band included)."""
    b = math.radians(bearing_deg)
    obstacle = (dist * math.cos(b), dist * math.sin(b))
    goal = (1.0, gy)
    g = np.array(goal) / np.linalg.norm(goal)
    dx, dy, _ = obstacle_geometry(np.array([obstacle[0]]), np.array([obstacle[1]]),
                                  np.array([dist]), np.zeros(1), g[:1], g[1:])
    for head_on in ("right", "left"):
        expected = swirl_side(g[:1], g[1:], dx, dy, head_on)[0]
        assert cpa_side(speed, obstacle, (0.0, 0.0), goal=goal, head_on=head_on) == expected


def test_cpa_side_head_on_mover_takes_the_configured_side():
    for head_on, sigma in [("right", 1.0), ("left", -1.0)]:
        assert cpa_side(12.0, (40.0, 0.0), (-6.0, 0.0), head_on=head_on) == sigma
        # a slow obstacle ahead and velocity noise within the band: still head-on
        assert cpa_side(12.0, (40.0, 0.0), (-0.2, 0.3), head_on=head_on) == sigma
        # the same obstacle, the UAV matching its velocity exactly: falls back to ĝ
        assert cpa_side(6.0, (40.0, 0.0), (6.0, 0.0), head_on=head_on) == sigma


@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-30, 30), st.floats(-30, 30),
       st.floats(0.0, 30.0), st.floats(0.0, 5.0))
def test_cpa_side_is_always_plus_or_minus_one(ox, oy, vx, vy, speed, radius):
    for head_on in ("right", "left"):
        assert cpa_side(speed, (ox, oy), (vx, vy), radius=radius, head_on=head_on) in (-1.0, 1.0)


def test_only_a_significant_track_velocity_is_used():
    """v = (3, 0) m/s: significant with σ_v = 0.5 m/s (v'P⁻¹v = 36 > 9.21), not with
    σ_v = 2 m/s (2.25); a correlated P_v counts through the full quadratic form."""
    v = (np.array([3.0]), np.array([0.0]))
    z = np.zeros(1)
    assert significant_velocity(*v, 0.25 + z, z, 0.25 + z)[0][0] == 3.0
    assert significant_velocity(*v, 4.0 + z, z, 4.0 + z)[0][0] == 0.0
    assert significant_velocity(*v, z, z, z)[0][0] == 0.0  # singular P_v: not used
    # P_v long along the velocity: not significant; across it: significant
    along, across = (9.0, 0.04), (0.04, 9.0)
    assert significant_velocity(*v, along[0] + z, z, along[1] + z)[0][0] == 0.0
    assert significant_velocity(*v, across[0] + z, z, across[1] + z)[0][0] == 3.0
