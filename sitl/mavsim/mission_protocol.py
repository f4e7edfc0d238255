"""The MAVLink mission micro-protocol, vehicle side, as ArduPilot answers it.

Upload: MISSION_COUNT → MISSION_REQUEST_INT(0..n-1) ↔ MISSION_ITEM_INT → MISSION_ACK;
the new mission replaces the old one only when complete (a failed upload leaves the old
plan flying). A request is re-sent after ``RESEND_S`` without an answer and the upload is
cancelled after ``TIMEOUT_S`` (ArduPilot's 8 s). Download: MISSION_REQUEST_LIST →
MISSION_COUNT, then MISSION_REQUEST_INT/MISSION_REQUEST → MISSION_ITEM_INT/MISSION_ITEM.
Item 0 is home (ArduPilot's convention; MAVSDK relies on it). Clear: MISSION_CLEAR_ALL.

PX4 (``seq_offset`` 1, sitl/mavsim/flavour.py) has no home item: wire seq k is the
vehicle's item k + 1, the count leaves home out, and an upload is stored after home.

Only plain missions are stored. Fence and rally lists are empty: a download gets
MISSION_COUNT 0, an upload gets MISSION_ACK ``MAV_MISSION_UNSUPPORTED``; MISSION_TYPE_ALL
on clear is accepted (it clears the mission).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.mavsim.missions import MissionItem, deg_e7, home_item

if TYPE_CHECKING:
    from sitl.mavsim.links import Channel
    from sitl.mavsim.plane import PlaneVehicle
    from sitl.mavsim.telemetry import TelemetryEncoder

RESEND_S = 1.0
TIMEOUT_S = 8.0
MISSION = mav.MAV_MISSION_TYPE_MISSION
MAX_ITEMS = 700  # ArduPilot's typical storage limit on a small board


@dataclass
class _Upload:
    count: int
    items: list[MissionItem]
    requested_at: float  # when the item we wait for was first asked for
    sent_at: float  # when that request was last (re-)sent
    sysid: int
    compid: int


def _mission_type(msg: mav.MAVLink_message) -> int:
    return int(getattr(msg, "mission_type", MISSION))


def _to_item(msg: mav.MAVLink_message) -> MissionItem:
    if msg.get_type() == "MISSION_ITEM":  # legacy float lat/lon
        x, y = deg_e7(msg.x), deg_e7(msg.y)
    else:
        x, y = int(msg.x), int(msg.y)
    return MissionItem(command=msg.command, frame=msg.frame, param1=msg.param1,
                       param2=msg.param2, param3=msg.param3, param4=msg.param4, x=x, y=y,
                       z=msg.z, autocontinue=msg.autocontinue)


class MissionServer:
    """Answers the mission protocol on any number of channels (one transfer per channel)."""

    def __init__(self, vehicle: PlaneVehicle, telemetry: TelemetryEncoder,
                 seq_offset: int = 0) -> None:
        self.vehicle = vehicle
        self.telemetry = telemetry
        self.offset = seq_offset  # 1: PX4, no home item on the wire
        self._uploads: dict[str, _Upload] = {}

    def handle(self, ch: Channel, msg: mav.MAVLink_message, t: float) -> bool:
        """Process ``msg`` if it belongs to the mission protocol; True if it did."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            self._start_upload(ch, msg, t, src)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._item(ch, msg, t, src)
        elif kind == "MISSION_REQUEST_LIST":
            n = len(self._download()) if _mission_type(msg) == MISSION else 0
            ch.send(mav.MAVLink_mission_count_message(*src, n, _mission_type(msg)))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._send_item(ch, msg, src)
        elif kind == "MISSION_CLEAR_ALL":
            mtype = _mission_type(msg)
            if mtype in (MISSION, mav.MAV_MISSION_TYPE_ALL):
                self._uploads.pop(ch.name, None)
                self.vehicle.set_mission(self.vehicle.mission[:1])
            ch.send(mav.MAVLink_mission_ack_message(*src, mav.MAV_MISSION_ACCEPTED, mtype))
        elif kind == "MISSION_SET_CURRENT":
            if self.vehicle.set_current(msg.seq + self.offset):
                ch.send(self.telemetry.mission_current())
            else:
                self.vehicle.say(mav.MAV_SEVERITY_WARNING, f"Mission seq {msg.seq} invalid")
        elif kind == "MISSION_ACK":
            pass  # the client's end-of-download acknowledgement: nothing to do
        else:
            return False
        return True

    def _start_upload(self, ch: Channel, msg: mav.MAVLink_message, t: float,
                      src: tuple[int, int]) -> None:
        mtype = _mission_type(msg)
        if mtype != MISSION:
            ch.send(mav.MAVLink_mission_ack_message(*src, mav.MAV_MISSION_UNSUPPORTED, mtype))
            return
        if msg.count == 0:
            self.vehicle.set_mission(self.vehicle.mission[:1])
            ch.send(mav.MAVLink_mission_ack_message(*src, mav.MAV_MISSION_ACCEPTED, mtype))
            return
        if msg.count > MAX_ITEMS:
            ch.send(mav.MAVLink_mission_ack_message(*src, mav.MAV_MISSION_NO_SPACE, mtype))
            return
        self._uploads[ch.name] = _Upload(msg.count, [], t, t, *src)
        ch.send(mav.MAVLink_mission_request_int_message(*src, 0, MISSION))

    def _item(self, ch: Channel, msg: mav.MAVLink_message, t: float,
              src: tuple[int, int]) -> None:
        up = self._uploads.get(ch.name)
        if up is None or _mission_type(msg) != MISSION:
            return  # stray item (e.g. a re-sent duplicate after completion): ArduPilot ignores
        if msg.seq != len(up.items):
            # out of order: ask again for the one we need
            ch.send(mav.MAVLink_mission_request_int_message(*src, len(up.items), MISSION))
            return
        up.items.append(_to_item(msg))
        if len(up.items) < up.count:
            up.requested_at = up.sent_at = t
            ch.send(mav.MAVLink_mission_request_int_message(*src, len(up.items), MISSION))
            return
        del self._uploads[ch.name]
        if self.offset:  # PX4 sends no home: the vehicle keeps its own as item 0
            h = self.vehicle.home
            up.items.insert(0, home_item(h.lat_deg, h.lon_deg, h.alt_amsl_m))
        self.vehicle.set_mission(up.items)
        ch.send(mav.MAVLink_mission_ack_message(*src, mav.MAV_MISSION_ACCEPTED, MISSION))

    def _send_item(self, ch: Channel, msg: mav.MAVLink_message, src: tuple[int, int]) -> None:
        mtype = _mission_type(msg)
        items = self._download()
        if mtype != MISSION or not 0 <= msg.seq < len(items):
            ch.send(mav.MAVLink_mission_ack_message(*src, mav.MAV_MISSION_INVALID_SEQUENCE,
                                                    mtype))
            return
        it = items[msg.seq]
        current = 1 if msg.seq + self.offset == self.vehicle.current_seq else 0
        if msg.get_type() == "MISSION_REQUEST":
            ch.send(mav.MAVLink_mission_item_message(
                *src, msg.seq, it.frame, it.command, current, it.autocontinue, it.param1,
                it.param2, it.param3, it.param4, it.lat_deg, it.lon_deg, it.z, MISSION))
        else:
            ch.send(mav.MAVLink_mission_item_int_message(
                *src, msg.seq, it.frame, it.command, current, it.autocontinue, it.param1,
                it.param2, it.param3, it.param4, it.x, it.y, it.z, MISSION))

    def _download(self) -> list[MissionItem]:
        """The items as the wire numbers them (PX4: without home)."""
        return self.vehicle.mission_for_download()[self.offset:]

    def poll(self, channels: dict[str, Channel], t: float) -> None:
        """Re-send stalled requests; cancel uploads that stay silent for ``TIMEOUT_S``."""
        for name, up in list(self._uploads.items()):
            ch = channels[name]
            src = (up.sysid, up.compid)
            if t - up.requested_at >= TIMEOUT_S:
                del self._uploads[name]
                ch.send(mav.MAVLink_mission_ack_message(
                    *src, mav.MAV_MISSION_OPERATION_CANCELLED, MISSION))
            elif t - up.sent_at >= RESEND_S:
                up.sent_at = t
                ch.send(mav.MAVLink_mission_request_int_message(*src, len(up.items), MISSION))
