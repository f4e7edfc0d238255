"""The closed loop through the real core: avoidance works, scenarios are collision-leading,
runs are deterministic, and a lane of a batch equals the same lane run alone."""

from __future__ import annotations

import numpy as np
import pytest

from companion.batch import EgoBatch
from companion.fusion.tracker import init_tracker
from sitl.fastsim import loop
from sitl.fastsim.evaluate import evaluate, symmetric_yaws
from sitl.fastsim.loop import SimSettings, run, take_lanes
from sitl.fastsim.metrics import collisions
from sitl.fastsim.scenarios import Table4, generate
from sitl.fastsim.world import Circle, Lane, build_world


def _ahead():
    """Static obstacles dead ahead on a straight path, at three speeds and sizes."""
    return build_world([Lane((Circle(100, 0, 1.5),), ((400, 0),), 12.0),
                        Lane((Circle(100, 0, 1.5),), ((400, 0),), 9.0),
                        Lane((Circle(70, 0, 0.5),), ((400, 0),), 15.0)])


@pytest.mark.parametrize("name", [pytest.param("laser_forward.yaml", marks=pytest.mark.slow),
                                  "radar_forward.yaml"])
def test_a_static_obstacle_dead_ahead_is_avoided(layout, name):
    cfg = layout(name)
    world = _ahead()
    keys = np.random.SeedSequence(1).spawn(3)
    blind = run(world, cfg, keys, settings=SimSettings(avoid=False))
    assert collisions(blind.d_min, blind.zones, blind.valid).all()  # on a collision course
    res = run(world, cfg, keys)
    assert not collisions(res.d_min, res.zones, res.valid).any()
    assert np.all(res.d_min[:, 0] > res.zones.r_c[:, 0] + 0.5)
    assert res.d_min[0, 0] > res.zones.r_s[0, 0]  # at 12 m/s it keeps even the safety zone
    assert np.all(res.t_end < 20.0)  # every lane finished: obstacle passed


def test_generated_scenarios_collide_without_avoidance_and_follow_table4(layout):
    cfg = layout("set_c.yaml")
    scen = generate(12, 3, cfg)
    blind = run(scen.world, cfg, scen.noise_keys, settings=SimSettings(avoid=False))
    assert collisions(blind.d_min, blind.zones, blind.valid).all()
    spec, obs = Table4(), scen.world.obstacles
    counts = obs.valid.sum(axis=1)
    assert np.all((counts >= 1) & (counts <= 4))
    r = obs.radius[obs.valid]
    assert np.all((r >= 0.5) & (r <= 2.0))
    speeds = np.hypot(obs.vel[..., 0], obs.vel[..., 1])[obs.valid]
    assert np.all((speeds == 0.0) | ((speeds >= 5.0) & (speeds <= 15.0)))
    assert np.all((scen.world.speed >= 8.0) & (scen.world.speed <= 15.0))
    assert set(scen.shapes) <= set(spec.shapes)


@pytest.mark.slow
def test_scenario_sets_are_fixed_by_the_seed_and_prefix_stable(layout):
    cfg = layout("set_a.yaml")
    a, b, c = generate(8, 11, cfg), generate(8, 11, cfg), generate(4, 11, cfg)
    assert np.array_equal(a.world.obstacles.p0, b.world.obstacles.p0)
    assert np.array_equal(a.world.obstacles.p0[:4], c.world.obstacles.p0)
    assert not np.array_equal(a.world.obstacles.p0, generate(8, 12, cfg).world.obstacles.p0)
    sa, _ = evaluate(cfg, a, symmetric_yaws(cfg, np.radians([20.0])))
    sb, _ = evaluate(cfg, b, symmetric_yaws(cfg, np.radians([20.0])))
    assert sa[0].metric == sb[0].metric


@pytest.mark.slow  # 3.5-5.4 s under the lean tier's load: the slow tier
def test_a_lane_of_a_layout_batch_equals_that_lane_run_alone(layout):
    cfg = layout("set_c.yaml")
    scen = generate(5, 2, cfg)
    yaws = symmetric_yaws(cfg, np.radians([10.0, 35.0]))
    summaries, batch = evaluate(cfg, scen, yaws)
    lane = 5 + 3  # layout 1 (35°), scenario 3
    alone = run(scen.world.take([3]), cfg, [scen.noise_keys[3]], yaws[1:2])
    assert np.array_equal(batch.d_min[lane], alone.d_min[0])
    assert batch.t_end[lane] == alone.t_end[0]
    assert summaries[0].n == summaries[1].n == 5
    # Different layouts on the same scenarios see different outcomes somewhere.
    assert not np.array_equal(batch.d_min[:5], batch.d_min[5:])


def test_bad_lane_inputs_are_rejected(layout):
    cfg = layout("set_c.yaml")
    world = _ahead()
    with pytest.raises(ValueError, match="noise key"):
        run(world, cfg, [np.random.SeedSequence(1)])
    with pytest.raises(ValueError, match="mount_yaw"):
        run(world, cfg, np.random.SeedSequence(1).spawn(3), np.zeros((3, 1)))


@pytest.mark.slow
def test_retiring_finished_lanes_changes_no_result(monkeypatch, layout):
    """A run retires done lanes from its batch; a run with a hook never does. Both agree
    bit for bit, metrics, end times and (recorded) trajectories."""
    cfg = layout("set_c.yaml")
    scen = generate(8, 2, cfg)
    world = scen.world.take(np.tile(np.arange(8), 2))
    keys, yaws = scen.noise_keys * 2, np.repeat(symmetric_yaws(cfg, np.radians([10.0, 35.0])),
                                                8, axis=0)
    sizes = []
    spy = loop.fusion_step
    monkeypatch.setattr(loop, "fusion_step",
                        lambda st, fr, ego, t, c: sizes.append(ego.size) or spy(st, fr, ego, t, c))
    whole = run(world, cfg, keys, yaws, on_step=lambda *_: None)
    assert set(sizes) == {16}
    sizes.clear()
    cut = run(world, cfg, keys, yaws)
    assert sizes[0] == 16 and sizes[-1] < 16  # lanes were retired on the way
    assert cut.steps == whole.steps
    assert np.array_equal(cut.d_min, whole.d_min) and np.array_equal(cut.t_end, whole.t_end)
    rec = SimSettings(record=True, tail_s=0.5)
    a, b = run(world, cfg, keys, yaws, rec), run(world, cfg, keys, yaws, rec, lambda *_: None)
    assert np.array_equal(a.trajectory, b.trajectory, equal_nan=True)
    assert np.array_equal(a.engaged, b.engaged) and np.array_equal(a.d_min, b.d_min)


def test_take_lanes_cuts_every_lane_field_and_keeps_the_memory_layout(layout):
    cfg = layout("set_c.yaml")
    state = init_tracker(5, cfg, len(cfg.sensors))
    idx = np.array([3, 1, 3])
    cut = take_lanes(state, idx)
    for whole, part in [(state.tracks.x, cut.tracks.x), (state.tracks.P, cut.tracks.P),
                        (state.mem_z, cut.mem_z), (state.next_id, cut.next_id)]:
        assert np.array_equal(part, whole[idx])
        assert np.argsort(part.strides).tolist() == np.argsort(whole.strides).tolist()
    assert cut.tracks.active.shape == (3, cfg.fusion.max_tracks) and np.isnan(cut.t)
    with pytest.raises(TypeError, match="lane axis"):  # speed has 4 entries for 5 lanes
        take_lanes(EgoBatch(np.zeros((5, 2)), np.zeros(5), np.zeros(4)), idx)
