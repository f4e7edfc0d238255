"""The heading steering turns the SITL aircraft at the rate the guidance assumes.

Issue: on the real ArduPlane, whose 43002 loop commands bank = GUIDED_P · course error
(GUIDED_P 5000 cdeg/rad by default, ``ModeGuided::update``), a course sent one second of
turn ahead gave ~22° of bank and 5-6 °/s where the guidance assumed 25 °/s. The emulated
ArduPlane now flies that same loop law (docs/mavlink_sitl.md "The 43002 loop"), and the
companion derives its course lead from GUIDED_P (docs/companion.md "Steering"). Here the
companion's own ``HeadingSteering`` commands a constant turn rate in GUIDED on the
in-process JSBSim SITL, and the achieved course rate is measured from the flight model.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.geometry import wrap_angle
from companion.link.commands import HeadingLoop, HeadingSteering, Setpoint
from companion.link.frames import ned_yaw_to_enu_rad
from sitl.inprocess import north_mission
from sitl.mavsim.harness import Sitl, SitlConfig
from tests.test_companion_sitl import config

STEP_S = 0.1  # the companion's guidance period in these flights (10 Hz)
OMEGA = math.radians(15.0)  # commanded turn rate, within the test airframe's 20 °/s


def _fly_turn(steering: HeadingSteering, guided_p: float, seconds: float = 4.0
              ) -> list[tuple[float, float]]:
    """(time since the first command, ENU course rate) every guidance step."""
    sitl = Sitl(SitlConfig(mission=north_mission((2000.0, 4000.0)),
                           params={"GUIDED_P": guided_p}))
    client = sitl.connect("companion", 1, 191)
    sitl.advance(3.0)  # wings level on the straight AUTO leg
    assert abs(sitl.state.r_rad_s) < 0.01
    client.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0,
                                 mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                 mav.PLANE_MODE_GUIDED, 0, 0, 0, 0, 0)
    steering.reset()
    rates: list[tuple[float, float]] = []
    t0 = sitl.t_s
    course = ned_yaw_to_enu_rad(sitl.state.course_rad)
    while sitl.t_s - t0 < seconds:
        s = sitl.state
        heading = ned_yaw_to_enu_rad(s.course_rad)
        sp = Setpoint(course=float(wrap_angle(heading + OMEGA * STEP_S)), turn_rate=OMEGA,
                      roll=math.atan(OMEGA * s.groundspeed_mps / 9.80665),
                      speed=s.groundspeed_mps, heading=heading, held=False)
        for m in steering.step((1, 1), sp, sitl.t_s):
            client.mav.send(m)
        sitl.advance(STEP_S)
        new = ned_yaw_to_enu_rad(sitl.state.course_rad)
        rates.append((sitl.t_s - t0, float(wrap_angle(new - course)) / STEP_S))
        course = new
    assert sitl.vehicle.mode == mav.PLANE_MODE_GUIDED
    return rates


def _first_reaching(rates: list[tuple[float, float]], share: float) -> float:
    return next((t for t, r in rates if r >= share * OMEGA), math.inf)


@pytest.mark.slow
def test_with_the_default_guided_p_the_turn_rate_reaches_90_percent_within_1_s():
    cfg = config()
    rates = _fly_turn(HeadingSteering(cfg, HeadingLoop(guided_p=5000.0)), guided_p=5000.0)
    assert _first_reaching(rates, 0.9) <= 1.0, rates[:12]
    steady = [r for t, r in rates if t >= 1.5]
    assert min(steady) >= 0.9 * OMEGA and max(steady) <= 1.3 * OMEGA, steady


@pytest.mark.slow
def test_a_lead_that_ignores_guided_p_turns_too_slowly():
    """The old behaviour, for contrast: a model of a stiff loop (GUIDED_P 12000 assumed)
    on the default ArduPlane banks too little and never reaches the commanded rate."""
    cfg = config()
    stiff = HeadingSteering(replace(cfg), HeadingLoop(guided_p=20000.0))
    rates = _fly_turn(stiff, guided_p=5000.0)
    assert _first_reaching(rates, 0.9) == math.inf
