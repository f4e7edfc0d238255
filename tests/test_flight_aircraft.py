"""The JSBSim aircraft wrapper: trimmed starts, wind at start, frames, crash detection."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.link.frames import LocalFrame
from sitl.flight.aircraft import Aircraft, Controls, TrimError, wrap_2pi
from sitl.flight.sim import FlightSim


@pytest.fixture(scope="module")
def aircraft() -> Aircraft:
    return Aircraft()


def test_trimmed_level_flight_holds_altitude_and_speed_for_5s(aircraft: Aircraft) -> None:
    """Open loop on the trim controls: a correct trim (FCS sums the trim inputs) stays put."""
    s0 = aircraft.reset(north_m=30.0, east_m=-20.0, alt_m=120.0, heading_rad=1.0,
                        airspeed_mps=12.0)
    assert s0.north_m == pytest.approx(30.0, abs=0.01)
    assert s0.east_m == pytest.approx(-20.0, abs=0.01)
    trim = aircraft.trim
    assert 0.05 < trim.throttle < 0.9
    for _ in range(5 * 120):
        aircraft.step(trim)
    s = aircraft.state
    assert s.t_s == pytest.approx(5.0, abs=0.01)
    assert abs(s.alt_m - 120.0) < 0.5
    assert abs(s.airspeed_mps - 12.0) < 0.1
    assert abs(math.degrees(s.roll_rad)) < 1.0
    # it flew the trimmed heading: 5 s * 12 m/s along course 1 rad
    assert math.hypot(s.north_m - 30.0, s.east_m + 20.0) == pytest.approx(60.0, rel=0.02)
    assert s.course_rad == pytest.approx(1.0, abs=0.02)
    assert not aircraft.crashed


def test_closed_loop_holds_trim_for_5s() -> None:
    sim = FlightSim()
    sim.reset(alt_m=100.0, airspeed_mps=15.0)
    s = sim.advance(5.0)
    assert sim.ticks == pytest.approx(250, abs=1)  # 50 Hz autopilot on 120 Hz physics
    assert abs(s.alt_m - 100.0) < 0.5
    assert abs(s.airspeed_mps - 15.0) < 0.2


@pytest.mark.parametrize("wind", [(-5.0, 0.0), (3.0, 4.0), (0.0, -6.0)])
def test_reset_in_wind_trims_at_the_requested_airspeed(aircraft: Aircraft, wind) -> None:
    """The IC wind recipe: airspeed is the requested one and ground = air + wind."""
    heading = math.radians(70.0)
    s = aircraft.reset(alt_m=100.0, heading_rad=heading, airspeed_mps=12.0, wind_ne_mps=wind)
    for _ in range(120):
        aircraft.step(aircraft.trim)
    s = aircraft.state
    assert s.airspeed_mps == pytest.approx(12.0, abs=0.05)
    air_n = s.vn_mps - wind[0]
    air_e = s.ve_mps - wind[1]
    assert math.hypot(air_n, air_e) == pytest.approx(12.0, abs=0.1)
    assert abs(s.climb_mps) < 0.1


def test_untrimmable_speed_raises_trim_error(aircraft: Aircraft) -> None:
    with pytest.raises(TrimError, match=r"7\.0 m/s"):
        aircraft.reset(alt_m=100.0, airspeed_mps=7.0)


@pytest.mark.parametrize("kwargs", [{"alt_m": math.nan}, {"airspeed_mps": math.inf},
                                    {"alt_m": 2.0}])
def test_reset_rejects_bad_input(aircraft: Aircraft, kwargs) -> None:
    with pytest.raises(ValueError):
        aircraft.reset(**kwargs)


def test_bad_turbulence_and_dt_are_rejected(aircraft: Aircraft) -> None:
    with pytest.raises(ValueError, match="severity"):
        aircraft.set_turbulence(9, 5.0)
    with pytest.raises(ValueError, match="dt"):
        Aircraft(dt=0.5)


def test_nose_down_dive_is_detected_as_a_crash(aircraft: Aircraft) -> None:
    aircraft.reset(alt_m=20.0, airspeed_mps=12.0)
    dive = Controls(elevator=1.0, throttle=0.5)
    for _ in range(20 * 120):
        aircraft.step(dive)
        if aircraft.crashed:
            break
    assert aircraft.crashed
    assert aircraft.state.h_agl_m < 0.5


@given(st.floats(-80.0, 80.0), st.floats(-179.0, 179.0), st.floats(-3000.0, 3000.0),
       st.floats(-3000.0, 3000.0))
def test_local_frame_round_trips(lat0: float, lon0: float, n: float, e: float) -> None:
    f = LocalFrame(lat0, lon0)
    lat, lon = f.ne_to_latlon(n, e)
    n2, e2 = f.to_ne(lat, lon)
    assert n2 == pytest.approx(n, abs=1e-6)
    assert e2 == pytest.approx(e, abs=1e-6)


def test_local_frame_scale_matches_wgs84_at_the_equator() -> None:
    # one degree of longitude at the equator is 2*pi*a/360 = 111319.49 m
    assert LocalFrame(0.0, 0.0).to_ne(0.0, 1.0)[1] == pytest.approx(111319.49, abs=0.01)


@given(st.floats(-100.0, 100.0))
def test_wrap_2pi_range(a: float) -> None:
    w = wrap_2pi(a)
    assert 0.0 <= w < 2.0 * math.pi
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)
