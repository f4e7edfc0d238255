"""The weighted-filter rule (our reading of Gageik et al. 2015, docs/maths.md (c))."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.batch import EgoBatch
from companion.config import Config, SensorConfig
from companion.fusion.detections import DetectionBatch, DetectionPlanes
from companion.fusion.tracker import init_tracker, tracker_step
from companion.fusion.weighted import differential_weight_planes, fuse_planes, sensor_coefficients

CFG = Config(sensors=(SensorConfig("l0", "laser"), SensorConfig("r0", "radar")))


def test_large_spread_selects_the_lowest_weight():
    a = sensor_coefficients(np.array([0.5, 4.0]), np.array([True, True]), tau=1.0)
    np.testing.assert_array_equal(a, [1.0, 0.0])


def test_near_equal_weights_fuse_in_inverse_proportion():
    a = sensor_coefficients(np.array([0.5, 1.0]), np.array([True, True]), tau=1.0)
    np.testing.assert_allclose(a, [2 / 3, 1 / 3], rtol=1e-5)
    # sensor 0 at (0, 0) with R = I, sensor 1 at (3, 3) with R = 4 I; only 0 sees size
    m = DetectionPlanes(*(np.array(v) for v in ([0.0, 3.0], [0.0, 3.0], [1.0, 4.0], [0.0, 0.0],
                                                [0.0, 0.0], [1.0, 4.0], [2.0, np.nan])))
    f = fuse_planes(m, a)
    np.testing.assert_allclose([f.z0, f.z1], [1.0, 1.0], rtol=1e-5)
    np.testing.assert_allclose([f.r00, f.r01, f.r10, f.r11], [8 / 9, 0.0, 0.0, 8 / 9],
                               rtol=1e-5)  # Σ a² R
    assert f.diameter == 2.0  # only the sensor that measures size counts


def test_absent_and_unjudged_sensors():
    # An absent sensor never counts, whatever its weight.
    a = sensor_coefficients(np.array([9.0, 0.1]), np.array([True, False]), tau=1.0)
    np.testing.assert_array_equal(a, [1.0, 0.0])
    # A sensor without a weight yet stands aside while another one has one ...
    a = sensor_coefficients(np.array([np.nan, 3.0]), np.array([True, True]), tau=1.0)
    np.testing.assert_array_equal(a, [0.0, 1.0])
    # ... and if nobody has one, the present sensors are averaged.
    a = sensor_coefficients(np.array([np.nan, np.nan]), np.array([True, True]), tau=1.0)
    np.testing.assert_allclose(a, [0.5, 0.5])
    assert not sensor_coefficients(np.array([1.0]), np.array([False]), 1.0).any()


def test_differential_weight_is_zero_for_perfect_reference():
    # Static obstacle, aircraft at 10 m/s east: its relative position moves west 1 m in 0.1 s.
    w = differential_weight_planes(-1.0, 0.0, -10.0, 0.0, 0.1, 0.01, 0.01, 0.3)
    assert w == 0.0
    w = differential_weight_planes(0.0, 0.0, -10.0, 0.0, 0.1, 0.01, 0.01, 0.3)
    assert w == pytest.approx(1.0 / np.sqrt(0.02 + 0.03**2))


def _run(mode: str, steps: int = 60):
    """Static obstacle, aircraft flying at it; sensor 1 claims σ = 0.05 m but is 0.5 m off."""
    cfg = replace(CFG, fusion=replace(CFG.fusion, fusion_mode=mode, gate_chi2=1000.0,
                                      sigma_accel_mps2=0.2))
    rng = np.random.default_rng(4)
    st = init_tracker(1, cfg, 2)
    obstacle = np.array([100.0, 5.0])
    errors = []
    for k in range(steps):
        t = 0.1 * k
        ego = EgoBatch(pos=np.array([[10.0 * t, 0.0]]), heading=np.zeros(1), speed=np.full(1, 10.0))
        z = obstacle + np.stack([rng.normal(0, 0.05, 2), rng.normal(0, 0.5, 2)])
        det = DetectionBatch(z=z[None], R=np.broadcast_to(np.eye(2) * 0.05**2, (1, 2, 2, 2)),
                             diameter=np.full((1, 2), np.nan), sensor_index=np.array([[0, 1]]),
                             valid=np.ones((1, 2), bool), range=np.full((1, 2), 50.0))
        st = tracker_step(st, det, ego, t, cfg)
        assert st.tracks.active[0].sum() == 1
        if k >= 20:
            errors.append(np.linalg.norm(st.tracks.pos[0, 0] - obstacle))
    return st, float(np.sqrt(np.mean(np.square(errors))))


def test_inconsistent_sensor_gets_the_larger_weight_and_is_rejected():
    st, rms = _run("weighted")
    w = st.mem_w[0, 0]
    assert w[1] > w[0] + CFG.fusion.weight_tau  # the corrupted sensor weighs more ...
    assert rms < 0.1  # ... and is rejected: the estimate has the good sensor's quality
    _, rms_both = _run("sequential")  # using both sensors blindly is visibly worse
    assert rms_both > 2 * rms
