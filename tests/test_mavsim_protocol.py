"""MAVLink protocol surface of the emulated ArduPlane (fast time, pymavlink client)."""

from __future__ import annotations

import json
import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.fastsim.world import Circle
from sitl.mavsim.harness import SitlConfig
from sitl.mavsim.missions import MissionItem, deg_e7, home_item
from sitl.mavsim.plane import AUTO, FBWA, GUIDED, INITIALISING, LOITER, MANUAL, RTL
from tests.mavsim_helpers import (
    COMPID,
    SYSID,
    command_long,
    heartbeat_mode,
    make,
    set_mode,
)

MISSION = mav.MAV_MISSION_TYPE_MISSION


def _items(n: int) -> list[MissionItem]:
    items = [home_item(38.7369, -9.1395, 0.0)]
    for i in range(1, n):
        items.append(MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=deg_e7(38.74 + 1e-3 * i),
                                 y=deg_e7(-9.14), z=80.0 + i))
    return items


def _upload(sitl, gcs, items, mission_type=MISSION):
    gcs.mav.mission_count_send(SYSID, COMPID, len(items), mission_type)
    while True:
        msg = gcs.wait(sitl, "MISSION_REQUEST_INT", 0.5)
        ack = gcs.latest.get("MISSION_ACK")
        if msg is None:
            return ack
        it = items[msg.seq]
        gcs.mav.mission_item_int_send(SYSID, COMPID, msg.seq, it.frame, it.command, 0,
                                      it.autocontinue, it.param1, it.param2, it.param3,
                                      it.param4, it.x, it.y, it.z, mission_type)


def _download(sitl, gcs, mission_type=MISSION):
    gcs.mav.mission_request_list_send(SYSID, COMPID, mission_type)
    count = gcs.wait(sitl, "MISSION_COUNT", 1.0)
    out = []
    for seq in range(count.count):
        gcs.mav.mission_request_int_send(SYSID, COMPID, seq, mission_type)
        out.append(gcs.wait(sitl, "MISSION_ITEM_INT", 1.0, lambda m, s=seq: m.seq == s))
    return count.count, out


def test_heartbeat_identifies_a_fixed_wing_arduplane():
    sitl, gcs = make()
    hb = gcs.wait(sitl, "HEARTBEAT")
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == LOITER
    for mode in (MANUAL, RTL, GUIDED, LOITER):
        assert set_mode(sitl, gcs, mode) == mav.MAV_RESULT_ACCEPTED
        assert heartbeat_mode(sitl, gcs) == mode
    assert set_mode(sitl, gcs, AUTO) == mav.MAV_RESULT_ACCEPTED
    assert heartbeat_mode(sitl, gcs) == RTL  # AUTO with no mission: Plane goes home
    assert set_mode(sitl, gcs, FBWA) == mav.MAV_RESULT_ACCEPTED  # a pilot mode
    assert heartbeat_mode(sitl, gcs) == FBWA
    assert set_mode(sitl, gcs, mav.PLANE_MODE_CRUISE) == mav.MAV_RESULT_FAILED  # not emulated
    assert set_mode(sitl, gcs, INITIALISING) == mav.MAV_RESULT_FAILED  # never selectable
    assert command_long(sitl, gcs, mav.MAV_CMD_DO_SET_MODE, 0, GUIDED) == mav.MAV_RESULT_DENIED


def test_set_mode_message_is_acked_with_command_11_like_arduplane():
    sitl, gcs = make()
    gcs.mav.set_mode_send(SYSID, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
    ack = gcs.wait(sitl, "COMMAND_ACK", 1.0)
    assert (ack.command, ack.result) == (mav.MAVLINK_MSG_ID_SET_MODE, mav.MAV_RESULT_ACCEPTED)
    assert heartbeat_mode(sitl, gcs) == GUIDED


def test_telemetry_is_consistent_with_the_flight_model():
    sitl, gcs = make()
    sitl.advance(5.0)
    gcs.poll()
    gpi, att, hud = (gcs.latest[k] for k in ("GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD"))
    st = sitl.state
    assert abs(gpi.lat - st.lat_deg * 1e7) < 2000 and abs(gpi.relative_alt - 100_000) < 5000
    assert abs(att.roll - st.roll_rad) < 0.2 and abs(hud.airspeed - st.airspeed_mps) < 1.0
    for kind in ("SYS_STATUS", "GPS_RAW_INT", "LOCAL_POSITION_NED", "HOME_POSITION",
                 "MISSION_CURRENT"):
        assert kind in gcs.latest


def test_message_interval_and_data_stream_requests_change_rates():
    sitl, gcs = make()
    assert command_long(sitl, gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                        mav.MAVLINK_MSG_ID_ATTITUDE, 20_000) == mav.MAV_RESULT_ACCEPTED
    gcs.poll()
    gcs.received.clear()
    sitl.advance(2.0)
    gcs.poll()
    assert 90 <= sum(m.get_type() == "ATTITUDE" for m in gcs.received) <= 101  # 50 Hz
    gcs.mav.request_data_stream_send(SYSID, COMPID, mav.MAV_DATA_STREAM_POSITION, 0, 0)
    sitl.advance(0.2)
    gcs.poll()
    gcs.received.clear()
    sitl.advance(2.0)
    gcs.poll()
    assert not any(m.get_type() == "GLOBAL_POSITION_INT" for m in gcs.received)
    assert command_long(sitl, gcs, mav.MAV_CMD_REQUEST_MESSAGE,
                        mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mav.MAV_RESULT_ACCEPTED
    assert gcs.latest["AUTOPILOT_VERSION"].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT


def test_mission_upload_download_clear_and_set_current():
    sitl, gcs = make()
    items = _items(4)
    assert _upload(sitl, gcs, items).type == mav.MAV_MISSION_ACCEPTED
    n, back = _download(sitl, gcs)
    assert n == 4
    assert [(m.x, m.y, m.z) for m in back[1:]] == [(i.x, i.y, i.z) for i in items[1:]]
    gcs.mav.mission_set_current_send(SYSID, COMPID, 3)
    assert gcs.wait(sitl, "MISSION_CURRENT", 1.0, lambda m: m.seq == 3) is not None
    assert command_long(sitl, gcs, mav.MAV_CMD_DO_SET_MISSION_CURRENT, 9) == (
        mav.MAV_RESULT_DENIED)
    gcs.mav.mission_clear_all_send(SYSID, COMPID, MISSION)
    assert gcs.wait(sitl, "MISSION_ACK", 1.0).type == mav.MAV_MISSION_ACCEPTED
    assert _download(sitl, gcs)[0] == 1  # home only


def test_fence_and_rally_are_empty_and_refused():
    sitl, gcs = make()
    for kind in (mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
        assert _download(sitl, gcs, kind)[0] == 0
        gcs.mav.mission_count_send(SYSID, COMPID, 2, kind)
        ack = gcs.wait(sitl, "MISSION_ACK", 1.0)
        assert (ack.type, ack.mission_type) == (mav.MAV_MISSION_UNSUPPORTED, kind)


def test_stalled_upload_is_re_requested_then_cancelled_keeping_the_old_mission():
    sitl, gcs = make()
    gcs.mav.mission_count_send(SYSID, COMPID, 3, MISSION)
    sitl.advance(3.5)
    gcs.poll()
    assert sum(m.get_type() == "MISSION_REQUEST_INT" for m in gcs.received) >= 3
    ack = gcs.wait(sitl, "MISSION_ACK", 8.0)
    assert ack.type == mav.MAV_MISSION_OPERATION_CANCELLED
    assert len(sitl.vehicle.mission) == 1


def test_auto_mission_end_switches_to_rtl_with_statustext():
    sitl, gcs = make(SitlConfig(mission=tuple(_items(2))))
    assert heartbeat_mode(sitl, gcs) == AUTO
    text = gcs.wait(sitl, "STATUSTEXT", 120.0, lambda m: "RTL" in m.text)
    assert text is not None
    assert heartbeat_mode(sitl, gcs) == RTL


def test_disarm_in_flight_refused_unless_forced():
    sitl, gcs = make()
    arm = mav.MAV_CMD_COMPONENT_ARM_DISARM
    assert command_long(sitl, gcs, arm, 0) == mav.MAV_RESULT_FAILED
    assert command_long(sitl, gcs, arm, 0, 21196) == mav.MAV_RESULT_ACCEPTED
    hb = gcs.wait(sitl, "HEARTBEAT", 1.5)
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    sitl.advance(3.0)
    assert sitl.state.throttle < 0.01  # motor stopped
    assert command_long(sitl, gcs, arm, 1) == mav.MAV_RESULT_ACCEPTED


def test_malformed_bytes_are_counted_and_dropped():
    sitl, gcs = make()
    gcs.transport.write(b"\xfd\x09\x00\x00\x00\xff\xbe\x00\x00\x00garbage!!\x00\x00" * 3)
    gcs.transport.write(bytes(range(256)))
    sitl.advance(0.5)
    assert sitl.server.channels["gcs"].bad_frames > 0
    # the parser resynchronises: the link still works (a frame swallowed by the garbage's
    # bogus length is lost, as on any MAVLink link, so the client retries)
    assert any(set_mode(sitl, gcs, GUIDED) == mav.MAV_RESULT_ACCEPTED for _ in range(30))


def test_nan_attitude_target_never_reaches_the_aircraft():
    sitl, gcs = make()
    set_mode(sitl, gcs, GUIDED)
    for q in ([math.nan] * 4, [0.0] * 4):
        gcs.mav.set_attitude_target_send(0, SYSID, COMPID, 198, q, 0, 0, 0, 0.5)
        sitl.advance(0.1)
    assert sitl.server.rejected == 2
    assert math.isfinite(sitl.state.roll_rad) and abs(math.degrees(sitl.state.roll_rad)) < 46


def test_truth_log_records_vehicle_and_moving_obstacles(tmp_path):
    log = tmp_path / "truth.jsonl"
    sitl, _ = make(SitlConfig(obstacles=(Circle(x=0.0, y=300.0, radius=20.0, vx=-5.0),),
                              start_heading_deg=0.0, initial_mode=GUIDED, truth_log=log))
    sitl.advance(10.0)
    sitl.close()
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    assert 100 <= len(recs) <= 112  # 10 Hz for 11 s
    last = recs[-1]
    obs = last["obstacles"][0]
    assert abs(obs["east_m"] - (-5.0 * last["t"])) < 1e-3 and obs["north_m"] == 300.0
    v = last["vehicle"]
    expected = math.hypot(v["north_m"] - obs["north_m"], v["east_m"] - obs["east_m"]) - 20.0
    assert abs(last["clearance_m"] - expected) < 1e-6
    assert v["mode"] == GUIDED and v["armed"] is True
