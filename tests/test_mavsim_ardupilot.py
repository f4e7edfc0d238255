"""Conformance of the emulated autopilot with ArduPlane's source (docs/mavlink_sitl.md).

Each test names the ArduPilot function whose behaviour it encodes: MISSION_CURRENT
(``GCS_MAVLINK::send_mission_current`` / ``mission_state``), the 43002 heading loop
(``ModeGuided::update`` + AC_PID), the PARAM protocol (GCS_Param.cpp), the boot
(``ModeInitializing``, INITIAL_MODE), routing (MAVLink_routing.cpp). Fast time, pymavlink
clients on in-memory links.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.geometry import G
from sitl.flight.aircraft import AircraftState
from sitl.flight.autopilot import GuidedHeadingPid, LowLevelAutopilot
from sitl.flight.params import NAMES, ArduPlaneParams, ParamError
from sitl.mavsim.harness import SitlConfig
from sitl.mavsim.missions import MissionItem, deg_e7
from sitl.mavsim.plane import (
    AUTO,
    FBWA,
    GUIDED,
    INITIALISING,
    LOITER,
    MANUAL,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    RTL,
    Home,
    PlaneVehicle,
)
from tests.mavsim_helpers import (
    SYSID,
    command_int,
    command_long,
    fresh,
    heartbeat_mode,
    make,
    set_mode,
)
from tests.test_mavsim_guided import _square_mission

HEADING = mav.MAV_CMD_GUIDED_CHANGE_HEADING


def _level(course_rad: float = 0.0, v: float = 15.0) -> AircraftState:
    return AircraftState(alt_m=100.0, airspeed_mps=v, groundspeed_mps=v, course_rad=course_rad,
                         vn_mps=v)


# ---- MISSION_CURRENT -------------------------------------------------------------------------


def test_mission_current_follows_arduplane_mission_state_and_mode():
    sitl, gcs = make(SitlConfig(mission=_square_mission()))
    cur = fresh(sitl, gcs, "MISSION_CURRENT")
    assert (cur.total, cur.mission_state, cur.mission_mode) == (3, mav.MISSION_STATE_ACTIVE, 1)
    set_mode(sitl, gcs, GUIDED)  # ModeAuto::_exit stops the mission: NOT_STARTED, never PAUSED
    cur = fresh(sitl, gcs, "MISSION_CURRENT", cond=lambda m: m.mission_mode == 0)
    assert (cur.total, cur.mission_state) == (3, mav.MISSION_STATE_NOT_STARTED)
    set_mode(sitl, gcs, AUTO)
    cur = fresh(sitl, gcs, "MISSION_CURRENT", cond=lambda m: m.mission_mode == 1)
    assert cur.mission_state == mav.MISSION_STATE_ACTIVE and cur.seq == 1  # resumed, not reset


def test_home_only_is_no_mission_and_a_finished_mission_is_complete_then_restarts():
    sitl, gcs = make()
    cur = fresh(sitl, gcs, "MISSION_CURRENT")
    assert (cur.total, cur.mission_state, cur.mission_mode) == (
        0, mav.MISSION_STATE_NO_MISSION, 0)
    v = sitl.vehicle
    v.set_mission(list(_square_mission())[:2])  # home + one waypoint
    set_mode(sitl, gcs, AUTO)
    assert sitl.run_until(lambda: v.mode == RTL, 120.0)  # mission end → RTL
    cur = fresh(sitl, gcs, "MISSION_CURRENT")
    assert cur.mission_state == mav.MISSION_STATE_COMPLETE
    sitl.advance(30.0)  # RTL has taken it well away from waypoint 1
    set_mode(sitl, gcs, AUTO)  # AP_Mission::resume on a complete mission: start() again
    cur = fresh(sitl, gcs, "MISSION_CURRENT", cond=lambda m: m.mission_mode == 1)
    assert (cur.seq, cur.mission_state) == (1, mav.MISSION_STATE_ACTIVE)


def test_takeoff_item_when_airborne_climbs_over_the_spot_it_began_then_moves_on():
    """A NAV_TAKEOFF flown in the air: the leg ends where the aircraft was when the item
    began (not at the item's lat/lon), at the item's altitude; reaching it goes on."""
    v = PlaneVehicle(Home(47.0, 8.0, 400.0), mode=AUTO)
    v.set_mission([v.mission[0],
                   MissionItem(NAV_TAKEOFF, z=80.0, x=deg_e7(47.01), y=deg_e7(8.01), param3=-30.0),
                   MissionItem(NAV_WAYPOINT, z=80.0, x=deg_e7(47.0), y=deg_e7(8.01))])
    here = AircraftState(north_m=120.0, east_m=-40.0, alt_m=430.0, airspeed_mps=15.0)
    d = v.step(here)
    assert (d.path, d.loiter, d.alt_amsl_m) == (((120.0, -40.0), (120.0, -40.0)), None, 480.0)
    assert v.current_seq == 1
    climbed = AircraftState(t_s=20.0, north_m=300.0, east_m=-40.0, alt_m=476.0,
                            airspeed_mps=15.0)
    d = v.step(climbed)
    assert v.current_seq == 2 and d.path is not None and d.path[0] == (300.0, -40.0)


# ---- the 43002 loop ----------------------------------------------------------------------------


def test_heading_loop_banks_guided_p_centidegrees_per_radian_of_error():
    """ModeGuided::update: nav_roll_cd = GUIDED_P · error, P 5000 cdeg/rad = 0.87°/°."""
    ap = LowLevelAutopilot()
    ap.reset(_level(), None)
    ap.set_course(math.radians(25.0), math.radians(45.0))
    ap.update(_level(), 0.02)
    assert math.degrees(ap.demand_roll) == pytest.approx(50.0 * 25.0 * math.pi / 180.0, rel=1e-9)
    ap.p.set("GUIDED_P", 12000.0)  # the same live set a PARAM_SET writes
    ap.update(_level(), 0.02)
    assert math.degrees(ap.demand_roll) == pytest.approx(45.0)  # 52° clamped to ROLL_LIMIT_DEG
    ap.set_course(math.radians(25.0), math.atan(2.0 / G))  # param3 = 2 m/s²
    ap.update(_level(), 0.02)
    assert ap.demand_roll == pytest.approx(math.atan(2.0 / G))


@given(st.floats(-3.0, 3.0), st.floats(0.0, 20000.0), st.floats(0.0, 5000.0),
       st.floats(0.0, 2000.0), st.floats(0.001, 0.1))
def test_heading_pid_is_bounded_and_the_i_term_within_imax(err, kp, ki, kd, dt):
    p = ArduPlaneParams({"GUIDED_P": kp, "GUIDED_I": ki, "GUIDED_D": kd, "GUIDED_IMAX": 500.0})
    pid = GuidedHeadingPid()
    out = [pid.update_error(err * (1 - 0.1 * k), dt, False, p) for k in range(10)]
    assert all(math.isfinite(o) for o in out)
    assert abs(pid.integrator) <= 500.0 + 1e-9
    assert abs(out[0]) <= abs(err) * (kp + ki * dt) + 1e-6  # first call: unfiltered P + one I
    assert pid.update_error(math.nan, dt, False, p) == 0.0  # AC_PID ignores NaN


def test_heading_pid_filters_the_error_and_resets_only_i():
    p = ArduPlaneParams({"GUIDED_I": 1000.0, "GUIDED_IMAX": 3000.0})
    pid = GuidedHeadingPid()
    assert pid.update_error(1.0, 0.02, False, p) == pytest.approx(5000.0 + 20.0)
    step = pid.update_error(0.0, 0.02, False, p)  # FLTE 5 Hz: the error decays, not jumps
    alpha = 0.02 / (0.02 + 1.0 / (2 * math.pi * 5.0))
    assert step == pytest.approx(5000.0 * (1 - alpha) + pid.integrator)
    assert pid.integrator > 0.0
    pid.reset_i()
    assert pid.integrator == 0.0


def test_turn_response_with_default_guided_p_is_the_soft_arduplane_one():
    """30° course step: the default loop banks ~26° (0.87°/° of error); GUIDED_P 12000 hits
    the roll limit. The emulator used to bank ~45° for any error above ~20°."""
    peaks = {}
    for gp in (5000.0, 12000.0):
        sitl, gcs = make(SitlConfig(initial_mode=GUIDED, params={"GUIDED_P": gp}))
        command_int(sitl, gcs, HEADING, 0, 0.0, 20.0)
        sitl.advance(12.0)  # settle on north
        command_int(sitl, gcs, HEADING, 0, 30.0, 20.0)
        peak = 0.0
        for _ in range(30):
            sitl.advance(0.1)
            peak = max(peak, math.degrees(sitl.state.roll_rad))
        peaks[gp] = peak
    assert 20.0 < peaks[5000.0] < 30.0
    assert peaks[12000.0] > 38.0


# ---- PARAM protocol ----------------------------------------------------------------------------


def _values(gcs, sitl, seconds=1.0):
    gcs.received.clear()
    sitl.advance(seconds)
    gcs.poll()
    return [m for m in gcs.received if m.get_type() == "PARAM_VALUE"]


def test_param_request_list_streams_every_parameter_after_the_banner():
    sitl, gcs = make()
    gcs.poll()
    gcs.received.clear()
    gcs.mav.param_request_list_send(SYSID, 1)
    sitl.advance(1.0)
    gcs.poll()
    out = [m for m in gcs.received if m.get_type() in ("PARAM_VALUE", "STATUSTEXT")]
    assert out[0].get_type() == "STATUSTEXT"
    assert out[0].text.startswith("ArduPlane V4.5.0")  # send_banner: the firmware string
    got = out[1:]
    assert [m.param_index for m in got] == list(range(len(NAMES)))
    assert all(m.param_count == len(NAMES) for m in got)
    assert [m.param_id for m in got] == list(NAMES)
    guided_p = next(m for m in got if m.param_id == "GUIDED_P")
    assert (guided_p.param_value, guided_p.param_type) == (5000.0, mav.MAV_PARAM_TYPE_REAL32)


def test_param_read_by_name_or_index_and_unknown_gets_no_answer():
    sitl, gcs = make()
    gcs.mav.param_request_read_send(SYSID, 1, b"ROLL_LIMIT_DEG", -1)
    got = _values(gcs, sitl, 0.1)
    assert [(m.param_id, m.param_value, m.param_index) for m in got] == [
        ("ROLL_LIMIT_DEG", 45.0, 65535)]  # a read by name echoes index -1 (uint16 on the wire)
    gcs.mav.param_request_read_send(SYSID, 1, b"", NAMES.index("WP_RADIUS"))
    got = _values(gcs, sitl, 0.1)
    assert [(m.param_id, m.param_index) for m in got] == [("WP_RADIUS", NAMES.index("WP_RADIUS"))]
    gcs.mav.param_request_read_send(SYSID, 1, b"NO_SUCH_PARAM", -1)
    gcs.mav.param_request_read_send(SYSID, 1, b"", 999)
    assert _values(gcs, sitl, 0.5) == []


def test_param_set_answers_on_every_link_and_changes_the_flight():
    sitl, gcs = make(SitlConfig(initial_mode=GUIDED))
    comp = sitl.connect("companion", 1, 191)
    gcs.mav.param_set_send(SYSID, 1, b"GUIDED_P", 12000.0, mav.MAV_PARAM_TYPE_REAL32)
    got = _values(gcs, sitl, 0.1)
    assert [(m.param_id, m.param_value, m.param_index) for m in got] == [
        ("GUIDED_P", 12000.0, 65535)]
    comp.poll()
    assert comp.latest["PARAM_VALUE"].param_value == 12000.0
    assert sitl.sim.autopilot.p["GUIDED_P"] == 12000.0  # the loop's own set
    gcs.mav.param_set_send(SYSID, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32)
    gcs.mav.param_set_send(SYSID, 1, b"GUIDED_P", math.nan, mav.MAV_PARAM_TYPE_REAL32)
    assert _values(gcs, sitl, 0.5) == []
    assert sitl.params["GUIDED_P"] == 12000.0
    gcs.mav.param_set_send(SYSID, 1, b"WP_RADIUS", 33.4, mav.MAV_PARAM_TYPE_INT16)
    got = _values(gcs, sitl, 0.1)
    assert got[0].param_value == 33.0 and sitl.vehicle.params.wp_radius_m == 33.0


def test_unknown_param_names_in_the_config_fail_by_name():
    with pytest.raises(ParamError, match="GUIDED_Q"):
        SitlConfig(params={"GUIDED_Q": 1.0})
    with pytest.raises(ParamError, match="finite"):
        ArduPlaneParams({"GUIDED_P": math.inf})


# ---- boot, pilot modes -------------------------------------------------------------------------


def test_boot_is_initialising_without_home_then_initial_mode():
    sitl, gcs = make(SitlConfig(boot_s=3.0))
    hb = gcs.wait(sitl, "HEARTBEAT", 1.5)
    assert hb.custom_mode == INITIALISING and hb.system_status == mav.MAV_STATE_CALIBRATING
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED  # never shown armed while init
    gcs.mav.mission_request_list_send(SYSID, 1, mav.MAV_MISSION_TYPE_MISSION)
    assert gcs.wait(sitl, "MISSION_COUNT", 0.5).count == 0  # no home: nothing stored
    cur = gcs.wait(sitl, "MISSION_CURRENT", 1.5)
    assert (cur.total, cur.mission_state) == (0, mav.MISSION_STATE_NO_MISSION)
    assert command_long(sitl, gcs, mav.MAV_CMD_GET_HOME_POSITION) == mav.MAV_RESULT_FAILED
    assert set_mode(sitl, gcs, INITIALISING) == mav.MAV_RESULT_FAILED
    assert "HOME_POSITION" not in gcs.latest
    assert sitl.run_until(lambda: sitl.vehicle.mode != INITIALISING, 3.0)
    assert sitl.t_s >= 3.0
    assert heartbeat_mode(sitl, gcs) == MANUAL  # INITIAL_MODE default
    gcs.mav.mission_request_list_send(SYSID, 1, mav.MAV_MISSION_TYPE_MISSION)
    assert fresh(sitl, gcs, "MISSION_COUNT", 0.5).count == 1  # home now exists
    assert gcs.wait(sitl, "HOME_POSITION", 6.0) is not None


def test_boot_with_a_stored_mission_and_initial_mode_auto_flies_it():
    sitl, gcs = make(SitlConfig(boot_s=1.0, mission=_square_mission(),
                                params={"INITIAL_MODE": AUTO}))
    sitl.advance(0.5)
    assert sitl.vehicle.mode == AUTO
    gcs.mav.mission_request_list_send(SYSID, 1, mav.MAV_MISSION_TYPE_MISSION)
    assert fresh(sitl, gcs, "MISSION_COUNT", 0.5).count == 4


def test_fbwa_without_rc_holds_wings_level():
    sitl, gcs = make()
    sitl.advance(8.0)  # LOITER: circling, banked
    assert abs(math.degrees(sitl.state.roll_rad)) > 10.0
    assert set_mode(sitl, gcs, FBWA) == mav.MAV_RESULT_ACCEPTED
    sitl.advance(4.0)
    assert abs(math.degrees(sitl.state.roll_rad)) < 3.0
    assert abs(math.degrees(sitl.state.pitch_rad)) < 4.0
    hb = gcs.wait(sitl, "HEARTBEAT", 1.5)
    assert hb.base_mode & mav.MAV_MODE_FLAG_STABILIZE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_GUIDED_ENABLED
    assert command_int(sitl, gcs, HEADING, 0, 90.0, 10.0) == mav.MAV_RESULT_FAILED  # not GUIDED


def test_waypoint_statustext_is_arduplanes():
    sitl, gcs = make(SitlConfig(mission=_square_mission()))
    text = gcs.wait(sitl, "STATUSTEXT", 90.0, lambda m: m.text.startswith("Reached waypoint"))
    assert text is not None and text.text.startswith("Reached waypoint #1 dist ")
    assert text.text.endswith("m") and text.severity == mav.MAV_SEVERITY_INFO


# ---- routing ------------------------------------------------------------------------------------


def test_companion_and_gcs_see_each_others_heartbeats():
    sitl, gcs = make()
    comp = sitl.connect("companion", 1, 191)
    comp.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    sitl.advance(0.1)
    seen = {(m.get_srcSystem(), m.get_srcComponent(), m.type) for m in gcs.poll()
            if m.get_type() == "HEARTBEAT"}
    assert (1, 191, mav.MAV_TYPE_ONBOARD_CONTROLLER) in seen
    seen = {(m.get_srcSystem(), m.get_srcComponent()) for m in comp.poll()
            if m.get_type() == "HEARTBEAT"}
    assert (255, mav.MAV_COMP_ID_MISSIONPLANNER) in seen


def test_targeted_messages_go_only_where_the_target_was_heard():
    sitl, gcs = make()
    comp = sitl.connect("companion", 1, 191)
    # before the companion is heard: (1, 191) is unknown, so the vehicle processes it (1e)
    gcs.mav.command_long_send(1, 191, 31010, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = gcs.wait(sitl, "COMMAND_ACK", 0.5)
    assert ack is not None and ack.result == mav.MAV_RESULT_UNSUPPORTED
    comp.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    sitl.advance(0.1)
    comp.poll()
    comp.received.clear()
    gcs.received.clear()
    gcs.mav.command_long_send(1, 191, 31010, 0, 0, 0, 0, 0, 0, 0, 0)  # now: to the companion
    gcs.mav.command_long_send(1, 1, 31011, 0, 0, 0, 0, 0, 0, 0, 0)  # to the autopilot only
    sitl.advance(0.1)
    cmds = [m.command for m in comp.poll() if m.get_type() == "COMMAND_LONG"]
    assert cmds == [31010]
    acks = [m.command for m in gcs.poll() if m.get_type() == "COMMAND_ACK"]
    assert acks == [31011]  # the vehicle answered only what was its own
    assert sitl.server.router.forwarded >= 2


def test_every_mode_number_matches_pymavlinks_plane_enum():
    for mode, name in ((MANUAL, "MANUAL"), (FBWA, "FLY_BY_WIRE_A"), (AUTO, "AUTO"),
                       (RTL, "RTL"), (LOITER, "LOITER"), (GUIDED, "GUIDED"),
                       (INITIALISING, "INITIALIZING")):
        assert mav.enums["PLANE_MODE"][mode].name == "PLANE_MODE_" + name


def test_autopilot_cli_refuses_bad_parameters_in_one_line(capsys):
    from sitl import cli

    assert cli.main(["autopilot", "--param", "GUIDED_Q=1"]) == 2
    err = capsys.readouterr().err
    assert "unknown ArduPlane parameter 'GUIDED_Q'" in err and len(err.splitlines()) == 1
    with pytest.raises(SystemExit):
        cli.main(["autopilot", "--param", "GUIDED_P"])  # argparse: NAME=NUMBER expected
    assert "expected NAME=NUMBER" in capsys.readouterr().err
