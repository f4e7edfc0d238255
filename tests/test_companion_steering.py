"""The 43002 course lead derived from ArduPlane's heading loop (docs/companion.md "Steering").

ArduPlane commands bank = GUIDED_P · course error (cdeg per rad; GUIDED_I = GUIDED_D = 0
by default), clipped to atan(param3 / g) and ROLL_LIMIT_DEG (ModeGuided::update). The
companion must send a param2/param3 pair under which that law banks the coordinated-turn
roll φ = atan(ωV/g) of the guidance's commanded turn rate.
"""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from companion.config import parse_config
from companion.core import CompanionCore
from companion.link.commands import G, Guard, HeadingLoop, HeadingSteering
from companion.link.frames import ned_deg_to_enu_rad
from tests.companion_helpers import CFG, ArduPilotLike, fly, items
from tests.test_companion_commands import _ego, _g


def ardupilot_bank(param2_deg: float, param3: float, heading_enu: float, guided_p: float,
                   roll_limit: float) -> float:
    """ArduPlane's GUIDED heading loop, P only: the bank (rad) it commands for a 43002."""
    error = math.remainder(ned_deg_to_enu_rad(param2_deg) - heading_enu, 2 * math.pi)
    desired_cdeg = guided_p * abs(error)
    limit_cdeg = min(math.degrees(math.atan(max(param3, 0.05) / G)) * 100.0,
                     math.degrees(roll_limit) * 100.0)
    return math.radians(min(desired_cdeg, limit_cdeg) / 100.0)


@given(guided_p=st.floats(1000.0, 20000.0), speed=st.floats(8.0, 30.0),
       rate_dps=st.floats(2.0, 25.0), heading=st.floats(-3.0, 3.0))
def test_the_sent_pair_banks_the_roll_of_the_commanded_turn(guided_p, speed, rate_dps,
                                                            heading):
    cfg = parse_config({"sensors": [{"id": "f", "kind": "laser", "rate_hz": 50.0}],
                        "airframe": {"speed_mps": 15.0, "max_yaw_rate_dps": 25.0,
                                     "max_roll_deg": 45.0},
                        "mavlink": {"lateral_accel_min_mps2": 0.05}})
    omega = math.radians(rate_dps)
    loop = HeadingLoop(guided_p, math.radians(45.0))
    steer = HeadingSteering(cfg, loop=loop)
    sp = Guard(cfg).setpoint(_g(heading + omega * 0.1, omega, 0.0), _ego(heading, speed))
    (m,) = steer.step((1, 1), sp, 0.0)
    need = min(math.atan(omega * speed / G), math.radians(45.0))
    bank = ardupilot_bank(m.param2, m.param3, heading, guided_p, math.radians(45.0))
    if loop.lead(omega, speed, math.radians(45.0), math.radians(5.0)) < math.pi / 2:
        assert math.isclose(bank, need, rel_tol=1e-4, abs_tol=1e-4)
    # after turning by the re-send threshold the loop still banks at least that much
    turned = heading + math.radians(cfg.mavlink.course_resend_deg) * 0.999
    after = ardupilot_bank(m.param2, m.param3, turned, guided_p, math.radians(45.0))
    if loop.lead(omega, speed, math.radians(45.0), math.radians(5.0)) < math.pi / 2:
        assert after >= need * (1 - 1e-4) - 1e-4


def test_default_guided_p_at_25_dps_and_15_mps():
    """The figure of the field trial: the old 1 s lead gave a 25° error, ~22° of bank."""
    loop = HeadingLoop()
    omega, v = math.radians(25.0), 15.0
    phi = math.atan(omega * v / G)  # 33.7°
    lead = loop.lead(omega, v, math.radians(45.0), 0.0)
    assert math.isclose(lead, math.degrees(phi) * 100.0 / 5000.0)  # 0.674 rad = 38.6°
    assert math.isclose(5000.0 * math.radians(25.0) / 100.0, 21.8, abs_tol=0.1)


def test_the_heading_loop_parameters_are_read_at_start_and_defaulted_if_unanswered():
    ap = ArduPilotLike(items((300.0, 600.0)), params={"GUIDED_P": 12000.0,
                                                      "LIM_ROLL_CD": 3500.0})
    core = CompanionCore(CFG)
    fly(ap, core, 0.0, 10.0)
    assert core.steering.loop == HeadingLoop(12000.0, math.radians(35.0))
    assert core.health(10.0)["autopilot_params"] == {"GUIDED_P": 12000.0,
                                                     "LIM_ROLL_CD": 3500.0}
    silent = ArduPilotLike(items((300.0, 600.0)), answer_params=False)
    core = CompanionCore(CFG)
    fly(silent, core, 0.0, 10.0)
    assert silent.param_reads.count("GUIDED_P") == 3
    assert core.counts["param_defaults"] == 1 and core.steering.loop == HeadingLoop()
