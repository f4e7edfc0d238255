"""MAVLink routing between the vehicle's channels, as ArduPilot's ``MAVLink_routing`` does it.

WHY: a real ArduPlane relays between its ports, so a ground station on telemetry radio
sees the companion computer's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, compid 191) and the
companion sees the GCS; a message targeted at a component goes only to the port where
that component was heard. ``Router.check_and_forward`` restates
libraries/GCS_MAVLink/MAVLink_routing.cpp ``check_and_forward`` / ``learn_route`` /
``handle_heartbeat`` (no private channels here):

- every message teaches "(sysid, compid) lives on this channel" (not sysid 0, not our own);
- RADIO / RADIO_STATUS / ADSB_VEHICLE are never forwarded; a HEARTBEAT goes to every other
  channel except those where its sender was heard, and is processed locally;
- otherwise by the message's target fields: no target or target system 0 = broadcast
  (forwarded to every other channel with a learned route, processed locally); a target that
  is exactly us is processed locally only; any other target is forwarded to the channels
  where it was heard, and processed locally if it names our system and went nowhere.

Forwarded frames are the sender's own bytes (``_mavlink_resend_uart``): same sysid, compid
and sequence number.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mav

if TYPE_CHECKING:
    from sitl.mavsim.links import Channel

NEVER_FORWARDED = frozenset({mav.MAVLINK_MSG_ID_RADIO, mav.MAVLINK_MSG_ID_RADIO_STATUS,
                             mav.MAVLINK_MSG_ID_ADSB_VEHICLE})
MAX_ROUTES = 64  # ArduPilot's MAVLINK_MAX_ROUTES: later senders are not learned


class Router:
    """The learned (sysid, compid) → channel routes of one vehicle."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.sysid, self.compid = sysid, compid
        self.routes: list[tuple[int, int, str]] = []  # (sysid, compid, channel name)
        self.mavtypes: dict[tuple[int, int], int] = {}
        self.forwarded = 0

    def _learn(self, ch: str, msg: mav.MAVLink_message) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src[0] == 0 or src == (self.sysid, self.compid):
            return
        if (*src, ch) not in self.routes and len(self.routes) < MAX_ROUTES:
            self.routes.append((*src, ch))
        if msg.get_msgId() == mav.MAVLINK_MSG_ID_HEARTBEAT:
            self.mavtypes.setdefault(src, msg.type)

    def _send(self, channels: dict[str, Channel], name: str, msg: mav.MAVLink_message) -> None:
        channels[name].forward(msg.get_msgbuf())
        self.forwarded += 1

    def check_and_forward(self, ch: str, msg: mav.MAVLink_message,
                          channels: dict[str, Channel]) -> bool:
        """Forward ``msg`` (received on ``ch``) as ArduPilot would; True: process it here."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.sysid, self.compid):
            return True  # our own message looped back
        self._learn(ch, msg)
        msgid = msg.get_msgId()
        if msgid in NEVER_FORWARDED:
            return True
        if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            heard = {name for s, c, name in self.routes if (s, c) == src}
            for name in channels:
                if name != ch and name not in heard:
                    self._send(channels, name, msg)
            return True
        tsys = int(getattr(msg, "target_system", -1))
        tcomp = int(getattr(msg, "target_component", -1))
        bcast_sys, bcast_comp = tsys in (0, -1), tcomp in (0, -1)
        match_sys = bcast_sys or tsys == self.sysid
        local = match_sys and (bcast_comp or tcomp == self.compid)
        if local and not bcast_sys and not bcast_comp:
            return True
        sent: set[str] = set()
        for s, c, name in self.routes:
            wanted = bcast_sys or (tsys == s and (bcast_comp or tcomp == c or not match_sys))
            if wanted and name != ch and name not in sent:
                self._send(channels, name, msg)
                sent.add(name)
        return local or (not sent and match_sys)
