"""Which HEARTBEAT is "the autopilot", and when the companion re-locks (docs/companion.md).

Seen on tier 3: a HEARTBEAT from (1, 154) with autopilot GENERIC arriving first became
the autopilot forever, so the real ArduPlane's telemetry was ignored.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import parse_config
from companion.core import CompanionCore
from tests.companion_helpers import AP, AUTO, CFG, ArduPilotLike, fly, heartbeat, items, msg


def test_a_generic_heartbeat_first_does_not_become_the_autopilot():
    core = CompanionCore(CFG)
    core.on_message(heartbeat(AUTO, (1, 154), autopilot=mav.MAV_AUTOPILOT_GENERIC), 0.0)
    ap = ArduPilotLike(items((300.0, 600.0)))
    fly(ap, core, 0.0, 5.0)
    assert core.target == AP
    assert core.path is not None and core.health(5.0)["failsafe"] == []
    assert core.health(5.0)["ignored"] == {"compid": 1}


def test_everything_else_is_ignored_and_counted_per_reason():
    core = CompanionCore(CFG)
    core.on_message(heartbeat(AUTO, (2, 1)), 0.0)  # another vehicle
    core.on_message(heartbeat(AUTO, (1, 2)), 0.0)  # a second component (compid 1 wanted)
    core.on_message(heartbeat(AUTO, kind=mav.MAV_TYPE_QUADROTOR), 0.0)
    core.on_message(heartbeat(AUTO, (1, 190), kind=mav.MAV_TYPE_GCS,
                              autopilot=mav.MAV_AUTOPILOT_INVALID), 0.0)  # a GCS
    core.on_message(heartbeat(AUTO, autopilot=mav.MAV_AUTOPILOT_GENERIC), 0.0)
    assert core.target is None
    core.on_message(heartbeat(AUTO), 0.1)
    assert core.target == AP
    pos = mav.MAVLink_global_position_int_message(0, 1, 1, 0, 0, 0, 0, 0, 0)
    core.on_message(msg(pos, (1, 154)), 0.2)  # not from the locked autopilot
    ignored = core.health(0.2)["ignored"]
    assert ignored == {"sysid": 1, "compid": 2, "type": 1, "autopilot": 1, "source": 1}


def test_autopilot_any_accepts_a_generic_autopilot_but_never_invalid():
    cfg = parse_config({"sensors": [{"id": "front", "kind": "laser", "rate_hz": 50.0}],
                        "mavlink": {"autopilot": "any"}})
    core = CompanionCore(cfg)
    core.on_message(heartbeat(AUTO, autopilot=mav.MAV_AUTOPILOT_INVALID), 0.0)
    assert core.target is None
    core.on_message(heartbeat(AUTO, autopilot=mav.MAV_AUTOPILOT_GENERIC), 0.0)
    assert core.target == AP


def test_compid_zero_accepts_any_component_of_the_sysid():
    cfg = parse_config({"sensors": [{"id": "front", "kind": "laser", "rate_hz": 50.0}],
                        "mavlink": {"autopilot_sysid": 3, "autopilot_compid": 0}})
    core = CompanionCore(cfg)
    core.on_message(heartbeat(AUTO, (1, 1)), 0.0)
    assert core.target is None
    core.on_message(heartbeat(AUTO, (3, 7)), 0.0)
    assert core.target == (3, 7)


def test_relock_only_after_the_locked_autopilot_is_silent_for_the_link_timeout():
    cfg = parse_config({"sensors": [{"id": "front", "kind": "laser", "rate_hz": 50.0}],
                        "mavlink": {"autopilot_compid": 0}})
    core = CompanionCore(cfg)
    core.on_message(heartbeat(AUTO, (1, 1)), 0.0)
    core.on_message(heartbeat(AUTO, (1, 2)), 1.0)  # a second matching one: not while alive
    assert core.target == (1, 1)
    core.on_message(heartbeat(AUTO, (1, 2)), 3.5)  # (1, 1) silent 3.5 s > link timeout
    assert core.target == (1, 2)
    assert core.health(3.5)["relocks"] == 1


def test_stream_rates_are_requested_again_after_a_link_return():
    ap = ArduPilotLike(items((300.0, 600.0)))
    core = CompanionCore(CFG)
    t = fly(ap, core, 0.0, 3.0)
    assert len(ap.intervals) == 2  # GLOBAL_POSITION_INT and ATTITUDE
    ap.lose_acks_until = t + 5.0  # 5 s of nothing from the autopilot
    t = fly(ap, core, t, t + 8.0)
    assert len(ap.intervals) == 4 and min(ap.intervals[2:]) >= 8.0 - 1e-9


def test_stream_rates_and_home_are_requested_again_after_an_autopilot_reboot():
    ap = ArduPilotLike(items((300.0, 600.0)))
    core = CompanionCore(CFG)
    t = fly(ap, core, 0.0, 20.0)
    homes = ap.home_requests
    ap.boot_t = t  # time_boot_ms starts again from 0
    fly(ap, core, t, t + 2.0)
    assert len(ap.intervals) == 4
    assert ap.home_requests > homes
    assert core.health(t + 2.0)["reboots"] == 1
