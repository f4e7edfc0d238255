"""The client side of the MAVLink mission download (MISSION_REQUEST_LIST ... MISSION_ACK).

pymavlink encodes the messages but has no protocol client (``mavwp`` only stores items),
so this small state machine does it: request the list, then each item as
MISSION_REQUEST_INT in order, then acknowledge. A request that is not answered within
``timeout_s`` is re-sent; after ``retries`` silent re-sends the download starts over.
A MISSION_COUNT that disagrees with the count the autopilot announces in
MISSION_CURRENT.total (``announced``, set by the caller) is not the autopilot's answer:
counted in ``count_mismatch`` and ignored, the download waits for the right one (a
spoofed count of 0 on every request cannot replace the mission by an empty one).
Time is an argument and the outgoing messages are returned, so it runs unchanged on a
socket, on the SITL's in-memory link, or in a unit test.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

MISSION = mav.MAV_MISSION_TYPE_MISSION


def expected_total(count: int) -> int:
    """The MISSION_CURRENT.total an autopilot announces for a download of ``count`` items.

    MAVLink's definition of the field excludes home when the autopilot stores it as item
    0, and ArduPilot does (``GCS_MAVLINK::send_mission_current``: ``num_commands() - 1``).
    So a downloaded mission of N items (home included) is announced as N - 1. PX4's
    differs (no home item): companion/link/flavour.py.
    """
    return max(count - 1, 0)


def mission_item_key(item: mav.MAVLink_mission_item_int_message) -> tuple[object, ...]:
    """What makes two mission items the same item: command, frame and every parameter.

    The float parameters are compared by their wire bytes, so a NaN parameter (ArduPilot
    sends NaN for "unchanged" yaw) equals itself.
    """
    floats = struct.pack("<5f", item.param1, item.param2, item.param3, item.param4, item.z)
    return (int(item.seq), int(item.command), int(item.frame), int(item.x), int(item.y),
            floats)


class MissionDownload:
    """One download at a time; ``items`` holds the last complete mission (or None)."""

    def __init__(self, timeout_s: float = 1.0, retries: int = 5,
                 total: Callable[[int], int] = expected_total) -> None:
        self.timeout_s = timeout_s
        self.total = total  # the autopilot's MISSION_CURRENT.total of N items (flavour)
        self.retries = retries
        self.items: list[mav.MAVLink_mission_item_int_message] | None = None
        self.completed = 0  # downloads finished (the caller rebuilds its path on a change)
        self.restarts = 0
        self.count_mismatch = 0
        self.announced: int | None = None  # MISSION_CURRENT.total (home excluded), if known
        self._target: tuple[int, int] = (1, 1)
        self._count: int | None = None
        self._got: list[mav.MAVLink_mission_item_int_message] = []
        self._active = False
        self._sent_t = 0.0
        self._tries = 0

    @property
    def active(self) -> bool:
        return self._active

    def start(self, target: tuple[int, int], t: float) -> list[mav.MAVLink_message]:
        self._target = target
        self._active, self._count, self._got, self._tries = True, None, [], 0
        return [self._request(t)]

    def _request(self, t: float) -> mav.MAVLink_message:
        self._sent_t = t
        sysid, compid = self._target
        if self._count is None:
            return mav.MAVLink_mission_request_list_message(sysid, compid, MISSION)
        return mav.MAVLink_mission_request_int_message(sysid, compid, len(self._got), MISSION)

    def on_message(self, msg: mav.MAVLink_message, t: float) -> list[mav.MAVLink_message]:
        if not self._active or getattr(msg, "mission_type", MISSION) != MISSION:
            return []
        kind = msg.get_type()
        if kind == "MISSION_COUNT" and self._count is None:
            if self.announced is not None and self.total(int(msg.count)) != self.announced:
                self.count_mismatch += 1
                return []
            self._count, self._tries = int(msg.count), 0
        elif (kind == "MISSION_ITEM_INT" and self._count is not None
              and msg.seq == len(self._got)):
            self._got.append(msg)
            self._tries = 0
        else:
            return []
        if len(self._got) < self._count:
            return [self._request(t)]
        self._active = False
        self.items = self._got
        self.completed += 1
        sysid, compid = self._target
        return [mav.MAVLink_mission_ack_message(sysid, compid, mav.MAV_MISSION_ACCEPTED,
                                                MISSION)]

    def poll(self, t: float) -> list[mav.MAVLink_message]:
        """Re-send a stalled request; restart after too many."""
        if not self._active or t - self._sent_t < self.timeout_s:
            return []
        self._tries += 1
        if self._tries > self.retries:
            self.restarts += 1
            return self.start(self._target, t)
        return [self._request(t)]
