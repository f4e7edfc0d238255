"""The guard, the steering encoders, the ACK book, and what the app refuses at start."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.quaternion import Quaternion

from companion.app import build_drivers
from companion.batch import EgoBatch, Guidance
from companion.config import ConfigError, parse_config
from companion.core import CompanionCore
from companion.drivers.base import snapshot
from companion.geometry import G
from companion.link.commands import (
    ROLL_ONLY_MASK,
    AckBook,
    AttitudeSteering,
    Guard,
    HeadingSteering,
    aim_course,
    all_finite,
    set_mode_message,
)

CFG = parse_config({"airframe": {"speed_mps": 15.0, "max_yaw_rate_dps": 20.0,
                                 "max_roll_deg": 40.0},
                    "mavlink": {"course_resend_deg": 5.0, "course_refresh_s": 2.0}})
OMEGA = CFG.airframe.max_yaw_rate_rad_s
TARGET = (1, 1)
anything = st.floats(allow_nan=True, allow_infinity=True)


def _g(course, rate, roll):
    return Guidance(course=np.array([course]), turn_rate=np.array([rate]),
                    roll=np.array([roll]), engaged=np.array([True]), track_id=np.array([3]))


def _ego(heading=0.3, speed=15.0):
    return EgoBatch(pos=np.zeros((1, 2)), heading=np.array([heading]), speed=np.array([speed]))


@given(anything, anything, anything)
def test_guard_never_lets_a_bad_value_through(course, rate, roll):
    guard = Guard(CFG)
    sp = guard.setpoint(_g(course, rate, roll), _ego())
    for steering in (HeadingSteering(CFG), AttitudeSteering(CFG)):
        for m in steering.step(TARGET, sp, 0.0):
            assert all_finite(m)
            if m.get_type() == "COMMAND_INT":
                assert 0.0 <= m.param2 < 360.0
                assert CFG.mavlink.lateral_accel_min_mps2 <= m.param3 <= (
                    G * math.tan(CFG.airframe.max_roll_rad) + 1e-9)
            else:
                assert abs(Quaternion(list(m.q)).euler[0]) <= CFG.airframe.max_roll_rad + 1e-6
    bad = not all(math.isfinite(v) for v in (course, rate, roll)) or abs(rate) > OMEGA * (1 + 1e-9)
    assert guard.bad_records == int(bad) and sp.held == bad


def test_bad_record_is_replaced_by_the_last_good_course_and_wings_level():
    guard = Guard(CFG)
    good = guard.setpoint(_g(1.0, 0.1, 0.2), _ego())
    held = guard.setpoint(_g(float("nan"), 0.1, 0.2), _ego())
    assert not good.held and held.held and guard.bad_records == 1
    assert held.course == 1.0 and held.roll == 0.0 and held.turn_rate == 0.0
    first = Guard(CFG).setpoint(_g(0.0, 5.0 * OMEGA, 0.0), _ego(heading=0.3))
    assert first.held and first.course == 0.3  # no good course yet: the current heading


def test_roll_is_clamped_and_its_sign_converted():
    sp = Guard(CFG).setpoint(_g(0.0, 0.1, math.radians(70.0)), _ego())  # ENU +: left bank
    (m,) = AttitudeSteering(CFG).step(TARGET, sp, 1.0)
    assert m.type_mask == ROLL_ONLY_MASK
    roll = Quaternion(list(m.q)).euler[0]
    assert math.isclose(roll, -CFG.airframe.max_roll_rad, abs_tol=1e-6)  # NED: left = negative


def test_heading_resent_only_on_change_or_refresh():
    st_ = HeadingSteering(CFG)
    guard = Guard(CFG)
    course0 = math.pi / 2  # north
    sent = []
    for i, c in enumerate([0.0, 2.0, 4.0, 6.0, 6.5, 7.0]):  # degrees of turn
        sp = guard.setpoint(_g(course0 - math.radians(c), 0.0, 0.0), _ego(heading=course0))
        sent.append(bool(st_.step(TARGET, sp, 0.1 * i)))
    assert sent == [True, False, False, True, False, False]
    sp = guard.setpoint(_g(course0 - math.radians(7.0), 0.0, 0.0), _ego(heading=course0))
    (m,) = st_.step(TARGET, sp, 2.4)  # refresh after course_refresh_s
    assert m.command == mav.MAV_CMD_GUIDED_CHANGE_HEADING and m.param1 == 0
    assert math.isclose(m.param2, 7.0, abs_tol=1e-6)


def test_lateral_accel_floor_and_turn():
    st_ = HeadingSteering(CFG)
    sp = Guard(CFG).setpoint(_g(0.0, 0.1, 0.0), _ego(heading=0.0))
    (m,) = st_.step(TARGET, sp, 0.0)
    assert m.param3 == CFG.mavlink.lateral_accel_min_mps2  # 15 * 0.1 = 1.5 < floor 5
    sp = Guard(CFG).setpoint(_g(0.05, OMEGA, 0.0), _ego(heading=0.0))
    st_.reset()
    (m,) = st_.step(TARGET, sp, 0.0)
    assert math.isclose(m.param3, 15.0 * OMEGA)


def test_the_sent_course_leads_by_the_given_error_within_a_quarter_turn():
    sp = Guard(CFG).setpoint(_g(0.0 + OMEGA * 0.1, OMEGA, 0.0), _ego(heading=0.0))
    assert math.isclose(aim_course(sp, 0.5), 0.5)
    assert aim_course(sp, 0.0) == sp.course  # no lead: the guidance's own
    far = Guard(CFG).setpoint(_g(-OMEGA * 0.1, -OMEGA, 0.0), _ego(heading=0.0))
    assert math.isclose(aim_course(far, 100.0), -math.pi / 2)  # at most a quarter turn
    beyond = Guard(CFG).setpoint(_g(0.8, OMEGA, 0.0), _ego(heading=0.0))
    assert aim_course(beyond, 0.5) == 0.8  # never short of the guidance's course


def test_ack_book_counts_refusals_and_timeouts():
    book = AckBook()
    book.expect(mav.MAV_CMD_DO_SET_MODE, 0.0)
    assert not book.overdue(mav.MAV_CMD_DO_SET_MODE, 0.5, 1.0)
    assert book.overdue(mav.MAV_CMD_DO_SET_MODE, 1.5, 1.0) and book.timeouts == 1
    book.on_ack(mav.MAVLink_command_ack_message(43002, mav.MAV_RESULT_FAILED, 0, 0, 1, 191))
    book.on_ack(mav.MAVLink_command_ack_message(176, mav.MAV_RESULT_ACCEPTED, 0, 0, 1, 191))
    assert book.refused == {"MAV_CMD_GUIDED_CHANGE_HEADING:MAV_RESULT_FAILED": 1}
    assert book.accepted == 1 and book.refusals == 1


def test_all_finite_spots_a_nan_anywhere():
    assert all_finite(set_mode_message(TARGET, 15))
    bad = mav.MAVLink_set_attitude_target_message(0, 1, 1, 198, [1, 0, float("nan"), 0], 0, 0,
                                                  0, 0)
    assert not all_finite(bad)


@pytest.mark.parametrize(("mavlink", "key"), [
    ({"flavour": "px4", "autopilot": "px4"}, "mavlink.steering"),  # heading: not on PX4
    ({"flavour": "px4", "steering": "attitude"}, "mavlink.autopilot"),  # ardupilotmega
    ({"flavour": "ardupilot", "autopilot": "px4"}, "mavlink.autopilot"),
    ({"flavour": "px4", "autopilot": "px4", "steering": "attitude", "guidance_rate_hz": 2.0},
     "mavlink.guidance_rate_hz"),  # PX4's OFFBOARD stream must run at more than 2 Hz
])
def test_a_px4_link_that_cannot_work_is_refused_naming_the_key(mavlink, key):
    with pytest.raises(ConfigError) as err:
        CompanionCore(parse_config({"mavlink": mavlink, "sensors": [{"kind": "laser"}]}))
    assert err.value.key == key
    CompanionCore(parse_config({"mavlink": {"flavour": "px4", "autopilot": "any",
                                            "steering": "attitude"},
                                "sensors": [{"kind": "laser"}]}))  # a working PX4 link


def test_transportless_sensors_are_refused_at_start():
    with pytest.raises(ConfigError, match="at least one sensor"):
        CompanionCore(parse_config({}))
    with pytest.raises(ConfigError) as err:
        build_drivers(parse_config({"sensors": [{"kind": "radar"}]}))
    assert err.value.key == "sensors[0].transport.kind"
    with pytest.raises(ConfigError) as err:
        build_drivers(parse_config({"sensors": [
            {"kind": "radar", "transport": {"kind": "can", "protocol": "sonar"}}]}))
    assert err.value.key == "sensors[0].transport.protocol"
    streams = build_drivers(parse_config({"sensors": [
        {"id": "l", "kind": "laser", "transport": {"kind": "serial", "port": "/dev/ttyS9"}},
        {"id": "a", "kind": "radar", "transport": {"kind": "can", "protocol": "t79"}},
        {"id": "b", "kind": "radar", "transport": {"kind": "can", "protocol": "t79",
                                                   "radar_id": 1}}]}))
    assert sorted(streams) == ["l", "t79@socketcan:can0"]  # both T-79s share one bus driver
    # every device reports health before anything is opened, in the one shape of the
    # driver contract: {name: counters}, the laser by its id, the shared T-79 bus as its
    # link plus one entry per radar's sensor id
    assert snapshot(streams["l"], 0.0)["l"]["frames"] == 0
    assert sorted(snapshot(streams["t79@socketcan:can0"], 0.0)) == ["a", "b", "link"]
    usharp = build_drivers(parse_config({"sensors": [
        {"id": "u", "kind": "radar", "transport": {"kind": "can", "protocol": "usharp"}}]}))
    assert snapshot(usharp["u"], 0.0)["u"]["malformed"] == 0


def test_companion_run_refuses_px4_with_heading_steering_naming_the_key(tmp_path, capsys):
    from companion.cli import main

    cfg = tmp_path / "px4.yaml"
    cfg.write_text("mavlink: {flavour: px4, autopilot: px4}\nsensors: [{kind: laser, "
                   "transport: {kind: serial, port: /dev/ttyS9}}]\n")
    assert main(["run", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "mavlink.steering" in err and "Traceback" not in err
