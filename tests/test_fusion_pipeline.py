"""fusion_step end to end: frames to tracks, and lane k of a batch == lane k alone."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np
import pytest

from companion.batch import EgoBatch, SensorFrameBatch
from companion.config import Config, SensorConfig
from companion.fusion.detections import frames_to_detections
from companion.fusion.pipeline import fusion_step, init_tracker
from companion.fusion.tracker import tracker_predict, tracker_step

SENSORS = (
    SensorConfig("l0", "laser", mount_yaw_rad=math.radians(10)),
    SensorConfig("lidar", "lidar", fov_rad=math.radians(40), range_m=100.0),
    SensorConfig("r0", "radar", range_m=120.0, fov_rad=math.radians(50), accuracy_m=0.22),
)
CFG = Config(sensors=SENSORS)
LIDAR_BEARINGS = np.arange(-40, 41) * SENSORS[1].angular_step_rad


def _circle_ranges(rel, radius, bearings):
    """(B, N) ranges of beams (bearings (B, N) in the world-aligned sensor frame)."""
    d = np.stack([np.cos(bearings), np.sin(bearings)], -1)
    out = np.full(bearings.shape, np.inf)
    for j in range(rel.shape[1]):
        b = (d * rel[:, j, None, :]).sum(-1)
        disc = b * b - ((rel[:, j] ** 2).sum(-1) - radius[:, j] ** 2)[:, None]
        hit = np.where(disc >= 0, b - np.sqrt(np.abs(disc)), np.inf)
        out = np.minimum(out, np.where(hit > 0, hit, np.inf))
    return np.where(out < 100.0, out, np.nan)


def make_frames(rng, ego, obstacles, radius, fresh_p=0.9):
    """Noisy laser, LIDAR and radar looks at circular obstacles for every lane."""
    B = ego.size
    rel = obstacles - ego.pos[:, None, :]
    frames = []
    for i, s in enumerate(SENSORS):
        yaw = np.full(B, s.mount_yaw_rad)
        fresh = rng.random(B) < fresh_p
        if s.kind == "radar":
            r = np.hypot(rel[..., 0], rel[..., 1])
            b = np.arctan2(rel[..., 1], rel[..., 0]) - ego.heading[:, None] - yaw[:, None]
            vis = (np.abs(b) < s.fov_rad / 2) & (r < s.range_m)
            ranges = np.where(vis, r + rng.normal(0, s.sigma_range_m, r.shape), np.nan)
            bear = np.where(vis, b + rng.normal(0, s.sigma_bearing_rad, r.shape), 0.0)
        else:
            local = LIDAR_BEARINGS if s.kind == "lidar" else np.zeros(1)
            world = local[None, :] + ego.heading[:, None] + yaw[:, None]
            ranges = _circle_ranges(rel, radius, world)
            ranges = ranges + rng.normal(0, s.sigma_range_m, ranges.shape)
            bear = local
        frames.append(SensorFrameBatch(kind=s.kind, sensor_index=i, ranges=ranges,
                                       bearings=bear, mount_yaw=yaw, sigma_r=s.sigma_range_m,
                                       sigma_a=s.sigma_bearing_rad, fresh=fresh))
    return frames


def lane(obj, k):
    """Lane k of a batch dataclass (frames: per-lane arrays only)."""
    out = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray) and not (f.name == "bearings" and v.ndim == 1):
            v = v[k:k + 1]
        out[f.name] = v
    return replace(obj, **out)


def scenario(B, steps, seed):
    rng = np.random.default_rng(seed)
    obstacles = np.stack([rng.uniform(20, 70, (B, 3)), rng.uniform(-15, 15, (B, 3))], -1)
    velocities = rng.uniform(-5, 5, (B, 3, 2))
    radius = rng.uniform(0.5, 2.0, (B, 3))
    heading = rng.uniform(-0.2, 0.2, B)
    speed = rng.uniform(8, 15, B)
    out = []
    for k in range(steps):
        t = 0.05 * k
        pos = (speed * t)[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
        ego = EgoBatch(pos=pos, heading=heading, speed=speed)
        out.append((t, ego, make_frames(rng, ego, obstacles + velocities * t, radius)))
    return out


def test_lane_k_of_a_batch_equals_lane_k_alone():
    B, steps = 6, 25
    run = scenario(B, steps, seed=3)
    batch = init_tracker(B, CFG, len(SENSORS))
    singles = [init_tracker(1, CFG, len(SENSORS)) for _ in range(B)]
    for t, ego, frames in run:
        batch = fusion_step(batch, frames, ego, t, CFG)
        for k in range(B):
            singles[k] = fusion_step(singles[k], [lane(f, k) for f in frames], lane(ego, k), t,
                                     CFG)
            one, many = singles[k].tracks, batch.tracks
            for name in ("active", "confirmed", "track_id"):
                np.testing.assert_array_equal(getattr(many, name)[k], getattr(one, name)[0])
            for name in ("x", "P", "diameter", "last_update"):
                np.testing.assert_allclose(getattr(many, name)[k], getattr(one, name)[0],
                                           rtol=0, atol=1e-12)
            np.testing.assert_allclose(batch.mem_w[k], singles[k].mem_w[0], rtol=0, atol=1e-12)
    assert batch.tracks.confirmed.sum() >= B  # the scenario really tracks something


def test_obstacles_are_tracked_where_they_are():
    B, steps = 4, 40
    run = scenario(B, steps, seed=8)
    st = init_tracker(B, CFG, len(SENSORS))
    for t, ego, frames in run:
        st = fusion_step(st, frames, ego, t, CFG)
    rng = np.random.default_rng(8)  # replay the scenario's truth
    obstacles = np.stack([rng.uniform(20, 70, (B, 3)), rng.uniform(-15, 15, (B, 3))], -1)
    velocities = rng.uniform(-5, 5, (B, 3, 2))
    truth = obstacles + velocities * run[-1][0]
    tr = st.tracks
    matched = 0
    for b in range(B):
        fresh = tr.confirmed[b] & (tr.last_update[b] >= run[-1][0] - 0.1)
        for k in np.flatnonzero(fresh):
            d = np.linalg.norm(truth[b] - tr.pos[b, k], axis=1)
            assert d.min() < 3.0  # a track being updated sits on an obstacle (centre or front)
            matched += 1
    assert matched >= B


def test_detections_are_in_the_world_frame():
    ego = EgoBatch(pos=np.array([[100.0, 50.0]]), heading=np.array([math.pi / 2]),
                   speed=np.array([10.0]))
    frame = SensorFrameBatch(kind="radar", sensor_index=2, ranges=np.array([[30.0, np.nan]]),
                             bearings=np.array([[0.0, 0.0]]), mount_yaw=np.array([0.0]),
                             sigma_r=0.1, sigma_a=0.001, fresh=np.array([True]))
    det = frames_to_detections([frame], ego, CFG)
    assert det.valid.tolist() == [[True, False]]
    np.testing.assert_allclose(det.z[0, 0], [100.0, 80.0 * 1.0000005], rtol=1e-6)
    # Radial error now lies along world y, cross-range along x.
    assert det.R[0, 0, 1, 1] == pytest.approx(0.01, rel=1e-3)
    assert det.R[0, 0, 0, 0] == pytest.approx((30 * 0.001) ** 2, rel=1e-2)
    assert np.isnan(det.diameter[0, 0])


def test_stale_frames_give_no_detections_and_bad_frames_raise():
    ego = EgoBatch(pos=np.zeros((2, 2)), heading=np.zeros(2), speed=np.ones(2))
    frame = SensorFrameBatch(kind="laser", sensor_index=0, ranges=np.array([[20.0], [20.0]]),
                             bearings=np.zeros(1), mount_yaw=np.zeros(2), sigma_r=0.07,
                             sigma_a=0.001, fresh=np.array([True, False]))
    det = frames_to_detections([frame], ego, CFG)
    assert det.valid[:, 0].tolist() == [True, False] and det.looked.tolist() == [True, False]
    with pytest.raises(ValueError, match="ranges must be"):
        frames_to_detections([replace(frame, ranges=np.array([20.0, 20.0]))], ego, CFG)
    with pytest.raises(ValueError, match="outside the layout"):
        frames_to_detections([replace(frame, sensor_index=7)], ego, CFG)


def test_ego_heading_unit_is_the_heading_and_is_shared():
    e = EgoBatch(pos=np.zeros((3, 2)), heading=np.array([0.0, 1.0, -2.5]), speed=np.full(3, 4.0))
    c, s = e.heading_unit
    np.testing.assert_array_equal(c, np.cos(e.heading))
    np.testing.assert_array_equal(s, np.sin(e.heading))
    assert e.heading_unit is e.heading_unit  # worked out once per EgoBatch
    np.testing.assert_array_equal(e.vel, 4.0 * np.stack([c, s], -1))


@pytest.mark.parametrize("mode", ["weighted", "sequential"])
def test_predicting_with_no_look_is_a_step_with_looks_at_nothing(mode):
    """``tracker_predict`` (how stamped frames are carried on to the step's time) is bit for
    bit the full ``tracker_step`` fed the same frames marked not fresh, at every step of a
    tracked scenario, deletions by age included."""
    cfg = replace(CFG, fusion=replace(CFG.fusion, fusion_mode=mode, delete_after_s=0.35))
    B = 6
    state = init_tracker(B, cfg, len(SENSORS))
    for t, ego, frames in scenario(B, 25, seed=5):
        state = fusion_step(state, frames, ego, t, cfg)
        later = t + 0.07
        quiet = [replace(f, fresh=np.zeros_like(f.fresh)) for f in frames]
        full = tracker_step(state, frames_to_detections(quiet, ego, cfg), ego, later, cfg)
        fast = tracker_predict(state, later, cfg)
        for f in fields(full.tracks):
            np.testing.assert_array_equal(getattr(fast.tracks, f.name),
                                          getattr(full.tracks, f.name), err_msg=f.name)
        for name in ("mem_w", "mem_z", "mem_var", "mem_t", "t", "hits", "looks",
                     "diameter_known", "next_id"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(full, name),
                                          err_msg=name)
    assert state.tracks.confirmed.sum() >= B  # the scenario really tracks something
