"""ArduPlane GUIDED semantics of the emulated autopilot, driven with pymavlink (fast time).

Each test flies the JSBSim aircraft in the in-process tier (seconds of flight in well
under a second of wall time) and talks to it only through MAVLink bytes.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.quaternion import Quaternion

from sitl.mavsim.harness import SitlConfig
from sitl.mavsim.missions import MissionItem, deg_e7, home_item
from sitl.mavsim.plane import AUTO, GUIDED, LOITER
from tests.mavsim_helpers import (
    COMPID,
    SYSID,
    command_int,
    command_long,
    course_error_deg,
    distance_to,
    heartbeat_mode,
    make,
    set_mode,
)

HEADING = mav.MAV_CMD_GUIDED_CHANGE_HEADING
REPOSITION = mav.MAV_CMD_DO_REPOSITION
ROLL_ONLY = 198  # ignore attitude, pitch/yaw rate, throttle: roll from q only


def test_change_heading_is_reached_and_held():
    sitl, gcs = make()
    assert set_mode(sitl, gcs, GUIDED) == mav.MAV_RESULT_ACCEPTED
    assert command_int(sitl, gcs, HEADING, 0, 90.0, 10.0) == mav.MAV_RESULT_ACCEPTED
    sitl.advance(25.0)
    worst = 0.0
    for _ in range(40):  # held for 20 s with no re-send (43002 has no timeout)
        sitl.advance(0.5)
        worst = max(worst, course_error_deg(sitl, 90.0))
    assert worst < 3.0


def test_heading_bank_limit_follows_lateral_acceleration():
    """param3 is a lateral-acceleration cap: 2 m/s² turns with at most atan(2/g) ≈ 11.5°."""
    sitl, gcs = make()
    set_mode(sitl, gcs, GUIDED)
    sitl.advance(20.0)  # settle out of the entry loiter
    command_int(sitl, gcs, HEADING, 0, (math.degrees(sitl.state.course_rad) + 180) % 360, 2.0)
    sitl.advance(3.0)  # roll out of the loiter bank first
    peak = 0.0
    for _ in range(80):
        sitl.advance(0.1)
        peak = max(peak, abs(math.degrees(sitl.state.roll_rad)))
    assert 8.0 < peak < 15.0


def test_change_heading_refused_outside_guided_and_bad_angle_denied():
    sitl, gcs = make()
    assert heartbeat_mode(sitl, gcs) == LOITER
    assert command_int(sitl, gcs, HEADING, 0, 90.0, 10.0) == mav.MAV_RESULT_FAILED
    set_mode(sitl, gcs, GUIDED)
    assert command_int(sitl, gcs, HEADING, 0, 360.0, 10.0) == mav.MAV_RESULT_DENIED
    assert command_int(sitl, gcs, HEADING, 0, -1.0, 10.0) == mav.MAV_RESULT_DENIED


def test_mode_change_cancels_heading_override():
    sitl, gcs = make()
    set_mode(sitl, gcs, GUIDED)
    command_int(sitl, gcs, HEADING, 0, 0.0, 10.0)
    sitl.advance(30.0)
    set_mode(sitl, gcs, LOITER)
    set_mode(sitl, gcs, GUIDED)  # re-entry loiters at the current point: the aircraft circles
    courses = []
    for _ in range(60):
        sitl.advance(0.5)
        courses.append(math.degrees(sitl.state.course_rad))
    spread = max(course_error_deg(sitl, c) for c in courses)
    assert spread > 90.0


def _send_roll(gcs, roll_deg: float, mask: int = ROLL_ONLY, pitch_deg: float = 0.0) -> None:
    q = Quaternion([math.radians(roll_deg), math.radians(pitch_deg), 0.0]).q
    gcs.mav.set_attitude_target_send(0, SYSID, COMPID, mask, list(q), 0, 0, 0, 0.5)


def test_attitude_target_acts_then_expires_after_3_s():
    sitl, gcs = make()
    set_mode(sitl, gcs, GUIDED)
    command_int(sitl, gcs, HEADING, 0, 0.0, 10.0)
    sitl.advance(30.0)
    for _ in range(50):  # 5 s at 10 Hz: bank left 30°
        _send_roll(gcs, -30.0)
        sitl.advance(0.1)
    assert abs(math.degrees(sitl.state.roll_rad) + 30.0) < 4.0
    sitl.advance(2.5)  # still within 3 s of the last message: still banked
    assert abs(math.degrees(sitl.state.roll_rad) + 30.0) < 4.0
    sitl.advance(1.5)  # expired: heading hold (still live, no timeout) rolls out to the right
    assert math.degrees(sitl.state.roll_rad) > 0.0
    sitl.advance(30.0)
    assert course_error_deg(sitl, 0.0) < 5.0


def test_attitude_target_pitch_only_with_pitch_selected_and_ignored_outside_guided():
    sitl, gcs = make()
    sitl.advance(10.0)
    rolls = []
    for _ in range(30):  # LOITER circles clockwise (right bank): a left roll must be ignored
        _send_roll(gcs, -30.0)
        sitl.advance(0.1)
        rolls.append(math.degrees(sitl.state.roll_rad))
    assert min(rolls) > 5.0
    set_mode(sitl, gcs, GUIDED)
    for _ in range(30):  # type_mask 7: attitude used (roll + pitch from q)
        _send_roll(gcs, 0.0, mask=7, pitch_deg=10.0)
        sitl.advance(0.1)
    assert abs(math.degrees(sitl.state.pitch_rad) - 10.0) < 3.0
    assert abs(math.degrees(sitl.state.roll_rad)) < 4.0


def test_reposition_switches_to_guided_flies_there_and_loiters():
    sitl, gcs = make()
    home = sitl.vehicle.home
    lat, lon = sitl.vehicle.frame.ne_to_latlon(500.0, 300.0)
    assert command_int(sitl, gcs, REPOSITION, -1, 0, 0, 0, deg_e7(lat), deg_e7(lon), 120.0) == (
        mav.MAV_RESULT_FAILED)  # no change-mode flag and not in GUIDED
    assert command_int(sitl, gcs, REPOSITION, -1, 1, 50.0, 0, deg_e7(lat), deg_e7(lon),
                       120.0) == mav.MAV_RESULT_ACCEPTED
    assert heartbeat_mode(sitl, gcs) == GUIDED
    assert sitl.run_until(lambda: distance_to(sitl, lat, lon) < 70.0, 80.0)
    sitl.advance(20.0)
    radii = []
    for _ in range(60):
        sitl.advance(0.5)
        radii.append(distance_to(sitl, lat, lon))
    assert min(radii) > 35.0 and max(radii) < 70.0  # circling the point at param3 = 50 m
    assert abs(sitl.state.alt_m - (home.alt_amsl_m + 120.0)) < 8.0


def test_reposition_as_command_long_is_unsupported_and_bad_target_denied():
    sitl, gcs = make()
    lat, lon = sitl.vehicle.frame.ne_to_latlon(500.0, 300.0)
    assert command_long(sitl, gcs, REPOSITION, -1, 1, 0, 0, lat, lon, 120.0) == (
        mav.MAV_RESULT_UNSUPPORTED)
    assert command_int(sitl, gcs, REPOSITION, -1, 1, 0, 0, 0, 0, 120.0) == (
        mav.MAV_RESULT_DENIED)  # lat/lon 0: Location::sanitize() would change it
    assert command_int(sitl, gcs, REPOSITION, -1, 1, 0, 0, deg_e7(lat), deg_e7(lon), 0.0) == (
        mav.MAV_RESULT_DENIED)  # relative alt 0 likewise
    assert heartbeat_mode(sitl, gcs) == LOITER


def test_position_target_changes_only_altitude():
    sitl, gcs = make()
    set_mode(sitl, gcs, GUIDED)
    command_int(sitl, gcs, HEADING, 0, 90.0, 10.0)
    sitl.advance(30.0)
    far_lat, far_lon = sitl.vehicle.frame.ne_to_latlon(-3000.0, -3000.0)
    alt0 = sitl.state.alt_m
    # Z ignored: nothing changes at all
    gcs.mav.set_position_target_global_int_send(
        0, SYSID, COMPID, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mav.POSITION_TARGET_TYPEMASK_Z_IGNORE, deg_e7(far_lat), deg_e7(far_lon), 150.0,
        0, 0, 0, 0, 0, 0, 0, 0)
    sitl.advance(20.0)
    assert abs(sitl.state.alt_m - alt0) < 3.0
    gcs.mav.set_position_target_global_int_send(
        0, SYSID, COMPID, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0, deg_e7(far_lat),
        deg_e7(far_lon), 150.0, 5.0, 5.0, 0, 0, 0, 0, 0, 0)
    sitl.advance(40.0)
    assert abs(sitl.state.alt_m - (sitl.vehicle.home.alt_amsl_m + 150.0)) < 5.0
    assert course_error_deg(sitl, 90.0) < 3.0  # lat/lon and velocity ignored


def _square_mission(sitl_home=(38.7369, -9.1395)) -> tuple[MissionItem, ...]:
    from companion.link.frames import LocalFrame

    frame = LocalFrame(*sitl_home)
    items = [home_item(*sitl_home, 0.0)]
    for n, e in ((600.0, 0.0), (600.0, 600.0), (0.0, 600.0)):
        lat, lon = frame.ne_to_latlon(n, e)
        items.append(MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=deg_e7(lat), y=deg_e7(lon),
                                 z=100.0))
    return tuple(items)


def test_auto_resumes_toward_the_current_item_from_where_it_is():
    mission = _square_mission()
    sitl, gcs = make(SitlConfig(mission=mission))
    assert heartbeat_mode(sitl, gcs) == AUTO
    assert sitl.run_until(lambda: sitl.vehicle.current_seq == 2, 90.0)
    set_mode(sitl, gcs, GUIDED)
    command_int(sitl, gcs, HEADING, 0, 270.0, 10.0)  # fly away, west
    sitl.advance(30.0)
    assert set_mode(sitl, gcs, AUTO) == mav.MAV_RESULT_ACCEPTED
    current = gcs.wait(sitl, "MISSION_CURRENT", 1.5)
    assert current is not None and current.seq == 2
    wp = mission[2]
    sitl.advance(25.0)  # turned round: now heading straight at item 2, not back to the leg
    n, e = sitl.vehicle.frame.to_ne(wp.lat_deg, wp.lon_deg)
    bearing = math.degrees(math.atan2(e - sitl.state.east_m, n - sitl.state.north_m)) % 360
    assert course_error_deg(sitl, bearing) < 10.0
    d0 = distance_to(sitl, wp.lat_deg, wp.lon_deg)
    sitl.advance(5.0)
    assert distance_to(sitl, wp.lat_deg, wp.lon_deg) < d0 - 40.0
    assert sitl.run_until(lambda: sitl.vehicle.current_seq == 3, 90.0)


def test_unknown_command_is_unsupported_not_silent():
    sitl, gcs = make()
    assert command_long(sitl, gcs, 31010, 1, 2, 3) == mav.MAV_RESULT_UNSUPPORTED
    assert command_int(sitl, gcs, 42999) == mav.MAV_RESULT_UNSUPPORTED
