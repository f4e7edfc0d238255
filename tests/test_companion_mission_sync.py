"""Mission sync against ArduPilot's MISSION_CURRENT rule (the safety defect of the field trial).

ArduPilot announces ``MISSION_CURRENT.total = num_commands() - 1`` (home excluded,
``GCS_MAVLINK::send_mission_current``); the download's MISSION_COUNT includes home. The
core once compared the two raw numbers and re-downloaded the mission on every poll, each
download resetting the avoidance state. These tests drive ``CompanionCore`` with an
autopilot that answers exactly as ArduPilot does and count what the companion asks for.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import parse_config
from companion.core import CompanionCore
from companion.link.mission import expected_total

AP = (1, 1)
LAT0, LON0 = -353632620, 1491652370  # degE7
CFG = parse_config({"sensors": [{"id": "front", "kind": "laser", "rate_hz": 50.0}]})


def _msg(m: mav.MAVLink_message, src: tuple[int, int] = AP) -> mav.MAVLink_message:
    m._header = mav.MAVLink_header(m.id, srcSystem=src[0], srcComponent=src[1])
    return m


def _items(norths: tuple[float, ...]) -> list[mav.MAVLink_mission_item_int_message]:
    out = []
    for seq, north in enumerate((0.0, *norths)):
        lat = LAT0 + round(north / 111_319.49 * 1e7)
        out.append(_msg(mav.MAVLink_mission_item_int_message(
            0, 0, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT,
            0, 1, 0, 0, 0, 0, lat, LON0, 50.0, mav.MAV_MISSION_TYPE_MISSION)))
    return out


class ArduPilotLike:
    """Answers the download as ArduPilot does and announces total without home."""

    def __init__(self, items: list[mav.MAVLink_mission_item_int_message]) -> None:
        self.items = items
        self.request_lists = 0
        self.seq = 1

    def answer(self, out: list[mav.MAVLink_message]) -> list[mav.MAVLink_message]:
        replies = []
        for m in out:
            kind = m.get_type()
            if kind == "MISSION_REQUEST_LIST":
                self.request_lists += 1
                replies.append(_msg(mav.MAVLink_mission_count_message(
                    255, 0, len(self.items), mav.MAV_MISSION_TYPE_MISSION)))
            elif kind == "MISSION_REQUEST_INT":
                replies.append(self.items[m.seq])
        return replies

    def telemetry(self, t: float) -> list[mav.MAVLink_message]:
        north_m = 12.0 * t
        lat = LAT0 + round(north_m / 111_319.49 * 1e7)
        return [
            _msg(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING,
                                               mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 10, 4, 3)),
            _msg(mav.MAVLink_home_position_message(LAT0, LON0, 0, 0, 0, 0, [1, 0, 0, 0],
                                                   0, 0, 0, 0)),
            _msg(mav.MAVLink_global_position_int_message(int(t * 1000), lat, LON0, 50_000,
                                                         50_000, 1200, 0, 0, 0)),
            _msg(mav.MAVLink_mission_current_message(self.seq, len(self.items) - 1,
                                                     mav.MISSION_STATE_ACTIVE, 1)),
        ]


def _fly(ap: ArduPilotLike, core: CompanionCore, t0: float, t1: float) -> float:
    t = t0
    while t < t1:
        for m in ap.telemetry(t):
            ap.answer(core.on_message(m, t))
        out = core.step(t)
        replies = ap.answer(out)
        while replies:  # the mission protocol's turn-arounds
            nxt = []
            for r in replies:
                nxt += ap.answer(core.on_message(r, t))
            replies = nxt
        t += 0.1
    return t


def test_expected_total_excludes_home():
    assert [expected_total(n) for n in (0, 1, 2, 5)] == [0, 0, 1, 4]


def test_an_ardupilot_total_downloads_the_mission_once():
    ap = ArduPilotLike(_items((300.0, 600.0, 900.0)))
    core = CompanionCore(CFG)
    _fly(ap, core, 0.0, 20.0)
    assert ap.request_lists == 1
    assert core.path is not None and len(core.mission.items) == 4


def test_a_changed_item_count_is_downloaded_again():
    ap = ArduPilotLike(_items((300.0, 600.0)))
    core = CompanionCore(CFG)
    t = _fly(ap, core, 0.0, 5.0)
    ap.items = _items((300.0, 600.0, 900.0))
    _fly(ap, core, t, 10.0)
    assert ap.request_lists == 2 and len(core.mission.items) == 4


def test_a_repeated_identical_download_keeps_the_avoidance_state(monkeypatch):
    import companion.core as core_module

    ap = ArduPilotLike(_items((300.0, 600.0, 900.0)))
    core = CompanionCore(CFG)
    t = _fly(ap, core, 0.0, 5.0)
    path = core.path
    resets = []
    real = core_module.init_avoid_state
    monkeypatch.setattr(core_module, "init_avoid_state",
                        lambda *a: resets.append(1) or real(*a))
    core.mission.items = None  # force a new download of the same mission
    _fly(ap, core, t, 8.0)
    assert ap.request_lists == 2 and core.mission.completed == 2
    assert core.path is path and resets == []
