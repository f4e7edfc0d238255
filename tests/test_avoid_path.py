"""Global path: validation, waypoint switching, closest point."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.avoid.path import PathBatch, advance, legs, waypoint_radius
from companion.config import Airframe, AvoidanceConfig, Config
from tests.avoid_helpers import closest_point, path

CFG = Config(airframe=Airframe(speed_mps=12.0, max_yaw_rate_rad_s=math.radians(45.0)),
             avoidance=AvoidanceConfig(r_s_m=3.0, r_c_m=2.0, r_a_m=6.0))


def test_path_validation_errors_are_clear():
    with pytest.raises(ValueError, match="waypoints must be"):
        PathBatch(np.zeros((2, 3)), np.array([1, 1]))
    with pytest.raises(ValueError, match="n_waypoints must lie"):
        PathBatch(np.zeros((1, 3, 2)), np.array([4]))
    with pytest.raises(ValueError, match="integer"):
        PathBatch(np.zeros((1, 3, 2)), np.array([2.0]))
    with pytest.raises(ValueError, match="finite"):
        PathBatch(np.full((1, 2, 2), np.nan), np.array([2]))


def test_waypoint_radius_default_and_configured():
    r = waypoint_radius(CFG, np.array([12.0, 1.0]))
    assert r[0] == pytest.approx(12.0 / math.radians(45.0))  # V/ω_max beats R_s
    assert r[1] == pytest.approx(3.0)  # R_s beats V/ω_max
    cfg = replace(CFG, avoidance=replace(CFG.avoidance, waypoint_radius_m=7.5))
    assert waypoint_radius(cfg, np.array([12.0])).tolist() == [7.5]


def test_switch_when_within_radius_only_once_per_step_and_never_past_the_last():
    p = path([[0, 0], [100, 0], [200, 0]], [[0, 0], [100, 0], [200, 0]],
             [[0, 0], [100, 0], [200, 0]])
    idx = np.array([1, 1, 2])
    pos = np.array([[95.0, 0.0], [80.0, 0.0], [199.0, 0.0]])
    new = advance(p, idx, pos, np.full(3, 10.0))
    assert new.tolist() == [2, 1, 2]


def test_switch_when_the_waypoint_has_been_passed_wide():
    # pushed 40 m off track by an avoidance, the UAV is past wp 1 along the leg: switch
    p = path([[0, 0], [100, 0], [200, 0]])
    assert advance(p, np.array([1]), np.array([[101.0, 40.0]]), np.array([10.0])).tolist() == [2]
    assert advance(p, np.array([1]), np.array([[99.0, 40.0]]), np.array([10.0])).tolist() == [1]


def test_legs_and_last_waypoint():
    p = path([[0, 0], [100, 0], [100, 50]], [[5, 5]], [[0, 0], [0, 0], [30, 40]])
    pcx, pcy, lx, ly, nxt = legs(p, np.array([1, 0, 0]))
    assert (pcx.tolist(), pcy.tolist()) == ([100.0, 5.0, 0.0], [0.0, 5.0, 0.0])
    # unit leg to the next waypoint; 0 at the last one and on a zero-length leg
    assert (lx.tolist(), ly.tolist()) == ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert nxt.tolist() == [True, False, True]
    _, _, lx, ly, nxt = legs(p, np.array([2, 0, 1]))
    assert (lx.tolist(), ly.tolist(), nxt.tolist()) == ([0, 0, 0.6], [0, 0, 0.8],
                                                        [False, False, True])


def test_closest_point_on_polyline_with_padding_and_zero_length_legs():
    p = path([[0, 0], [100, 0], [100, 0], [100, 100]], [[10, 10]], [[0, 0], [50, 0]])
    pos = np.array([[120.0, 60.0], [0.0, 0.0], [70.0, 5.0]])
    pt, dist, leg = closest_point(p, pos)
    assert pt.tolist() == [[100.0, 60.0], [10.0, 10.0], [50.0, 0.0]]
    assert dist.tolist() == pytest.approx([20.0, math.hypot(10, 10), math.hypot(20, 5)])
    assert leg[0] == 2
    single = PathBatch(np.array([[[3.0, 4.0]]]), np.array([1]))
    assert closest_point(single, np.zeros((1, 2)))[1].tolist() == [5.0]
