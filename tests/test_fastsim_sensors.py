"""Simulated sensors: the SensorFrameBatch fusion expects, noise, FOV, rates, noise streams."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.batch import EgoBatch
from companion.config import parse_config
from sitl.fastsim.sensors import LaneNoise, SimSensor
from sitl.fastsim.world import Circle, Lane, build_world


def _sensor(**kw):
    cfg = parse_config({"sensors": [kw]})
    return SimSensor(0, cfg.sensors[0])


def _ego(b=1, heading=0.0):
    return EgoBatch(np.zeros((b, 2)), np.full(b, heading), np.full(b, 10.0))


def _look(sensor, world, ego, yaw, noise):
    return sensor.observe(world.obstacles, world.obstacles.at(0.0), ego, np.full(ego.size, yaw),
                          noise, True)


def test_laser_range_noise_has_sigma_a_over_3_and_respects_mount_yaw():
    s = _sensor(id="l", kind="laser", accuracy_m=0.3)
    w = build_world([Lane((Circle(0.0, 50.0, 2.0),), ((1, 0),), 10.0)] * 4000)
    eps = np.random.default_rng(0).standard_normal((4000, s.noise_width(1)))
    f = _look(s, w, _ego(4000), math.pi / 2, eps)  # pointing left, at the obstacle
    assert f.kind == "laser" and f.ranges.shape == (4000, 1) and f.bearings.shape == (1,)
    assert f.sigma_r == pytest.approx(0.1)
    assert np.mean(f.ranges) == pytest.approx(48.0, abs=0.01)
    assert np.std(f.ranges) == pytest.approx(0.1, rel=0.05)
    ahead = _look(s, w, _ego(4000), 0.0, eps)
    assert np.isnan(ahead.ranges).all()


def test_lidar_beams_span_the_fov_and_see_the_obstacle_in_the_right_beams():
    s = _sensor(id="s", kind="lidar", fov_deg=40, angular_step_deg=0.5)
    assert s.bearings.size == 81 and s.bearings[-1] == pytest.approx(math.radians(20))
    w = build_world([Lane((Circle(30.0, 5.0, 1.0),), ((1, 0),), 10.0)])
    f = _look(s, w, _ego(), 0.0, np.zeros((1, s.noise_width(1))))
    hit = np.flatnonzero(np.isfinite(f.ranges[0]))
    centre = math.atan2(5.0, 30.0)
    assert hit.size >= 3
    assert np.all(np.abs(f.bearings[hit] - centre) < math.asin(1.0 / math.hypot(30, 5)) + 1e-9)
    assert np.nanmin(f.ranges) == pytest.approx(math.hypot(30, 5) - 1.0, abs=0.01)


def test_radar_reports_one_target_per_obstacle_in_fov_and_range():
    s = _sensor(id="r", kind="radar", fov_deg=20, range_m=60)
    w = build_world([Lane((Circle(40, 0, 1), Circle(40, 30, 1), Circle(80, 0, 1),
                           Circle(40, 5, 1)), ((1, 0),), 10.0)])
    f = _look(s, w, _ego(), 0.0, np.zeros((1, s.noise_width(4))))
    assert f.ranges.shape == (1, 4) and f.bearings.shape == (1, 4)
    seen = np.isfinite(f.ranges[0])
    assert seen.tolist() == [True, False, False, True]  # 36.9° off-axis and 79 m are not seen
    assert f.ranges[0, 0] == pytest.approx(39.0)
    assert f.bearings[0, 3] == pytest.approx(math.atan2(5, 40))
    # Mount yaw 30° left: the off-axis one (36.9°) now is in the FOV, the ahead one is not.
    g = _look(s, w, _ego(), math.radians(30), np.zeros((1, s.noise_width(4))))
    assert np.isfinite(g.ranges[0]).tolist() == [False, True, False, False]
    assert g.bearings[0, 1] == pytest.approx(math.atan2(30, 40) - math.radians(30))


def test_sensors_slower_than_the_step_are_fresh_at_their_rate():
    slow = _sensor(id="r", kind="radar", rate_hz=10.0)
    fast = _sensor(id="l", kind="laser")
    fresh = [slow.fresh(k, 0.02) for k in range(50)]
    assert sum(fresh) == 10 and fresh[0]
    assert all(fast.fresh(k, 0.05) for k in range(20))
    w = build_world([Lane((Circle(40, 0, 1),), ((1, 0),), 10.0)])
    f = slow.observe(w.obstacles, w.obstacles.at(0.0), _ego(), np.zeros(1), np.zeros((1, 2)),
                     False)
    assert not f.fresh.any() and np.isnan(f.ranges).all()


def test_lane_noise_depends_only_on_the_lane_key():
    keys = np.random.SeedSequence(5).spawn(3)
    batch = LaneNoise(keys, 4, block=8)
    alone = LaneNoise([keys[2]], 4, block=8)
    for step in range(20):
        assert np.array_equal(batch.at(step)[2], alone.at(step)[0])
    again = LaneNoise(keys, 4, block=8)
    assert np.array_equal(again.at(0), LaneNoise(keys, 4, block=8).at(0))
    assert not np.array_equal(batch.at(19)[0], batch.at(19)[1])


def test_lane_noise_block_size_and_taking_lanes_do_not_change_any_stream():
    keys = np.random.SeedSequence(9).spawn(4)
    ref = LaneNoise(keys, 3, block=64)
    small = LaneNoise(keys, 3, block=5)
    steps = [ref.at(s).copy() for s in range(12)]
    for s in range(12):
        assert np.array_equal(small.at(s), steps[s])
    cut = LaneNoise(keys, 3, block=5)
    for s in range(7):
        cut.at(s)
    cut = cut.take(np.array([2, 0]))  # mid-block: the rest of the block, then fresh draws
    for s in range(7, 12):
        assert np.array_equal(cut.at(s), steps[s][[2, 0]])
