"""MAVLink 2 signing of the emulated ArduPlane, as libraries/GCS_MAVLink/GCS_Signing.cpp does it.

pymavlink's own signing (each channel's ``MAVLink.signing``, the fields mavutil's
``setup_signing`` sets) signs and checks the frames; this module only decides what
ArduPilot decides (docs/mavlink_sitl.md "Signing"):

- ``load_signing_key``: one key for every channel; each signs all it sends with link id =
  its channel number, and the timestamp is the stored one plus one minute (so a replay of
  frames from before a reboot is refused). A key of 32 zero bytes with timestamp 0 turns
  signing off. The replay table (``signing_streams``) is one, shared by all channels.
- ``accept_unsigned_callback``: once signing is on, a frame that is unsigned or fails its
  signature is dropped (counted by the channel), except RADIO_STATUS and RADIO (the
  telemetry radio's own, unsigned, frames) and anything on channel 0, "assumed to be
  secure" (USB). The emulator has no USB port: a channel is secure only if attached with
  ``secure=True``.
- ``handle_setup_signing``: SETUP_SIGNING stores the key and loads it on every channel,
  refused while armed ("ERROR: Won't setup signing when armed"). There is no channel check
  of its own: before signing is on any channel may set a key; after, an unsigned
  SETUP_SIGNING is dropped by the rule above unless it came over the secure channel.
- ``update_signing_timestamp``: at GPS lock the timestamp is raised to GPS time. ArduPilot
  SITL's GPS time is the wall clock, so a key given at start (``SitlConfig.signing_key``,
  as if stored by an earlier SETUP_SIGNING) starts at the wall clock's signing timestamp;
  pymavlink then moves it up to any newer valid timestamp received, as the C library does.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.link.signing import KEY_LEN, signing_timestamp

if TYPE_CHECKING:
    from sitl.mavsim.links import Channel

ACCEPTED_UNSIGNED = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_RADIO})
ONE_MINUTE = 60 * 100 * 1000  # in signing timestamp units (10 µs)
ARMED_REFUSAL = "ERROR: Won't setup signing when armed"


class VehicleSigning:
    """The vehicle's signing key and the rules it applies to its channels."""

    def __init__(self, key: bytes | None = None) -> None:
        self.key: bytes | None = None
        self.timestamp = 0
        self.streams: dict[tuple[int, int, int], int] = {}  # shared by every channel
        if key is not None:
            now = signing_timestamp(time.time())
            self.set_key(key, now, now)

    @property
    def on(self) -> bool:
        return self.key is not None

    def set_key(self, key: bytes, stored_timestamp: int, timestamp: int) -> None:
        """Signing with ``key`` from ``timestamp`` on; all-zero key and stored timestamp: off."""
        if len(key) != KEY_LEN:
            raise ValueError(f"a signing key is {KEY_LEN} bytes, got {len(key)}")
        if stored_timestamp == 0 and not any(key):
            self.key = None
        else:
            self.key, self.timestamp = bytes(key), timestamp

    def apply(self, channel: Channel, link_id: int) -> None:
        """Put the current key (or none) into ``channel``'s parser and packer."""
        s = channel.mav.signing
        s.secret_key = self.key
        s.sign_outgoing = self.key is not None
        s.link_id = link_id
        s.timestamp = self.timestamp
        s.stream_timestamps = self.streams
        secure = channel.secure
        s.allow_unsigned_callback = (
            None if self.key is None else lambda _mav, msgid: secure or msgid in ACCEPTED_UNSIGNED)

    def setup_signing(self, msg: mav.MAVLink_message, armed: bool,
                      channels: list[Channel]) -> str | None:
        """SETUP_SIGNING: load its key on every channel; the refusal text if not taken."""
        if armed:
            return ARMED_REFUSAL
        stored = int(msg.initial_timestamp)
        self.set_key(bytes(msg.secret_key), stored, stored + ONE_MINUTE)
        for link_id, ch in enumerate(channels):
            self.apply(ch, link_id)
        return None
