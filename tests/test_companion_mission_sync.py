"""Mission sync against ArduPilot's MISSION_CURRENT rule (the safety defect of the field trial).

ArduPilot announces ``MISSION_CURRENT.total = num_commands() - 1`` (home excluded,
``GCS_MAVLINK::send_mission_current``); the download's MISSION_COUNT includes home. The
core once compared the two raw numbers and re-downloaded the mission on every poll, each
download resetting the avoidance state. These tests drive ``CompanionCore`` with an
autopilot that answers exactly as ArduPilot does and count what the companion asks for.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.core import CompanionCore
from companion.link.ego import mission_path
from companion.link.flavour import ARDUPILOT, NO_MISSION_TOTAL, PX4
from companion.link.frames import LocalFrame
from companion.link.mission import MissionDownload, expected_total
from tests.companion_helpers import CFG, ArduPilotLike, engaging, fly, items, msg


def test_expected_total_excludes_home():
    assert [expected_total(n) for n in (0, 1, 2, 5)] == [0, 0, 1, 4]


def test_an_ardupilot_total_downloads_the_mission_once():
    ap = ArduPilotLike(items((300.0, 600.0, 900.0)))
    core = CompanionCore(CFG)
    fly(ap, core, 0.0, 20.0)
    assert ap.request_lists == 1
    assert core.path is not None and len(core.mission.items) == 4


def test_a_changed_item_count_is_downloaded_again():
    ap = ArduPilotLike(items((300.0, 600.0)))
    core = CompanionCore(CFG)
    t = fly(ap, core, 0.0, 5.0)
    ap.items = items((300.0, 600.0, 900.0))
    fly(ap, core, t, 10.0)
    assert ap.request_lists == 2 and len(core.mission.items) == 4


def test_a_repeated_identical_download_keeps_the_avoidance_state(monkeypatch):
    import companion.core as core_module

    ap = ArduPilotLike(items((300.0, 600.0, 900.0)))
    core = CompanionCore(CFG)
    t = fly(ap, core, 0.0, 5.0)
    path = core.path
    resets = []
    real = core_module.init_avoid_state
    monkeypatch.setattr(core_module, "init_avoid_state",
                        lambda *a: resets.append(1) or real(*a))
    core.mission.items = None  # force a new download of the same mission
    fly(ap, core, t, 8.0)
    assert ap.request_lists == 2 and core.mission.completed == 2
    assert core.path is path and resets == []


def test_an_engaged_encounter_keeps_its_waypoint_and_sides_across_a_same_mission_download(
        monkeypatch):
    _, ap, core, t = engaging(monkeypatch)
    t = fly(ap, core, t, 5.0)
    assert core.phase.value == "engaged"
    before = core.avoid
    core.mission.items = None  # a re-download of the same mission mid-encounter
    fly(ap, core, t, 6.0)
    assert core.mission.completed == 2
    assert int(core.avoid.waypoint[0]) == int(before.waypoint[0])
    assert (core.avoid.swirl_side == before.swirl_side).all()


def test_same_count_with_moved_waypoints_is_noticed():
    """A GCS upload that moves waypoints but keeps the count (MISSION_CURRENT unchanged)."""
    ap = ArduPilotLike(items((300.0, 600.0, 900.0)))
    core = CompanionCore(CFG)
    t = fly(ap, core, 0.0, 3.0)
    first = core.path
    ap.items = items((300.0, 600.0, 900.0), east=200.0)
    fly(ap, core, t, t + 40.0)
    assert core.path is not first
    assert abs(float(core.path.points[0][0]) - 200.0) < 1.0


def test_a_mission_ack_from_the_autopilot_to_another_uploader_triggers_a_download():
    ap = ArduPilotLike(items((300.0, 600.0, 900.0)))
    core = CompanionCore(CFG)
    t = fly(ap, core, 0.0, 3.0)
    ap.items = items((300.0, 600.0, 900.0), east=100.0)
    ack = msg(mav.MAVLink_mission_ack_message(255, 190, mav.MAV_MISSION_ACCEPTED,
                                              mav.MAV_MISSION_TYPE_MISSION))
    core.on_message(ack, t)
    fly(ap, core, t, t + 2.0)
    assert ap.request_lists == 2
    assert abs(float(core.path.points[0][0]) - 100.0) < 1.0


def test_a_new_mission_id_in_mission_current_triggers_a_download():
    """Newer MAVLink definitions carry the stored mission's opaque id in MISSION_CURRENT."""
    ap = ArduPilotLike(items((300.0, 600.0, 900.0)))
    real = ap.telemetry

    def telemetry(t):
        out = real(t)
        for m in out:
            if m.get_type() == "MISSION_CURRENT":
                m.mission_id = 11 if t < 5.0 else 12  # not in this pymavlink: set by hand
        return out

    ap.telemetry = telemetry
    core = CompanionCore(CFG)
    fly(ap, core, 0.0, 4.9)
    assert ap.request_lists == 1
    fly(ap, core, 4.9, 7.0)
    assert ap.request_lists == 2


def test_a_spoofed_count_of_zero_on_every_request_is_not_a_permanent_failsafe():
    """Each request is answered first by a spoofed MISSION_COUNT 0 from the autopilot's id."""
    ap = ArduPilotLike(items((300.0, 600.0, 900.0)))
    real = ap.answer

    def answer(out):
        spoof = [msg(mav.MAVLink_mission_count_message(1, 191, 0, mav.MAV_MISSION_TYPE_MISSION))
                 for m in out if m.get_type() == "MISSION_REQUEST_LIST"]
        return spoof + real(out)

    ap.answer = answer
    core = CompanionCore(CFG)
    fly(ap, core, 0.0, 10.0)
    assert core.path is not None
    assert "no mission path" not in core.health(10.0)["failsafe"]
    assert core.health(10.0)["mission"]["count_mismatch"] >= 1


def test_a_count_of_65535_does_not_stall_the_companion():
    ap = ArduPilotLike(items((300.0, 600.0, 900.0)))
    real = ap.answer
    ap.answer = lambda out: [
        msg(mav.MAVLink_mission_count_message(1, 191, 65535, mav.MAV_MISSION_TYPE_MISSION))
        if r.get_type() == "MISSION_COUNT" else r for r in real(out)]
    core = CompanionCore(CFG)
    fly(ap, core, 0.0, 10.0)
    assert core.path is None and "no mission path" in core.health(10.0)["failsafe"]
    ap.answer = real
    fly(ap, core, 10.0, 40.0)
    assert core.path is not None


def _count(n: int) -> mav.MAVLink_message:
    return msg(mav.MAVLink_mission_count_message(1, 191, n, mav.MAV_MISSION_TYPE_MISSION))


@pytest.mark.parametrize(("flavour", "announced", "count", "taken"), [
    (ARDUPILOT, 2, 3, True),  # home + 2 waypoints, announced without home
    (ARDUPILOT, 3, 3, False),
    (PX4, 3, 3, True),  # PX4 has no home item: total is the count (mavlink_mission.cpp)
    (PX4, 2, 3, False),  # ... so ArduPilot's rule would refuse PX4's real answer
    (PX4, NO_MISSION_TOTAL, 0, True),  # no mission: UINT16_MAX
    (ARDUPILOT, NO_MISSION_TOTAL, 0, False),
])
def test_each_flavour_checks_the_count_against_its_own_mission_current_rule(
        flavour, announced, count, taken):
    download = MissionDownload(total=flavour.expected_total)
    download.announced = announced
    download.start((1, 1), 0.0)
    download.on_message(_count(count), 0.1)
    assert (download.count_mismatch == 0) == taken
    assert (count == 0 and taken) == (download.items == [])  # an empty mission completes


def test_a_px4_mission_path_starts_at_seq_0():
    """PX4's seq 0 is the first waypoint, ArduPilot's is home (companion/link/flavour.py)."""
    its = items((300.0, 600.0))
    frame = LocalFrame.from_deg_e7(its[0].x, its[0].y)
    assert mission_path(its, frame, ARDUPILOT.first_seq).seqs == (1, 2)
    assert mission_path(its, frame, PX4.first_seq).seqs == (0, 1, 2)
