"""PX4 OFFBOARD steering (``OffboardSteering``): what goes out is always a setpoint PX4
fixed-wing flies as meant: attitude and thrust used, body rates ignored, finite, inside
the envelope (docs/companion.md "PX4")."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st
from pymavlink.quaternion import Quaternion

from companion.config import parse_config
from companion.link.commands import (
    PX4_ATTITUDE_MASK,
    OffboardSteering,
    Setpoint,
    all_finite,
    make_steering,
)

CFG = parse_config({"mavlink": {"flavour": "px4", "autopilot": "px4", "steering": "attitude"},
                    "sensors": [{"kind": "laser"}]})
finite = st.floats(-1e4, 1e4, allow_nan=False)


def test_px4_steers_by_offboard_attitude_with_thrust_and_body_rates_ignored():
    assert isinstance(make_steering(CFG), OffboardSteering)
    assert PX4_ATTITUDE_MASK & 0b111 == 0b111  # roll, pitch, yaw rates ignored
    assert not PX4_ATTITUDE_MASK & (64 | 128)  # thrust and attitude used


@given(roll=st.floats(-3.0, 3.0), height=finite, climb=st.floats(-50, 50), start=finite,
       heading=st.floats(-10.0, 10.0))
def test_every_offboard_setpoint_is_finite_and_inside_the_envelope(roll, height, climb, start,
                                                                   heading):
    alt = [(start, 0.0)]
    steering = OffboardSteering(CFG, lambda: alt[0])
    steering.step((1, 1), Setpoint(0.0, 0.0, 0.0, 12.0, heading, False), 0.0)  # takes start
    alt[0] = (height, climb)
    msg = steering.step((1, 1), Setpoint(0.0, 0.1, roll, 12.0, heading, False), 1.0)[0]
    assert all_finite(msg) and msg.type_mask == PX4_ATTITUDE_MASK
    r, p, _ = Quaternion(list(msg.q)).euler
    mc, af = CFG.mavlink, CFG.airframe
    assert abs(r) <= af.max_roll_rad + 1e-6 and abs(p) <= mc.offboard_max_pitch_rad + 1e-6
    assert 0.0 < msg.thrust == mc.offboard_thrust <= 1.0


def test_the_altitude_hold_pitches_up_below_the_start_and_down_above_it():
    alt = [(100.0, 0.0)]
    steering = OffboardSteering(CFG, lambda: alt[0])
    trim = CFG.mavlink.offboard_pitch_trim_rad
    assert math.isclose(steering.pitch(), trim)  # the first call takes the reference
    alt[0] = (95.0, 0.0)
    assert steering.pitch() > trim
    alt[0] = (105.0, 0.0)
    assert steering.pitch() < trim
    alt[0] = (100.0, 3.0)  # climbing through the reference: damped
    assert steering.pitch() < trim
    steering.reset()
    alt[0] = (105.0, 0.0)
    assert math.isclose(steering.pitch(), trim)  # a new stream holds its own height
