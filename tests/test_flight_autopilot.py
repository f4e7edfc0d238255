"""The low-level autopilot: target validation (lean) and closed-loop flights on JSBSim (slow)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.geometry import G, wrap_angle
from sitl.flight.aircraft import Aircraft, AircraftState, wrap_2pi
from sitl.flight.autopilot import LowLevelAutopilot, bank_limit_for_lateral_accel
from sitl.flight.params import ArduPlaneParams
from sitl.flight.sim import FlightSim


def _level(v: float = 12.0) -> AircraftState:
    return AircraftState(alt_m=100.0, airspeed_mps=v, groundspeed_mps=v, vn_mps=v)


@pytest.mark.parametrize("setter", ["set_airspeed", "set_altitude", "set_roll", "set_pitch",
                                    "set_throttle", "set_nav_roll", "set_course"])
def test_non_finite_targets_are_rejected(setter: str) -> None:
    ap = LowLevelAutopilot()
    with pytest.raises(ValueError, match="finite"):
        getattr(ap, setter)(math.nan)


def test_targets_are_clamped_to_the_envelope() -> None:
    p = ArduPlaneParams()
    ap = LowLevelAutopilot(p)
    ap.set_airspeed(60.0)
    ap.set_roll(math.radians(80.0))
    ap.set_pitch(math.radians(-60.0))
    ap.set_throttle(3.0)
    ap.set_course(7.0, bank_limit_rad=math.radians(70.0))
    t = ap.targets
    assert t["airspeed_mps"] == p.airspeed_max_mps
    assert t["roll_override_rad"] == p.roll_limit_rad
    assert t["pitch_override_rad"] == p.pitch_min_rad
    assert t["throttle_override"] == 1.0
    assert t["bank_limit_rad"] == p.roll_limit_rad
    assert t["course_rad"] == pytest.approx(7.0 - 2.0 * math.pi)
    ap.clear_attitude_override()
    assert ap.targets["roll_override_rad"] is None


@given(st.floats(-50.0, 50.0), st.floats(0.05, 1.5))
def test_controls_stay_in_range_for_any_state(phi_err: float, lim: float) -> None:
    ap = LowLevelAutopilot()
    ap.reset(_level(), None)
    ap.set_course(phi_err, bank_limit_rad=lim)
    s = _level(4.0)
    s.roll_rad = phi_err % 1.2
    for _ in range(5):
        c = ap.update(s, 0.02)
        assert -1.0 <= c.aileron <= 1.0 and -1.0 <= c.elevator <= 1.0
        assert 0.0 <= c.throttle <= 1.0
        assert abs(ap.demand_roll) <= lim + 1e-12


def test_roll_override_wins_over_course_hold_and_clears() -> None:
    ap = LowLevelAutopilot()
    ap.reset(_level(), None)
    ap.set_course(math.radians(90.0))  # hard right turn wanted
    ap.update(_level(), 0.02)
    assert ap.demand_roll > 0.3
    ap.set_roll(math.radians(-20.0))
    ap.update(_level(), 0.02)
    assert ap.demand_roll == pytest.approx(math.radians(-20.0))
    ap.clear_attitude_override()
    ap.update(_level(), 0.02)
    assert ap.demand_roll > 0.3


def test_bank_limit_for_lateral_accel_follows_arduplane() -> None:
    lim = math.radians(45.0)
    assert bank_limit_for_lateral_accel(G, lim) == pytest.approx(math.radians(45.0))
    assert bank_limit_for_lateral_accel(5.0, lim) == pytest.approx(math.atan(5.0 / G))
    assert bank_limit_for_lateral_accel(50.0, lim) == lim
    assert bank_limit_for_lateral_accel(0.0, lim) == pytest.approx(math.atan(0.05 / G))


@given(st.floats(-100.0, 100.0))
def test_the_sitls_0_to_2pi_range_agrees_with_the_one_wrap(a: float) -> None:
    w = wrap_2pi(a)
    assert 0.0 <= w < 2.0 * math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert wrap_angle(w) == pytest.approx(wrap_angle(a), abs=1e-9) or abs(
        abs(wrap_angle(a)) - math.pi) < 1e-9


# ---- closed-loop flights ------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim() -> FlightSim:
    return FlightSim()


@pytest.mark.slow
@pytest.mark.parametrize("v", [9.0, 12.0, 18.0, 25.0])
def test_holds_each_airspeed_for_30s(sim: FlightSim, v: float) -> None:
    """From a 12 m/s trim, change speed, let it settle 25 s, then hold it for 30 s."""
    sim.reset(alt_m=100.0, airspeed_mps=12.0)
    sim.autopilot.set_airspeed(v)
    sim.advance(25.0)
    worst_v = worst_h = 0.0
    for _ in range(300):
        s = sim.advance(0.1)
        worst_v = max(worst_v, abs(s.airspeed_mps - v))
        worst_h = max(worst_h, abs(s.alt_m - 100.0))
    assert worst_v <= 0.5
    assert worst_h <= 3.0


@pytest.mark.slow
@pytest.mark.parametrize("v", [9.0, 12.0, 18.0, 25.0])
def test_ninety_degree_course_change(sim: FlightSim, v: float) -> None:
    sim.reset(alt_m=100.0, airspeed_mps=v, heading_rad=0.0)
    sim.advance(2.0)
    sim.autopilot.set_course(math.radians(90.0))
    peak = -math.inf
    worst_h = 0.0
    for _ in range(30 * 50):
        s = sim.advance(0.02)
        peak = max(peak, math.degrees(wrap_angle(s.course_rad)))
        worst_h = max(worst_h, abs(s.alt_m - 100.0))
    assert peak - 90.0 <= 10.0
    assert math.degrees(s.course_rad) == pytest.approx(90.0, abs=1.0)
    assert worst_h <= 5.0


@pytest.mark.slow
def test_course_bank_limit_caps_the_turn(sim: FlightSim) -> None:
    """GUIDED_CHANGE_HEADING with a 3 m/s² cap banks at most atan(3/g) ~ 17 degrees."""
    sim.reset(alt_m=100.0, airspeed_mps=12.0)
    lim = bank_limit_for_lateral_accel(3.0, sim.autopilot.p.roll_limit_rad)
    sim.autopilot.set_course(math.radians(180.0), lim)
    worst = 0.0
    for _ in range(20 * 50):
        s = sim.advance(0.02)
        worst = max(worst, abs(s.roll_rad))
    assert worst <= lim + math.radians(2.0)
    assert worst >= lim - math.radians(2.0)  # it does use the bank it is allowed


@pytest.mark.slow
def test_attitude_override_is_flown(sim: FlightSim) -> None:
    sim.reset(alt_m=100.0, airspeed_mps=14.0)
    sim.autopilot.set_roll(math.radians(30.0))
    s = sim.advance(3.0)
    assert math.degrees(s.roll_rad) == pytest.approx(30.0, abs=2.0)
    sim.autopilot.set_roll(0.0)
    sim.autopilot.set_pitch(math.radians(8.0))
    s = sim.advance(3.0)
    assert math.degrees(s.pitch_rad) == pytest.approx(8.0, abs=1.5)
    assert s.climb_mps > 0.5


@pytest.mark.slow
@pytest.mark.parametrize(("severity", "w20", "v"), [(3, 7.7, 12.0), (4, 15.4, 12.0),
                                                     (4, 15.4, 18.0)])
def test_stable_for_120s_in_milspec_turbulence(severity: int, w20: float, v: float) -> None:
    """MIL-F-8785C low altitude: W20 = 15 kt light, 30 kt (15.4 m/s) moderate. Below 1000 ft
    the intensity depends on W20 only, so severity matters only higher up."""
    sim = FlightSim()
    sim.reset(alt_m=150.0, airspeed_mps=v)
    sim.set_wind(0.0, 4.0)
    sim.set_turbulence(severity, w20)
    roll = dh = 0.0
    speeds = []
    for _ in range(1200):
        s = sim.advance(0.1)
        roll = max(roll, abs(s.roll_rad))
        dh = max(dh, abs(s.alt_m - 150.0))
        speeds.append(s.airspeed_mps)
    mean = sum(speeds) / len(speeds)
    std = math.sqrt(sum((x - mean) ** 2 for x in speeds) / len(speeds))
    assert not sim.crashed
    assert std > 0.15  # the turbulence is really there
    assert math.degrees(roll) <= 25.0
    assert dh <= 20.0
    assert min(speeds) >= v - 3.0 and max(speeds) <= v + 6.0
    assert mean == pytest.approx(v, abs=1.5)


@pytest.mark.slow
def test_turbulence_is_reproducible_per_seed() -> None:
    def fly(sim: FlightSim) -> tuple[float, float]:
        sim.reset(alt_m=150.0, airspeed_mps=12.0)
        sim.set_turbulence(4, 15.4)
        s = sim.advance(20.0)
        return s.alt_m, s.airspeed_mps

    first = fly(FlightSim(Aircraft(seed=7)))
    assert fly(FlightSim(Aircraft(seed=7))) == first
    assert fly(FlightSim(Aircraft(seed=8))) != first


def test_load_factor_limits_the_bank_at_low_airspeed() -> None:
    """ArduPlane's update_load_factor: at V_min only 25 degrees, more as (V/V_min)^2 grows."""
    p = ArduPlaneParams()
    ap = LowLevelAutopilot(p)
    slow = _level(p.airspeed_min_mps)
    ap.reset(slow, None)
    ap.set_roll(math.radians(45.0))
    ap.update(slow, 0.02)
    assert ap.demand_roll == pytest.approx(math.radians(25.0))
    fast = _level(2.0 * p.airspeed_min_mps)
    ap.reset(fast, None)
    ap.set_roll(math.radians(45.0))
    ap.update(fast, 0.02)
    assert ap.demand_roll == pytest.approx(math.radians(45.0))  # acos(1/4) = 75.5 > 45


@pytest.mark.slow
@pytest.mark.parametrize(("dh", "v"), [(30.0, 12.0), (-30.0, 12.0), (30.0, 9.0), (-30.0, 25.0)])
def test_tecs_altitude_step_keeps_the_airspeed(sim: FlightSim, dh: float, v: float) -> None:
    sim.reset(alt_m=100.0, airspeed_mps=v)
    sim.autopilot.set_altitude(100.0 + dh)
    speeds = []
    for _ in range(250):
        s = sim.advance(0.1)
        speeds.append(s.airspeed_mps)
    assert abs(s.alt_m - (100.0 + dh)) < 1.0  # within 25 s
    assert min(speeds) >= v - 1.0
    assert max(speeds) <= v + 2.5
