"""L1 navigation and waypoint sequencing: geometry (lean) and flown on JSBSim (slow)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sitl.flight.aircraft import AircraftState
from sitl.flight.autopilot import roll_for_lateral_accel
from sitl.flight.navigation import (
    L1Controller,
    L1Params,
    Waypoint,
    WaypointSequencer,
)
from sitl.flight.sim import FlightSim


def _at(n: float, e: float, course_deg: float, v: float = 12.0) -> AircraftState:
    c = math.radians(course_deg)
    return AircraftState(north_m=n, east_m=e, vn_mps=v * math.cos(c), ve_mps=v * math.sin(c),
                         groundspeed_mps=v, airspeed_mps=v, course_rad=c % (2 * math.pi))


def test_l1_on_track_and_aligned_flies_straight() -> None:
    l1 = L1Controller()
    assert l1.waypoint(_at(50.0, 0.0, 0.0), (0.0, 0.0), (200.0, 0.0)) == pytest.approx(0.0)
    assert l1.crosstrack_error_m == pytest.approx(0.0)


@given(st.floats(1.0, 40.0), st.floats(0.0, 60.0))
def test_l1_steers_back_toward_the_leg(offset: float, course: float) -> None:
    """Right of a northbound leg, parallel to it or diverging: turn left (and mirror)."""
    l1 = L1Controller()
    a_right = l1.waypoint(_at(50.0, offset, course), (0.0, 0.0), (300.0, 0.0))
    assert l1.crosstrack_error_m == pytest.approx(offset)
    a_left = l1.waypoint(_at(50.0, -offset, -course), (0.0, 0.0), (300.0, 0.0))
    assert a_right < 0.0 < a_left
    assert a_left == pytest.approx(-a_right)


def test_l1_behind_the_start_flies_to_the_start() -> None:
    l1 = L1Controller()
    # 200 m south of A, heading north to A: already pointing at A -> no turn
    assert l1.waypoint(_at(-200.0, 0.0, 0.0), (0.0, 0.0), (100.0, 0.0)) == pytest.approx(0.0)
    # heading east instead: turn left toward A
    assert l1.waypoint(_at(-200.0, 0.0, 90.0), (0.0, 0.0), (100.0, 0.0)) < 0.0


def test_l1_demand_scales_with_ground_speed_squared_over_l1() -> None:
    l1 = L1Controller(L1Params(period_s=15.0, damping=0.75))
    a = l1.waypoint(_at(0.0, 0.0, 90.0, v=10.0), (0.0, 0.0), (500.0, 0.0))  # 90 deg off
    l1_dist = 0.75 * 15.0 * 10.0 / math.pi
    assert a == pytest.approx(-4 * 0.75**2 * 10.0**2 / l1_dist)


@pytest.mark.parametrize("direction", [1, -1])
def test_loiter_on_the_circle_demands_the_centripetal_accel(direction: int) -> None:
    l1 = L1Controller()
    # on a 50 m circle north of the centre, moving tangentially in the commanded sense
    s = _at(50.0, 0.0, 90.0 if direction == 1 else 270.0)
    a = l1.loiter(s, (0.0, 0.0), 50.0, direction)
    assert l1.on_circle
    assert a == pytest.approx(direction * 12.0**2 / 50.0, rel=1e-6)


def test_bad_params_are_rejected() -> None:
    with pytest.raises(ValueError, match="period"):
        L1Params(period_s=0.0)
    with pytest.raises(ValueError, match="damping"):
        L1Params(damping=2.0)
    with pytest.raises(ValueError, match="radius"):
        L1Controller().loiter(_at(0, 0, 0), (0.0, 0.0), math.nan)
    with pytest.raises(ValueError, match="direction"):
        L1Controller().loiter(_at(0, 0, 0), (0.0, 0.0), 50.0, 0)
    with pytest.raises(ValueError, match="waypoint"):
        WaypointSequencer([])


def test_roll_for_lateral_accel_is_coordinated_and_limited() -> None:
    assert roll_for_lateral_accel(9.80665, 1.0) == pytest.approx(math.pi / 4)
    assert roll_for_lateral_accel(-100.0, 0.6) == -0.6


def test_sequencer_advances_on_radius_and_on_passing() -> None:
    wps = [Waypoint(100.0, 0.0, 100.0), Waypoint(100.0, 100.0, 100.0)]
    seq = WaypointSequencer(wps, radius_m=10.0)
    seq.start(0.0, 0.0)
    assert not seq.update(_at(50.0, 0.0, 0.0))
    assert seq.update(_at(95.0, 3.0, 0.0))  # inside the radius
    assert seq.index == 1 and seq.prev_ne == (100.0, 0.0)
    assert seq.update(_at(130.0, 101.0, 0.0))  # 30 m wide but past the waypoint
    assert seq.finished
    assert not seq.update(_at(0.0, 0.0, 0.0))


# ---- flown --------------------------------------------------------------------------------


def _fly_nav(sim: FlightSim, fn) -> None:
    lim = sim.autopilot.p.roll_limit_rad

    def hook(state: AircraftState, dt: float) -> None:
        sim.autopilot.set_nav_roll(roll_for_lateral_accel(fn(state), lim))

    sim.tick_hook = hook


@pytest.mark.slow
@pytest.mark.parametrize(("wind", "mid_bound"), [((0.0, 0.0), 3.0), ((0.0, 4.0), 10.0)])
def test_l1_follows_a_square_mission(wind: tuple[float, float], mid_bound: float) -> None:
    """Mid-leg (> 60 m from both ends) cross-track bound; corners overshoot by design."""
    sim = FlightSim()
    s = sim.reset(alt_m=100.0, airspeed_mps=12.0, heading_rad=0.0, wind_ne_mps=wind)
    side = 250.0
    wps = [Waypoint(side, 0.0, 100.0), Waypoint(side, side, 100.0), Waypoint(0.0, side, 100.0),
           Waypoint(0.0, 0.0, 100.0)]
    seq = WaypointSequencer(wps, radius_m=15.0, loop=True)
    seq.start(s.north_m, s.east_m)
    l1 = L1Controller(L1Params(period_s=12.0))
    worst_mid = worst_all = 0.0
    reached = 0

    def nav(st: AircraftState) -> float:
        nonlocal reached, worst_mid, worst_all
        reached += seq.update(st)
        wp = seq.target
        a = l1.waypoint(st, seq.prev_ne, (wp.north_m, wp.east_m))
        if st.t_s > 25.0:  # after the first corner
            xt = abs(l1.crosstrack_error_m)
            worst_all = max(worst_all, xt)
            an, ae = seq.prev_ne
            d_a = math.hypot(st.north_m - an, st.east_m - ae)
            d_b = math.hypot(st.north_m - wp.north_m, st.east_m - wp.east_m)
            if min(d_a, d_b) > 60.0:
                worst_mid = max(worst_mid, xt)
        return a

    _fly_nav(sim, nav)
    sim.advance(200.0)  # 2400 m: over two laps
    assert reached >= 8
    assert worst_mid <= mid_bound
    assert worst_all <= 25.0
    assert abs(sim.state.alt_m - 100.0) < 3.0


@pytest.mark.slow
@pytest.mark.parametrize(("direction", "radius"), [(1, 50.0), (-1, 80.0)])
def test_loiter_converges_to_the_radius(direction: int, radius: float) -> None:
    sim = FlightSim()
    sim.reset(alt_m=100.0, airspeed_mps=12.0, heading_rad=0.0)
    l1 = L1Controller()
    centre = (150.0, 60.0)
    radii: list[tuple[float, float]] = []

    def nav(st: AircraftState) -> float:
        radii.append((st.t_s, math.hypot(st.north_m - centre[0], st.east_m - centre[1])))
        return l1.loiter(st, centre, radius, direction)

    _fly_nav(sim, nav)
    sim.advance(150.0)
    late = [r for t, r in radii if t > 90.0]
    assert max(abs(r - radius) for r in late) <= 2.0
    # going the commanded way round: sign of (r x v) about the centre
    s = sim.state
    rn, re = s.north_m - centre[0], s.east_m - centre[1]
    assert math.copysign(1.0, rn * s.ve_mps - re * s.vn_mps) == direction
