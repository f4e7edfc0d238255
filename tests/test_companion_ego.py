"""EgoTracker, the boot clock, mission_path and the mission download client."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.link.ego import BootClock, EgoTracker, mission_path
from companion.link.frames import LocalFrame, deg_to_deg_e7
from companion.link.mission import MissionDownload

HOME = (38.7369, -9.1395)
FRAME = LocalFrame(*HOME)


def _home():
    return mav.MAVLink_home_position_message(deg_to_deg_e7(HOME[0]), deg_to_deg_e7(HOME[1]),
                                             0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)


def _gpi(ms, x, y, vx, vy, hdg=0):
    lat, lon = FRAME.to_latlon(x, y)
    return mav.MAVLink_global_position_int_message(
        ms, deg_to_deg_e7(lat), deg_to_deg_e7(lon), 100_000, 100_000, round(vy * 100),
        round(vx * 100), 0, hdg)


def test_ego_position_course_speed_and_dead_reckoning():
    ego = EgoTracker(timeout_s=1.0)
    assert ego.ego(0.0) is None  # nothing yet
    ego.on_message(_gpi(1000, 30.0, 40.0, 3.0, 4.0), 10.0)
    assert ego.ego(10.0) is None  # no origin yet: the fix waits for HOME_POSITION
    ego.on_message(_home(), 10.0)
    e = ego.ego(10.2)
    assert e is not None
    assert np.allclose(e.pos[0], [30.0 + 0.6, 40.0 + 0.8], atol=0.02)  # 0.2 s of (3, 4) m/s
    assert math.isclose(e.heading[0], math.atan2(4.0, 3.0), abs_tol=1e-3)
    assert math.isclose(e.speed[0], 5.0, abs_tol=1e-3)
    assert ego.ego(11.01) is None  # older than the timeout: the failsafe's "no ego state"


def test_slow_flight_takes_the_course_from_the_attitude_yaw():
    ego = EgoTracker(timeout_s=1.0)
    ego.on_message(_home(), 0.0)
    ego.on_message(mav.MAVLink_attitude_message(500, 0, 0, math.radians(90.0), 0, 0, 0), 0.5)
    ego.on_message(_gpi(500, 0.0, 0.0, 0.1, 0.0, hdg=18000), 0.5)
    e = ego.ego(0.5)
    assert abs(e.heading[0]) < 1e-9  # yaw 90° (east) -> ENU 0, not the 0.1 m/s track


def test_mission_and_airspeed_are_kept():
    ego = EgoTracker(timeout_s=1.0)
    ego.on_message(mav.MAVLink_heartbeat_message(1, 3, 0, 15, 4, 3), 1.0)
    ego.on_message(mav.MAVLink_mission_current_message(4, 7, 2, 1), 1.0)
    ego.on_message(mav.MAVLink_vfr_hud_message(15.5, 14.0, 90, 50, 100.0, 0.0), 1.0)
    assert (ego.mission_seq, ego.mission_total, ego.airspeed_mps) == (4, 7, 15.5)


def test_boot_clock_uses_the_least_delayed_message_and_survives_a_reboot():
    c = BootClock()
    assert c.sample_time(1000, 100.3) == 100.3  # first: assume no delay
    assert math.isclose(c.sample_time(1100, 100.35), 100.35)  # faster: offset 99.25
    assert math.isclose(c.sample_time(1200, 100.6), 100.45)  # a late one keeps its own time
    assert math.isclose(c.sample_time(100, 200.0), 200.0)  # reboot: clock restarted


def _item(seq, cmd, n, e):
    lat, lon = FRAME.to_latlon(e, n)
    return mav.MAVLink_mission_item_int_message(1, 191, seq, 6, cmd, 0, 1, 0, 0, 0, 0,
                                                deg_to_deg_e7(lat), deg_to_deg_e7(lon), 100)


def test_mission_path_keeps_positional_nav_items_and_maps_seqs():
    items = [_item(0, mav.MAV_CMD_NAV_WAYPOINT, 0, 0),  # home: not part of the path
             _item(1, mav.MAV_CMD_NAV_WAYPOINT, 100, 0),
             _item(2, mav.MAV_CMD_DO_CHANGE_SPEED, 0, 0),
             _item(3, mav.MAV_CMD_NAV_WAYPOINT, 300, 50),
             mav.MAVLink_mission_item_int_message(1, 191, 4, 6, 16, 0, 1, 0, 0, 0, 0, 0, 0, 50),
             _item(5, mav.MAV_CMD_NAV_LOITER_UNLIM, 500, 0)]
    mp = mission_path(items, FRAME)
    assert mp is not None and mp.seqs == (1, 3, 5)
    assert np.allclose(mp.points, [[0, 100], [50, 300], [0, 500]], atol=0.01)
    assert [mp.index_of_seq(s) for s in (1, 2, 3, 4, 5, 9)] == [0, 1, 1, 2, 2, 2]
    assert mp.seq_of_index(1) == 3 and mp.seq_of_index(7) == 5
    assert mission_path(items[:1], FRAME) is None


def test_mission_download_protocol_with_a_lost_reply():
    d = MissionDownload(timeout_s=1.0, retries=2)
    out = d.start((1, 1), 0.0)
    assert out[0].get_type() == "MISSION_REQUEST_LIST"
    out = d.on_message(mav.MAVLink_mission_count_message(1, 191, 2), 0.1)
    assert out[0].get_type() == "MISSION_REQUEST_INT" and out[0].seq == 0
    assert d.poll(0.5) == []  # not yet overdue
    again = d.poll(1.2)  # the item never came: asked again
    assert again[0].get_type() == "MISSION_REQUEST_INT" and again[0].seq == 0
    assert d.on_message(_item(1, 16, 0, 0), 1.3) == []  # out of order: ignored
    out = d.on_message(_item(0, 16, 0, 0), 1.3)
    assert out[0].seq == 1
    out = d.on_message(_item(1, 16, 10, 0), 1.4)
    assert out[0].get_type() == "MISSION_ACK" and not d.active
    assert [m.seq for m in d.items] == [0, 1] and d.completed == 1


def test_mission_download_restarts_after_the_retries():
    d = MissionDownload(timeout_s=1.0, retries=1)
    d.start((1, 1), 0.0)
    assert d.poll(1.1)[0].get_type() == "MISSION_REQUEST_LIST"
    assert d.poll(2.2)[0].get_type() == "MISSION_REQUEST_LIST" and d.restarts == 1
