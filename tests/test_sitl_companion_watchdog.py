"""The emulated ArduPlane's companion watchdog (sitl/mavsim/companion_watchdog.py).

The rule of deploy/plane_companion_watchdog.lua: in GUIDED, once the companion's
HEARTBEAT has been heard, its silence for CWD_TIMEOUT changes the mode to CWD_MODE. The
lean tests drive the rule on a ``PlaneVehicle`` at the autopilot's 50 Hz tick (no flight
model); one test goes through MAVLink on the fast-time SITL, and the slow one is tier 2:
the companion goes silent while it is avoiding an obstacle.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.flight.params import ArduPlaneParams
from sitl.inprocess import Flight
from sitl.mavsim.companion_watchdog import UPDATE_S, CompanionWatchdog
from sitl.mavsim.harness import SitlConfig
from sitl.mavsim.plane import AUTO, DENIED, GUIDED, LOITER, RTL, Home, PlaneVehicle
from tests.mavsim_helpers import fresh, make, set_mode
from tests.test_companion_sitl import MISSION, OBSTACLE, config

TICK_S = 0.02  # the SITL's autopilot rate, 50 Hz
COMPANION = (1, 191)
ON = {"CWD_ENABLE": 1, "CWD_SYSID": 1, "CWD_COMPID": 191}


def _vehicle(mode: int = GUIDED, **params: float) -> PlaneVehicle:
    return PlaneVehicle(home=Home(38.7, -9.1, 0.0), params=ArduPlaneParams(params), mode=mode)


def _run(dog: CompanionWatchdog, t0: float, t1: float, beats: list[float] | None = None,
         source: tuple[int, int] = COMPANION) -> list[tuple[float, int]]:
    """Tick the rule from ``t0`` to ``t1``; a HEARTBEAT from ``source`` at each of ``beats``.
    Returns the (t, mode) changes."""
    pending = sorted(beats or [])
    changes: list[tuple[float, int]] = []
    mode = dog.vehicle.mode
    for i in range(round((t1 - t0) / TICK_S)):
        t = t0 + i * TICK_S
        while pending and pending[0] <= t + 1e-9:
            pending.pop(0)
            dog.heard(*source)
        dog.update(t)
        if dog.vehicle.mode != mode:
            mode = dog.vehicle.mode
            changes.append((t, mode))
    return changes


def _beats(t0: float, t1: float, period: float = 1.0) -> list[float]:
    return [t0 + k * period for k in range(int((t1 - t0) / period) + 1)]


@settings(max_examples=40, deadline=None)
@given(timeout=st.floats(1.0, 10.0), last=st.floats(2.0, 6.0), period=st.floats(0.2, 1.0),
       cwd_mode=st.sampled_from([AUTO, RTL, LOITER]))
def test_silence_in_guided_leaves_for_cwd_mode_within_the_timeout_plus_a_tick(
        timeout, last, period, cwd_mode):
    dog = CompanionWatchdog(_vehicle(**ON, CWD_TIMEOUT=timeout, CWD_MODE=cwd_mode))
    beats = [b for b in _beats(0.0, last, period) if b <= last]
    changes = _run(dog, 0.0, last + timeout + 2.0, beats)
    assert len(changes) == 1, changes
    t_switch, mode = changes[0]
    heard = beats[-1]
    # stamped at the first update after it arrives, tested at every update: two ticks late at most
    assert heard + timeout - 1e-9 <= t_switch <= heard + timeout + 2 * UPDATE_S + TICK_S
    assert mode == cwd_mode and dog.triggers == 1
    assert any("companion heartbeat lost, mode" in text for _, text in dog.log)


def test_a_companion_that_keeps_beating_is_left_alone():
    dog = CompanionWatchdog(_vehicle(**ON))
    assert _run(dog, 0.0, 60.0, _beats(0.0, 60.0, 1.0)) == []
    assert dog.vehicle.mode == GUIDED and dog.triggers == 0


@pytest.mark.parametrize("mode", [AUTO, LOITER, RTL])
def test_outside_guided_silence_changes_nothing(mode):
    dog = CompanionWatchdog(_vehicle(mode, **ON))
    assert _run(dog, 0.0, 20.0, _beats(0.0, 3.0)) == []
    assert dog.vehicle.mode == mode and dog.triggers == 0


def test_disabled_it_watches_but_never_changes_the_mode():
    dog = CompanionWatchdog(_vehicle(**{**ON, "CWD_ENABLE": 0}))
    assert _run(dog, 0.0, 20.0, _beats(0.0, 3.0)) == []
    assert dog.vehicle.mode == GUIDED and dog.triggers == 0
    assert dog.log == [(0.0, "CWD: companion heartbeat detected")]


def test_off_by_default_like_an_arduplane_without_the_script():
    params = ArduPlaneParams()
    assert params["CWD_ENABLE"] == 0
    assert (params["CWD_TIMEOUT"], params["CWD_COMPID"], params["CWD_MODE"]) == (3, 191, AUTO)
    dog = CompanionWatchdog(_vehicle())
    assert _run(dog, 0.0, 20.0, _beats(0.0, 3.0)) == [] and dog.vehicle.mode == GUIDED


def test_guided_without_a_companion_heard_is_a_ground_stations_and_left_alone():
    dog = CompanionWatchdog(_vehicle(**ON))
    assert _run(dog, 0.0, 20.0) == []
    # heartbeats from the GCS (255, 190) are not the companion's
    assert _run(dog, 20.0, 40.0, _beats(20.0, 25.0), source=(255, 190)) == []
    assert dog.vehicle.mode == GUIDED


def test_sysid_zero_matches_any_system_and_compid_is_still_checked():
    dog = CompanionWatchdog(_vehicle(**{**ON, "CWD_SYSID": 0}))
    changes = _run(dog, 0.0, 10.0, _beats(0.0, 2.0), source=(7, 191))
    assert [m for _, m in changes] == [AUTO]
    other = CompanionWatchdog(_vehicle(**{**ON, "CWD_SYSID": 0}))
    assert _run(other, 0.0, 10.0, _beats(0.0, 2.0), source=(7, 190)) == []


def test_a_refused_mode_is_asked_again_at_the_next_update():
    vehicle = _vehicle(**ON)
    vehicle.refused_modes = {AUTO: DENIED}
    dog = CompanionWatchdog(vehicle)
    assert _run(dog, 0.0, 6.0, _beats(0.0, 1.0)) == []
    asked = dog.triggers
    assert asked >= 10  # every 100 ms from t = 4.0
    assert all("refused" in text for _, text in dog.log[1:])
    vehicle.refused_modes = {}
    changes = _run(dog, 6.0, 6.5)
    assert [m for _, m in changes] == [AUTO] and changes[0][0] <= 6.0 + UPDATE_S + TICK_S
    assert dog.triggers == asked + 1


def test_each_guided_stint_is_watched_afresh():
    vehicle = _vehicle(**ON)
    dog = CompanionWatchdog(vehicle)
    assert [m for _, m in _run(dog, 0.0, 6.0, _beats(0.0, 1.0))] == [AUTO]
    vehicle.set_mode(GUIDED)  # back in GUIDED with the companion silent: not monitored
    assert _run(dog, 6.0, 12.0) == []
    # the companion returns, then falls silent again: left once more
    changes = _run(dog, 12.0, 20.0, _beats(12.0, 14.0))
    assert [m for _, m in changes] == [AUTO] and 17.0 <= changes[0][0] <= 17.3


def test_over_mavlink_the_vehicle_leaves_guided_when_the_companion_falls_silent():
    """PARAM_SET turns it on (here to RTL: no mission is stored, so AUTO would end in RTL
    anyway); the companion's heartbeats arrive on their own channel."""
    sitl, gcs = make(SitlConfig(initial_mode=LOITER))
    companion = sitl.connect("companion", *COMPANION)
    for name, value in (("CWD_SYSID", 1), ("CWD_ENABLE", 1), ("CWD_TIMEOUT", 2),
                        ("CWD_MODE", RTL)):
        gcs.mav.param_set_send(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32)
    assert set_mode(sitl, gcs, GUIDED) == mav.MAV_RESULT_ACCEPTED
    beat = (mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0,
            mav.MAV_STATE_ACTIVE)
    for _ in range(4):
        companion.mav.heartbeat_send(*beat)
        sitl.advance(1.0)
    assert sitl.vehicle.mode == GUIDED
    last = sitl.t_s - 1.0
    text = fresh(sitl, gcs, "STATUSTEXT", 4.0, lambda m: "heartbeat lost" in m.text)
    assert text is not None and text.severity == mav.MAV_SEVERITY_CRITICAL
    assert text.text == f"CWD: companion heartbeat lost, mode {RTL}"
    assert sitl.vehicle.mode == RTL
    assert sitl.t_s <= last + 2.0 + 2 * UPDATE_S + 0.1
    hb = fresh(sitl, gcs, "HEARTBEAT")
    assert hb is not None and hb.custom_mode == RTL
    sitl.close()


@pytest.mark.slow
@pytest.mark.parametrize("enabled", [True, False])
def test_tier2_a_companion_silent_mid_avoidance_hands_the_plane_back_to_auto(enabled):
    """The companion engages (GUIDED) round the obstacle, then its link goes silent.

    With the watchdog the plane is back in AUTO within CWD_TIMEOUT(+ticks) of the last
    heartbeat that reached it and flies the mission on; without it the plane holds the
    last 43002 course in GUIDED for ever (ArduPlane's GCS failsafe does not count the
    companion: docs/companion.md).
    """
    params = {"CWD_ENABLE": 1 if enabled else 0, "CWD_SYSID": 1, "CWD_COMPID": 191}
    with Flight(config(), MISSION, (OBSTACLE,), sitl_options={"params": params}) as flight:
        for _ in range(round(60.0 / flight.period)):
            flight.tick()
            if flight.core.phase.value == "engaged":
                break
        assert flight.sitl.vehicle.mode == GUIDED, flight.modes
        flight.fly(1.0)
        flight.tap.cut = True  # the companion's writes are lost from here: no HEARTBEAT
        t_cut = flight.sitl.t_s
        flight.fly(10.0)
        if not enabled:
            assert flight.sitl.vehicle.mode == GUIDED
            assert flight.modes[-1][1] == GUIDED
            return
        dog = flight.sitl.server.watchdog
        (t_lost, text), = [(t, s) for t, s in dog.log if "lost" in s]
        assert text == f"CWD: companion heartbeat lost, mode {AUTO}"
        # its last HEARTBEAT went out at most one period (1 s) before the cut
        assert t_cut + 3.0 - 1e-9 <= t_lost + 1.0 and t_lost <= t_cut + 3.0 + 2 * UPDATE_S
        assert flight.sitl.vehicle.mode == AUTO
        t_auto = next(t for t, m in flight.modes if m == AUTO and t > t_cut)
        assert t_auto - t_lost <= flight.period + 1e-9
        flight.fly(30.0)
        assert flight.sitl.vehicle.current_seq == 3  # the mission goes on: waypoint 2 reached
