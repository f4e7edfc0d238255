"""guidance_step: swirl freezing, precedence, batch-lane equivalence, no NaN, closed loop."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.avoid.fields import scaled_radii
from companion.avoid.guidance import AvoidState, guidance_step, init_avoid_state
from companion.avoid.limits import limit_turn
from companion.avoid.path import PathBatch
from companion.batch import EgoBatch, TrackBatch
from companion.config import Airframe, AvoidanceConfig, Config
from companion.geometry import G
from tests.avoid_helpers import closest_point, ego, path, truth_tracks

CFG = Config(airframe=Airframe(speed_mps=12.0, max_yaw_rate_rad_s=math.radians(168.0)),
             avoidance=AvoidanceConfig(r_c_m=2.0, r_s_m=3.0, r_a_m=6.0))
EAST = path([[0, 0], [1000, 0]])
DT = 0.02


def step(tracks, state=None, pos=(0.0, 0.0), heading=0.0, cfg=CFG, p=EAST, dt=DT, speed=12.0):
    state = init_avoid_state(p, cfg) if state is None else state
    return guidance_step(state, ego([pos], [heading], speed), tracks, p, dt, cfg, 120.0)


def test_no_threat_follows_the_path_and_reports_nothing():
    g, s = step(truth_tracks([[(40.0, 30.0, 0.0, 0.0, 1.0)]]))
    assert not g.engaged[0] and g.track_id[0] == -1
    assert g.course[0] == pytest.approx(0.0) and g.turn_rate[0] == 0.0 and g.roll[0] == 0.0
    assert s.swirl_side[0].tolist() == [0, 0, 0, 0]


def test_conflict_outside_r_a_does_not_repel_yet():
    g, s = step(truth_tracks([[(30.0, 0.0, 0.0, 0.0, 1.0)]]))
    assert not g.engaged[0] and g.turn_rate[0] == 0.0
    assert s.swirl_track[0, 0] == -1  # not latched either


def test_head_on_static_turns_right_and_reports_the_track():
    g, s = step(truth_tracks([[(5.0, 0.0, 0.0, 0.0, 1.0)]], ids=[[7]]))
    assert g.engaged[0] and g.track_id[0] == 7
    assert g.turn_rate[0] < 0.0 and g.roll[0] < 0.0  # clockwise = right in ENU
    assert s.swirl_side[0, 0] == 1.0 and s.swirl_track[0, 0] == 7


def test_driving_track_is_the_earliest_t_cpa():
    tracks = truth_tracks([[(5.5, 0.3, 0.0, 0.0, 1.0), (4.0, -0.2, 0.0, 0.0, 1.0)]], ids=[[3, 9]])
    g, _ = step(tracks)
    assert g.engaged[0] and g.track_id[0] == 9


def test_swirl_side_frozen_inside_r_a_and_released_after():
    s = None
    # obstacle slightly LEFT of the track -> pass right (+1)
    g, s = step(truth_tracks([[(5.0, 0.4, 0.0, 0.0, 1.0)]], ids=[[4]]), s)
    assert s.swirl_side[0, 0] == 1.0 and g.turn_rate[0] < 0
    # the (noisy) track jumps to the RIGHT of the line while still inside R_a: side stays
    g, s = step(truth_tracks([[(5.0, -0.4, 0.0, 0.0, 1.0)]], ids=[[4]]), s)
    assert s.swirl_side[0, 0] == 1.0 and g.turn_rate[0] < 0
    # the same track, moved to another slot, keeps its frozen side
    moved = truth_tracks([[(90.0, 50.0, 0.0, 0.0, 1.0), (5.0, -0.4, 0.0, 0.0, 1.0)]],
                         ids=[[11, 4]])
    g, s = step(moved, s)
    assert s.swirl_side[0].tolist()[:2] == [0.0, 1.0] and g.turn_rate[0] < 0
    # it leaves R_a (surface 6 m away): released
    g, s = step(truth_tracks([[(7.0, -0.4, 0.0, 0.0, 1.0)]], ids=[[4]]), s)
    assert s.swirl_side[0].tolist() == [0, 0, 0, 0] and s.swirl_track[0, 0] == -1
    # re-entering on the right side now gives a left pass (−1)
    g, s = step(truth_tracks([[(5.0, -0.4, 0.0, 0.0, 1.0)]], ids=[[4]]), s)
    assert s.swirl_side[0, 0] == -1.0 and g.turn_rate[0] > 0


def test_a_new_track_in_a_reused_slot_does_not_inherit_the_side():
    _, s = step(truth_tracks([[(5.0, 0.4, 0.0, 0.0, 1.0)]], ids=[[4]]))
    g, s = step(truth_tracks([[(5.0, -0.4, 0.0, 0.0, 1.0)]], ids=[[5]]), s)
    assert s.swirl_side[0, 0] == -1.0 and s.swirl_track[0, 0] == 5 and g.turn_rate[0] > 0


def test_latched_track_keeps_repelling_after_the_conflict_clears():
    _, s = step(truth_tracks([[(5.0, 0.4, 0.0, 0.0, 1.0)]], ids=[[4]]))
    # now 4.2 m abeam-ish ahead: CPA miss 4.2 m > R_conf 3.5 m, but still inside R_a
    g, _ = step(truth_tracks([[(3.0, 4.2, 0.0, 0.0, 1.0)]], ids=[[4]]), s)
    assert g.engaged[0]
    g_fresh, _ = step(truth_tracks([[(3.0, 4.2, 0.0, 0.0, 1.0)]], ids=[[4]]))
    assert not g_fresh.engaged[0]


def test_inner_zone_overrides_the_course_straight_away():
    cfg = replace(CFG, airframe=replace(CFG.airframe, max_yaw_rate_rad_s=math.radians(360.0)))
    # dt = 1 s and 360 °/s: the limited course equals the raw command
    g, _ = step(truth_tracks([[(1.5, 1.0, 0.0, 0.0, 0.0)]]), cfg=cfg, dt=1.0)
    assert g.engaged[0]
    assert g.course[0] == pytest.approx(math.atan2(-1.0, -1.5))


def test_turn_rate_is_limited_and_roll_is_coordinated():
    g, _ = step(truth_tracks([[(4.0, 0.0, 0.0, 0.0, 1.0)]]))
    omega = CFG.airframe.max_yaw_rate_rad_s
    assert abs(g.turn_rate[0]) == pytest.approx(omega)
    assert math.tan(g.roll[0]) == pytest.approx(g.turn_rate[0] * 12.0 / G)


@pytest.mark.parametrize("swirl", ["cpa", "goal"])
def test_no_nan_in_degenerate_geometry(swirl):
    cfg = replace(CFG, avoidance=replace(CFG.avoidance, swirl_side=swirl))
    p = path([[0, 0], [0, 0], [0, 0]])  # zero-length legs, UAV on every waypoint
    tracks = truth_tracks([[(0.0, 0.0, 0.0, 0.0, 2.0), (0.0, 0.0, 0.0, 0.0, float("nan")),
                            (0.0, 0.0, 1e-300, -1e-300, 1.0)]])
    g, s = step(tracks, p=p, speed=0.0, cfg=cfg)
    for f in fields(g):
        assert np.all(np.isfinite(getattr(g, f.name))), f.name
    assert np.all(np.isfinite(s.swirl_side)) and set(s.swirl_side[0, :3]) <= {-1.0, 1.0}


def _random_batch(seed: int, b: int, near: float):
    """Random lanes: tracks in a disc of radius 60 m, a fraction ``near`` of them close."""
    rng = np.random.default_rng(seed)
    k = CFG.fusion.max_tracks
    x = np.zeros((b, k, 4))
    r = np.where(rng.random((b, k)) < near, rng.uniform(0, 8, (b, k)), rng.uniform(8, 60, (b, k)))
    a = rng.uniform(-1.2, 1.2, (b, k))
    x[..., 0], x[..., 2] = r * np.cos(a), r * np.sin(a)
    x[..., 1], x[..., 3] = rng.normal(0, 5, (b, k)), rng.normal(0, 5, (b, k))
    act = rng.random((b, k)) < 0.8
    # velocity variances 0.01-25 (m/s)²: some tracks' velocities are significant, some not
    P = np.eye(4) * rng.uniform(0.01, 25.0, (b, k))[..., None, None]
    tracks = TrackBatch(x=x, P=P, active=act,
                        confirmed=act & (rng.random((b, k)) < 0.9),
                        diameter=np.where(rng.random((b, k)) < 0.2, np.nan,
                                          rng.uniform(0.2, 4, (b, k))),
                        track_id=np.where(act, rng.permutation(b * k).reshape(b, k), -1),
                        last_update=np.zeros((b, k)))
    wp = np.cumsum(rng.uniform(-50, 100, (b, 4, 2)), axis=1)
    paths = PathBatch(wp, rng.integers(1, 5, b))
    e = EgoBatch(pos=rng.normal(0, 2, (b, 2)), heading=rng.uniform(-0.5, 0.5, b),
                 speed=rng.uniform(0, 15, b))
    return tracks, paths, e


def _lane(obj, i):
    return type(obj)(**{f.name: getattr(obj, f.name)[i:i + 1] for f in fields(obj)})


@pytest.mark.parametrize("swirl", ["cpa", "goal"])
@pytest.mark.parametrize(("seed", "near"), [(1, 0.05), (2, 0.5), (3, 0.95)])
def test_lane_k_of_a_batch_equals_lane_k_alone(seed, near, swirl):
    b = 64
    cfg = replace(CFG, avoidance=replace(CFG.avoidance, swirl_side=swirl))
    tracks, paths, e = _random_batch(seed, b, near)
    state = init_avoid_state(paths, cfg)
    g1, s1 = guidance_step(state, e, tracks, paths, DT, cfg, 120.0)
    g2, s2 = guidance_step(s1, e, tracks, paths, DT, cfg, 120.0)  # with frozen sides
    assert g2.engaged.any() and not g2.engaged.all()
    for i in range(b):
        p_i = PathBatch(paths.waypoints[i:i + 1], paths.n_waypoints[i:i + 1])
        h1, r1 = guidance_step(_lane(state, i), _lane(e, i), _lane(tracks, i), p_i, DT, cfg,
                               120.0)
        h2, r2 = guidance_step(r1, _lane(e, i), _lane(tracks, i), p_i, DT, cfg, 120.0)
        for whole, alone in [(g1, h1), (s1, r1), (g2, h2), (s2, r2)]:
            for f in fields(whole):
                np.testing.assert_allclose(getattr(alone, f.name)[0], getattr(whole, f.name)[i],
                                           rtol=0, atol=1e-12, err_msg=f"lane {i} {f.name}")


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.floats(1e-3, 0.5), st.sampled_from(["cpa", "goal"]))
def test_guidance_turn_rate_never_above_omega_max(seed, dt, swirl):
    cfg = replace(CFG, avoidance=replace(CFG.avoidance, swirl_side=swirl))
    tracks, paths, e = _random_batch(seed, 16, 0.5)
    g, s = guidance_step(init_avoid_state(paths, cfg), e, tracks, paths, dt, cfg, 120.0)
    assert np.all(np.abs(g.turn_rate) <= CFG.airframe.max_yaw_rate_rad_s)
    assert np.all(np.isfinite(g.course)) and np.all(np.isfinite(g.roll))
    assert isinstance(s, AvoidState)


def fly(cfg: Config, obstacle, diameter, t_max=80.0, dt=DT, x_end=550.0):
    """Kinematic closed loop on ground-truth tracks.

    Returns (min surface distance, trajectory (N, 2), engaged ever, final cross-track).
    """
    p = path([[0, 0], [300, 0], [600, 0]])
    state = init_avoid_state(p, cfg)
    v = cfg.airframe.speed_mps
    pos, hd = np.zeros((1, 2)), np.zeros(1)
    ox, oy, vx, vy = obstacle
    d_min, traj, engaged = np.inf, [], False
    for i in range(round(t_max / dt)):
        t = i * dt
        tracks = truth_tracks([[(ox + vx * t, oy + vy * t, vx, vy, diameter)]])
        g, state = guidance_step(state, EgoBatch(pos, hd, np.array([v])), tracks, p, dt, cfg,
                                 120.0)
        engaged |= bool(g.engaged[0])
        _, hd = limit_turn(hd, g.course, dt, cfg.airframe.max_yaw_rate_rad_s)
        pos = pos + v * dt * np.stack([np.cos(hd), np.sin(hd)], -1)
        centre = (ox + vx * (t + dt), oy + vy * (t + dt))
        d_min = min(d_min, math.hypot(pos[0, 0] - centre[0], pos[0, 1] - centre[1]) - diameter / 2)
        traj.append((pos[0, 0], pos[0, 1]))
        if pos[0, 0] > x_end:
            break
    return d_min, np.array(traj), engaged, closest_point(p, pos)[1][0]


def scaled(speed, omega_dps):
    af = Airframe(speed_mps=speed, max_yaw_rate_rad_s=math.radians(omega_dps))
    r_c, r_s, r_a = scaled_radii(af, 0.5)
    return Config(airframe=af, avoidance=AvoidanceConfig(r_c_m=r_c, r_s_m=r_s, r_a_m=r_a))


@pytest.mark.parametrize(("speed", "omega_dps", "diameter"),
                         [(8.0, 168.0, 4.0), (12.0, 168.0, 1.0), (15.0, 45.0, 2.0)])
@pytest.mark.slow
def test_closed_loop_passes_a_static_obstacle_outside_r_s_and_rejoins(speed, omega_dps, diameter):
    cfg = scaled(speed, omega_dps)
    d_min, traj, engaged, cross_track = fly(cfg, (150.0, 0.0, 0.0, 0.0), diameter)
    assert engaged
    assert d_min >= cfg.avoidance.r_s_m  # never inside the safety zone
    assert traj[-1, 0] > 550.0  # got there
    assert np.max(np.abs(traj[:, 1])) > cfg.avoidance.r_s_m  # it did go round
    assert cross_track < 1.0  # back on the global path
    # passed on the right (head-on default): south of the obstacle when abeam
    abeam = np.argmin(np.abs(traj[:, 0] - 150.0))
    assert traj[abeam, 1] < 0


@pytest.mark.slow  # 3.5-5.4 s under the lean tier's load: the slow tier
def test_closed_loop_head_on_mover_passes_on_the_configured_side():
    cfg = scaled(12.0, 168.0)
    left = replace(cfg, avoidance=replace(cfg.avoidance, head_on_side="left"))
    for c, sign in [(cfg, -1.0), (left, 1.0)]:
        d_min, traj, _, _ = fly(c, (200.0, 0.0, -6.0, 0.0), 2.0, x_end=300.0)
        assert d_min > c.avoidance.r_c_m
        y_at_pass = traj[np.argmax(np.abs(traj[:, 1])), 1]
        assert np.sign(y_at_pass) == sign


def _crossing_pass(cfg: Config, from_right: bool):
    """Fly past an obstacle crossing at 10 m/s on an exact collision course (it reaches the
    path point x = 120 m when the UAV does). Returns (d_min, behind?): behind = when the
    UAV crosses the obstacle's track it is on the part the obstacle has already left."""
    v = cfg.airframe.speed_mps
    t_c = 120.0 / v
    sign = -1.0 if from_right else 1.0  # from the right = from the south, flying north
    obstacle = (120.0, sign * 10.0 * t_c, 0.0, -sign * 10.0)
    d_min, traj, engaged, _ = fly(cfg, obstacle, 2.0, t_max=30.0, x_end=170.0)
    assert engaged
    i = int(np.argmax(traj[:, 0] >= 120.0))  # first sample across the obstacle's track
    t = (i + 1) * DT
    obs_y = obstacle[1] + obstacle[3] * t
    behind = (traj[i, 1] < obs_y) if from_right else (traj[i, 1] > obs_y)
    return d_min, behind


@pytest.mark.parametrize("from_right", [True, False])
@pytest.mark.slow
def test_closed_loop_crossing_obstacle_is_passed_behind(from_right):
    base = scaled(8.0, 168.0)
    cfg = replace(base, avoidance=replace(base.avoidance, swirl_side="cpa"))
    d_min, behind = _crossing_pass(cfg, from_right)
    assert behind
    assert d_min >= cfg.avoidance.r_s_m
    for head_on in ("right", "left"):  # the head-on default does not decide it
        c = replace(cfg, avoidance=replace(cfg.avoidance, head_on_side=head_on))
        assert _crossing_pass(c, from_right)[1]


@pytest.mark.parametrize("from_right", [True, False])
@pytest.mark.slow
def test_goal_mode_keeps_the_paper_rule_and_passes_in_front(from_right):
    """``swirl_side: goal`` is the geometric rule: the obstacle starts off to one side of the
    path, so the UAV turns away from that side, across the obstacle's path."""
    cpa = scaled(8.0, 168.0)
    assert cpa.avoidance.swirl_side == "cpa"  # the default
    goal = replace(cpa, avoidance=replace(cpa.avoidance, swirl_side="goal"))
    d_goal, behind = _crossing_pass(goal, from_right)
    assert not behind
    assert d_goal < _crossing_pass(cpa, from_right)[0]


def test_swirl_side_config_key_parses_round_trips_and_rejects_typos():
    from companion.config import ConfigError, dump_config, parse_config
    assert parse_config({}).avoidance.swirl_side == "cpa"
    cfg = parse_config({"avoidance": {"swirl_side": "goal"}})
    assert cfg.avoidance.swirl_side == "goal"
    assert parse_config(dump_config(cfg)).avoidance.swirl_side == "goal"
    with pytest.raises(ConfigError, match=r"avoidance\.swirl_side"):
        parse_config({"avoidance": {"swirl_side": "behind"}})
