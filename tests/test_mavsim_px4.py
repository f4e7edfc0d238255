"""The emulated autopilot's PX4 flavour (sitl/mavsim/flavour.py), driven with pymavlink.

The same vehicle as the ArduPlane tests, on PX4's wire: modes as main/sub custom modes,
OFFBOARD only behind a setpoint stream, the offboard-loss failsafe, and a mission
numbered without home. Fast time, JSBSim, a few seconds of flight each.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.quaternion import Quaternion

from companion.link.flavour import (
    NO_MISSION_TOTAL,
    PX4,
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    PX4_AUTO_RTL,
    PX4_OFFBOARD,
    px4_main_sub,
    px4_mode,
)
from sitl.inprocess import north_mission
from sitl.mavsim.flavour import Px4Flavour, make_flavour
from sitl.mavsim.harness import SitlConfig
from sitl.mavsim.plane import AUTO, GUIDED, LOITER, RTL
from tests.mavsim_helpers import COMPID, SYSID, command_long, fresh, heartbeat_mode, make

MISSION = north_mission((300.0, 900.0, 1500.0))
PX4_ATTITUDE = 0b0000_0111  # body rates ignored: q and thrust used
SET_MODE = mav.MAV_CMD_DO_SET_MODE
CUSTOM = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def px4(**params: float):
    return make(SitlConfig(mission=MISSION, flavour="px4", px4_params=params))


def px4_set_mode(sitl, gcs, custom_mode: int) -> int | None:
    main, sub = px4_main_sub(custom_mode)
    return command_long(sitl, gcs, SET_MODE, CUSTOM, main, sub)


def stream(sitl, gcs, seconds: float, roll_deg: float = 0.0, thrust: float = 0.5,
           mask: int = PX4_ATTITUDE, hz: float = 10.0) -> None:
    q = [float(v) for v in Quaternion([math.radians(roll_deg), math.radians(2.0), 0.0]).q]
    for _ in range(round(seconds * hz)):
        gcs.mav.set_attitude_target_send(int(sitl.t_s * 1000), SYSID, COMPID, mask, q,
                                         0.0, 0.0, 0.0, thrust)
        sitl.advance(1.0 / hz)


@given(st.integers(0, 255), st.integers(0, 255))
def test_px4_custom_mode_packs_main_in_bits_16_to_23_and_sub_in_24_to_31(main, sub):
    mode = px4_mode(main, sub)
    assert px4_main_sub(mode) == (main, sub)
    assert mode & 0xFFFF == 0 and mode < 2 ** 32


def test_px4_flavour_names_the_modes_and_the_mission_as_px4_does():
    assert (PX4_OFFBOARD, PX4_AUTO_MISSION) == (6 << 16, (4 << 16) | (4 << 24))
    msg = PX4.set_mode_message((1, 1), PX4.auto)
    assert (msg.command, msg.param1, msg.param2, msg.param3) == (SET_MODE, CUSTOM, 4, 4)
    assert PX4.expected_total(5) == 5 and PX4.expected_total(0) == NO_MISSION_TOTAL
    assert PX4.first_seq == 0


def test_px4_heartbeat_and_mission_are_numbered_without_home():
    sitl, gcs = px4()
    hb = fresh(sitl, gcs, "HEARTBEAT")
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.custom_mode == PX4_AUTO_MISSION
    cur = fresh(sitl, gcs, "MISSION_CURRENT")
    assert (cur.seq, cur.total) == (0, 3)  # flying to the first waypoint; 3 items, no home
    gcs.mav.mission_request_list_send(SYSID, COMPID, mav.MAV_MISSION_TYPE_MISSION)
    count = gcs.wait(sitl, "MISSION_COUNT")
    assert count.count == 3
    gcs.mav.mission_request_int_send(SYSID, COMPID, 0, mav.MAV_MISSION_TYPE_MISSION)
    item = gcs.wait(sitl, "MISSION_ITEM_INT")
    assert (item.seq, item.current, item.x) == (0, 1, MISSION[1].x)  # seq 0: a waypoint


def test_px4_mission_current_says_no_mission_with_uint16_max():
    sitl, gcs = make(SitlConfig(flavour="px4"))
    assert fresh(sitl, gcs, "MISSION_CURRENT").total == NO_MISSION_TOTAL


def test_offboard_is_refused_without_a_setpoint_stream_and_accepted_with_one():
    sitl, gcs = px4()
    assert px4_set_mode(sitl, gcs, PX4_OFFBOARD) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert sitl.vehicle.mode == AUTO
    stream(sitl, gcs, 1.0)  # PX4 ignores these outside OFFBOARD: the mission goes on
    assert sitl.vehicle.mode == AUTO and abs(math.degrees(sitl.state.roll_rad)) < 5.0
    assert px4_set_mode(sitl, gcs, PX4_OFFBOARD) == mav.MAV_RESULT_ACCEPTED
    stream(sitl, gcs, 4.0, roll_deg=-25.0)  # NED roll left: the setpoint is flown
    assert sitl.vehicle.mode == GUIDED
    gcs.poll()  # what arrived while streaming
    assert gcs.latest["HEARTBEAT"].custom_mode == PX4_OFFBOARD
    assert math.degrees(sitl.state.roll_rad) == pytest.approx(-25.0, abs=4.0)
    assert px4_set_mode(sitl, gcs, PX4_AUTO_MISSION) == mav.MAV_RESULT_ACCEPTED
    assert sitl.vehicle.mode == AUTO and heartbeat_mode(sitl, gcs) == PX4_AUTO_MISSION


@pytest.mark.parametrize(("act", "mode", "custom"), [(0, LOITER, PX4_AUTO_LOITER),
                                                     (3, RTL, PX4_AUTO_RTL),
                                                     (5, LOITER, PX4_AUTO_LOITER)])
def test_offboard_loss_flies_com_obl_rc_act_after_com_of_loss_t(act, mode, custom):
    """No RC here: Position mode (0) cannot run and falls through to Hold."""
    sitl, gcs = px4(COM_OF_LOSS_T=1.5, COM_OBL_RC_ACT=act)
    stream(sitl, gcs, 1.0)
    assert px4_set_mode(sitl, gcs, PX4_OFFBOARD) == mav.MAV_RESULT_ACCEPTED
    stream(sitl, gcs, 2.0)
    last = sitl.t_s - 0.1  # the last setpoint went out one stream period ago
    sitl.advance(1.3)  # within COM_OF_LOSS_T: still OFFBOARD, the last setpoint held
    assert sitl.vehicle.mode == GUIDED and sitl.flavour.failsafes == 0
    sitl.advance(0.5)
    flavour = sitl.flavour
    assert isinstance(flavour, Px4Flavour) and flavour.failsafes == 1
    assert 1.5 < flavour.failsafe_t[0] - last <= 1.5 + 0.1
    assert sitl.vehicle.mode == mode and heartbeat_mode(sitl, gcs) == custom


def test_px4_disarm_action_and_thrust_ignored_means_no_thrust():
    sitl, gcs = px4(COM_OBL_RC_ACT=7)
    stream(sitl, gcs, 1.0)
    px4_set_mode(sitl, gcs, PX4_OFFBOARD)
    stream(sitl, gcs, 2.0, mask=PX4_ATTITUDE | mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
    assert sitl.state.throttle < 0.05  # PX4's setpoint thrust stays 0 when ignored
    sitl.advance(1.5)
    assert not sitl.vehicle.armed and sitl.flavour.failsafes == 1


def test_px4_refuses_ardupilot_guided_commands():
    sitl, gcs = px4()
    result = command_long(sitl, gcs, mav.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 90.0, 5.0)
    assert result == mav.MAV_RESULT_UNSUPPORTED


def test_unknown_or_unemulated_px4_parameters_fail_by_name():
    with pytest.raises(ValueError, match="COM_OBL_RC_ACT 4"):
        make_flavour("px4", {"COM_OBL_RC_ACT": 4})  # Land: not emulated
    with pytest.raises(ValueError, match="NAV_DLL_ACT"):
        SitlConfig(flavour="px4", px4_params={"NAV_DLL_ACT": 0})
    with pytest.raises(ValueError, match="flavour"):
        SitlConfig(flavour="inav")
