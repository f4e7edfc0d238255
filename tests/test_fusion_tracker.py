"""Tracker behaviour: confirmation, convergence, deletion, association, gating, ids, diameter."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.batch import EgoBatch
from companion.config import Config, FusionConfig, SensorConfig
from companion.fusion.detections import DetectionBatch
from companion.fusion.diameter import diameter_gain
from companion.fusion.tracker import init_tracker, tracker_step

SENSORS = (SensorConfig("l0", "laser"), SensorConfig("l1", "laser"), SensorConfig("r0", "radar"))
CFG = Config(sensors=SENSORS)


def ego(B=1, pos=(0.0, 0.0), heading=0.0, speed=0.0):
    return EgoBatch(pos=np.tile(np.asarray(pos, float), (B, 1)), heading=np.full(B, heading),
                    speed=np.full(B, speed))


def dets(points, sigma=0.3, sensor=2, diameter=np.nan):
    """One lane of detections at ``points`` (M, 2); all of one sensor, isotropic R."""
    p = np.asarray(points, float).reshape(1, -1, 2)
    M = p.shape[1]
    return DetectionBatch(z=p, R=np.broadcast_to(np.eye(2) * sigma**2, (1, M, 2, 2)).copy(),
                          diameter=np.full((1, M), diameter, float),
                          sensor_index=np.full((1, M), sensor), valid=np.ones((1, M), bool),
                          range=np.hypot(p[..., 0], p[..., 1]))


def no_dets():
    return dets(np.zeros((0, 2)))


def run_target(steps, p0, v, dt=0.1, sigma=0.3, seed=0, cfg=CFG):
    rng = np.random.default_rng(seed)
    st = init_tracker(1, cfg, 3)
    states = []
    for k in range(steps):
        truth = np.asarray(p0) + np.asarray(v) * k * dt
        st = tracker_step(st, dets([truth + rng.normal(0, sigma, 2)], sigma), ego(), k * dt, cfg)
        states.append(st)
    return states


def test_constant_velocity_target_confirmed_after_m_of_n_and_velocity_converges():
    cfg = replace(CFG, fusion=replace(CFG.fusion, sigma_accel_mps2=0.2))
    states = run_target(150, (50.0, 10.0), (-5.0, 2.0), cfg=cfg)
    tr0, tr1 = states[0].tracks, states[1].tracks
    assert tr0.active[0].sum() == 1 and not tr0.confirmed.any()  # 1 hit: tentative
    assert tr1.confirmed[0].sum() == 1  # 2 of 3: confirmed
    tr = states[-1].tracks
    k = int(np.argmax(tr.active[0]))
    np.testing.assert_allclose(tr.vel[0, k], [-5.0, 2.0], atol=0.3)
    assert np.linalg.norm(tr.pos[0, k] - [50.0 - 5.0 * 14.9, 10.0 + 2.0 * 14.9]) < 0.3
    assert tr.track_id[0, k] == 0 and tr.active[0].sum() == 1


def test_m_of_n_uses_config():
    cfg = replace(CFG, fusion=replace(CFG.fusion, confirm_m=3, confirm_n=4))
    states = run_target(4, (50.0, 10.0), (-5.0, 2.0), cfg=cfg)
    assert [bool(s.tracks.confirmed.any()) for s in states] == [False, False, True, True]


def test_track_without_updates_is_deleted_after_delete_after_s():
    states = run_target(10, (30.0, 0.0), (0.0, 0.0))
    st = states[-1]
    t_last = 0.9
    for t in (1.5, 1.85):
        st = tracker_step(st, no_dets(), ego(), t, CFG)
        assert st.tracks.active[0].sum() == 1
    st = tracker_step(st, no_dets(), ego(), t_last + CFG.fusion.delete_after_s + 0.05, CFG)
    assert not st.tracks.active.any() and (st.tracks.track_id == -1).all()


def test_tentative_track_that_misses_m_of_n_is_dropped():
    st = tracker_step(init_tracker(1, CFG, 3), dets([(30.0, 0.0)]), ego(), 0.0, CFG)
    far = dets([(-30.0, 40.0)])  # something else seen, so these are looks with a miss
    st = tracker_step(st, far, ego(), 0.1, CFG)
    assert st.tracks.track_id[0].tolist().count(0) == 1
    st = tracker_step(st, far, ego(), 0.2, CFG)
    assert 0 not in st.tracks.track_id[0]  # 1 hit of 3 looks: gone long before 1 s


def test_two_crossing_targets_do_not_swap():
    rng = np.random.default_rng(5)
    st = init_tracker(1, CFG, 3)
    dt, sigma = 0.1, 0.2
    a0, va = np.array([0.0, -20.0]), np.array([0.0, 4.0])
    b0, vb = np.array([-20.0, 1.5]), np.array([4.0, 0.0])  # paths cross 1.5 m apart
    ids = None
    for k in range(100):
        pa, pb = a0 + va * k * dt, b0 + vb * k * dt
        order = [pa, pb] if k % 2 else [pb, pa]  # column order must not matter
        st = tracker_step(st, dets([p + rng.normal(0, sigma, 2) for p in order], sigma), ego(),
                          k * dt, CFG)
        tr = st.tracks
        if ids is None:
            ids = [int(tr.track_id[0, np.argmin(np.linalg.norm(tr.pos[0] - p, axis=1))])
                   for p in (pa, pb)]
            assert ids[0] != ids[1]
        for tid, p in zip(ids, (pa, pb), strict=True):
            slot = np.flatnonzero(tr.active[0] & (tr.track_id[0] == tid))
            assert slot.size == 1  # the track survives the crossing ...
            assert np.linalg.norm(tr.pos[0, slot[0]] - p) < 1.0  # ... on its own target


def test_gating_rejects_far_outlier():
    states = run_target(30, (40.0, 0.0), (0.0, 0.0), sigma=0.1)
    st = states[-1]
    tid = st.tracks.track_id[0, st.tracks.active[0]][0]
    before = st.tracks.pos[0, st.tracks.track_id[0] == tid][0]
    st = tracker_step(st, dets([(40.0, 8.0)], 0.1), ego(), 3.0, CFG)
    k = int(np.flatnonzero(st.tracks.track_id[0] == tid)[0])
    np.testing.assert_allclose(st.tracks.pos[0, k], before, atol=0.05)  # not pulled
    assert st.tracks.last_update[0, k] == pytest.approx(2.9)
    new = st.tracks.active[0] & (st.tracks.track_id[0] != tid)
    assert new.sum() == 1  # the outlier starts its own tentative track
    np.testing.assert_allclose(st.tracks.pos[0, new][0], [40.0, 8.0])
    assert not st.tracks.confirmed[0, new].any()


def test_track_ids_unique_and_never_reused():
    rng = np.random.default_rng(9)
    cfg = replace(CFG, fusion=replace(CFG.fusion, max_tracks=3, delete_after_s=0.3))
    st = init_tracker(1, cfg, 3)
    seen: set[int] = set()
    dead: set[int] = set()
    for k in range(120):
        pts = rng.uniform(-100, 100, (rng.integers(0, 4), 2))
        st = tracker_step(st, dets(pts), ego(), k * 0.1, cfg)
        ids = st.tracks.track_id[0, st.tracks.active[0]].tolist()
        assert len(set(ids)) == len(ids)
        assert not dead & set(ids)  # a deleted track's id never comes back
        dead |= seen - set(ids)
        assert (st.tracks.track_id[0, ~st.tracks.active[0]] == -1).all()
        seen |= set(ids)
    assert len(seen) > 10
    assert st.next_id[0] > max(seen)  # ids only ever count up: never reused


def test_diameter_follows_eq1():
    g = diameter_gain(CFG.fusion.diameter_p, CFG.fusion.diameter_n)
    st = init_tracker(1, CFG, 3)
    meas = [1.0, 2.0, 2.5, 3.0, 3.2, 3.5, 3.9, 4.0]
    expect = meas[0]
    for k, d in enumerate(meas):
        st = tracker_step(st, dets([(20.0, 0.0)], 0.05, sensor=0, diameter=d), ego(), k * 0.05,
                          CFG)
        if k:
            expect = expect + g * (d - expect)
        assert st.tracks.diameter[0, st.tracks.active[0]][0] == pytest.approx(expect, rel=1e-12)


def test_radar_only_track_reports_min_diameter():
    st = run_target(3, (30.0, 0.0), (0.0, 0.0))[-1]
    assert st.tracks.diameter[0, st.tracks.active[0]][0] == CFG.fusion.min_diameter_m


def test_time_going_backwards_is_an_error():
    st = tracker_step(init_tracker(1, CFG, 3), no_dets(), ego(), 1.0, CFG)
    with pytest.raises(ValueError, match="backwards"):
        tracker_step(st, no_dets(), ego(), 0.5, CFG)


def test_inputs_are_not_mutated():
    st = run_target(5, (30.0, 0.0), (1.0, 0.0))[-1]
    snap = (st.tracks.x.copy(), st.tracks.P.copy(), st.mem_w.copy(), st.hits.copy())
    tracker_step(st, dets([(31.0, 0.0), (-5.0, 3.0)]), ego(), 0.6, CFG)
    for a, b in zip(snap, (st.tracks.x, st.tracks.P, st.mem_w, st.hits), strict=True):
        np.testing.assert_array_equal(a, b)


def test_fusion_config_defaults_are_the_spec():
    f = FusionConfig()
    assert (f.gate_chi2, f.confirm_m, f.confirm_n, f.delete_after_s) == (9.21, 2, 3, 1.0)


def test_a_detection_inside_a_gate_but_not_taken_starts_no_track():
    """The initiator's candidates (``unexplained``): a second detection of the same sensor
    inside a confirmed track's gate is not associated (one per track and sensor) and does
    not start a track either; one outside every gate does."""
    st = run_target(10, (40.0, 0.0), (0.0, 0.0), sigma=0.3)[-1]
    assert st.tracks.active[0].sum() == 1 and st.tracks.confirmed[0].any()
    inside = tracker_step(st, dets([(40.0, 0.0), (40.0, 0.4)], 0.3), ego(), 1.0, CFG)
    assert inside.tracks.active[0].sum() == 1
    outside = tracker_step(st, dets([(40.0, 0.0), (40.0, 9.0)], 0.3), ego(), 1.0, CFG)
    assert outside.tracks.active[0].sum() == 2
