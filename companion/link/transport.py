"""The companion's MAVLink link: one asyncio transport under pymavlink's parser.

WHY not ``mavutil.mavlink_connection``: pymavlink has no asyncio, so the link it replaced
ran a reader thread in ``recv_match`` while the loop thread sent. pymavlink's ``udpin``
connection (``mavutil.mavudp``, pymavlink 2.4.50) adds every datagram's source address to
a ``set`` in ``recv`` and iterates that set in ``write`` to send to every client; with
``udp_timeout`` 0 (the default) nothing is ever removed. Two threads on one set crashed
the companion (``RuntimeError: Set changed size during iteration``) under 3000 one-byte
datagrams from new source ports, and 1927 junk senders made one send cost 20.7 ms
(issue 12, docs/companion.md "Link"). ``mavserial``/``mavtcp`` print and sleep inside
``reset``/``do_connect`` (blocking retries), and ``mavserial.__init__`` raises when the
port is absent, which killed the companion if the autopilot's port appeared after boot.

So this module owns the bytes itself, on the event loop thread only (no state shared
between threads): asyncio's UDP datagram endpoint, TCP connection or
pyserial-asyncio-fast serial transport, feeding one ``mavlink.MAVLink`` object used as
pymavlink intends it for a custom transport: ``parse_buffer`` on received bytes (robust
parsing, so garbage becomes ``BAD_DATA``) and ``send`` through a ``write(buf)`` file
object (``MAVLink.send`` packs, signs and writes).

- Framing: a UDP datagram holds whole MAVLink packets, so whatever a datagram leaves
  unparsed is a truncated frame, counted and discarded before the next datagram (one
  sender's junk never prefixes another's frame). TCP and serial are streams: a frame may
  be split anywhere.
- Who is answered on ``udpin`` (``PeerTable``): an address enters the table only when a
  frame from it passes CRC (and signing, if on), so junk never does. The autopilot's
  address (the source of the last HEARTBEAT of the locked autopilot) is pinned and, once
  known, the only one sent to; before that, every peer in the table (at most
  ``mavlink.max_peers``, the least recently heard evicted first, counted). A send is one
  ``sendto`` per target: O(1) in the number of junk senders.
- An endpoint that cannot be opened (serial port absent, TCP refused, UDP port taken) or
  that is lost (unplugged, peer closed) is retried every ``retry_s``; each state change
  is logged once and the failures are counted in the health line.
- Signing (``mavlink.signing``): ``companion.link.signing``.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import serial_asyncio_fast
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import MavlinkConfig
from companion.errors import ConfigError
from companion.link.commands import all_finite
from companion.link.signing import SigningState, signed_frame, signing_state

log = logging.getLogger("companion.link")

Address = tuple[str, int]
Deliver = Callable[[mav.MAVLink_message, float], None]

RETRY_S = 1.0
DEFAULT_MAX_PEERS = 8
WRITE_BUFFER_LIMIT = 64 * 1024  # TCP/serial: beyond this much unsent, drop (counted)
_ENDPOINT_FORMS = ("udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT (= udpin), "
                   "tcp:HOST:PORT, or a serial device path /dev/...[,BAUD]")
_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp"}


@dataclass(frozen=True)
class Endpoint:
    """Where the autopilot is: ``kind`` udpin/udpout/tcp (``address``, ``port``) or serial
    (``address`` = device, ``baud``). The strings are pymavlink's (``mavlink_connection``),
    so a MAVProxy/mavlink-router user's habit carries over."""

    kind: str
    address: str
    port: int = 0
    baud: int = 0


def parse_endpoint(text: str, key: str = "mavlink.endpoint") -> Endpoint:
    """Parse ``mavlink.endpoint``; anything else is a ``ConfigError`` naming ``key``."""
    scheme, sep, rest = text.partition(":")
    if sep and scheme in _SCHEMES:
        host, _, port = rest.rpartition(":")
        if host and port.isdigit() and 0 < int(port) < 65536:
            return Endpoint(_SCHEMES[scheme], host, int(port))
    elif text.startswith("/"):
        device, _, baud = text.partition(",")
        if not baud:
            return Endpoint("serial", device, baud=115200)  # pymavlink's default
        if baud.isdigit() and 50 <= int(baud) <= 20_000_000:
            return Endpoint("serial", device, baud=int(baud))
    raise ConfigError(key, text, _ENDPOINT_FORMS)


class PeerTable:
    """The UDP peers the link answers: the autopilot pinned, others bounded (LRU)."""

    def __init__(self, cap: int = DEFAULT_MAX_PEERS) -> None:
        if cap < 1:
            raise ValueError(f"a peer table needs room for one peer, got cap={cap}")
        self.cap = cap
        self.autopilot: Address | None = None
        self.evicted = 0
        self._others: OrderedDict[Address, None] = OrderedDict()

    def heard(self, addr: Address) -> None:
        """A valid frame came from ``addr``: it is now the most recent peer."""
        if addr == self.autopilot:
            return
        if addr in self._others:
            self._others.move_to_end(addr)
            return
        self._others[addr] = None
        if len(self._others) > self.cap:
            self._others.popitem(last=False)
            self.evicted += 1

    def pin(self, addr: Address) -> None:
        """The autopilot speaks from ``addr`` (a reboot may move it: re-pinned)."""
        if addr != self.autopilot:
            self._others.pop(addr, None)
            self.autopilot = addr

    def targets(self) -> tuple[Address, ...]:
        """Whom a message goes to: the autopilot once known, else every known peer."""
        return (self.autopilot,) if self.autopilot is not None else tuple(self._others)

    def size(self) -> int:
        return len(self._others) + (self.autopilot is not None)


def autopilot_heartbeat_rule(sysid: int) -> Callable[[mav.MAVLink_message], bool]:
    """The default "is this the autopilot" test: a HEARTBEAT of the vehicle's sysid from a
    real autopilot (``autopilot`` ≠ MAV_AUTOPILOT_INVALID); the app passes the core's
    locked target instead."""
    def rule(msg: mav.MAVLink_message) -> bool:
        return (msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == sysid
                and msg.autopilot != mav.MAV_AUTOPILOT_INVALID)
    return rule


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.link.received(data, (addr[0], addr[1]))

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable on udpout
        self.link.send_errors += 1

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._lost(exc)


class _Stream(asyncio.Protocol):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def data_received(self, data: bytes) -> None:
        self.link.received(data, None)

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._lost(exc)


class MavlinkLink:
    """The autopilot link: ``start(loop, deliver)``, ``send(msg)``, ``health()``, ``close()``.

    Everything runs on the loop thread: ``deliver(msg, t)`` is called from the transport's
    receive callback with the monotonic arrival time; ``send`` writes at once.
    """

    def __init__(self, endpoint: str | Endpoint, source_system: int, source_component: int,
                 *, max_peers: int = DEFAULT_MAX_PEERS, signing: SigningState | None = None,
                 is_autopilot: Callable[[mav.MAVLink_message], bool] | None = None,
                 retry_s: float = RETRY_S) -> None:
        self.endpoint = parse_endpoint(endpoint) if isinstance(endpoint, str) else endpoint
        self.mav = mav.MAVLink(self, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.signing = signing
        if signing is not None:
            signing.install(self.mav)
        self.peers = PeerTable(max_peers)
        self.is_autopilot = is_autopilot or autopilot_heartbeat_rule(source_system)
        self.retry_s = retry_s
        self.state = "closed"
        self.frames_received = 0
        self.bad_frames = 0  # CRC errors, garbage, truncated frames
        self.unknown_frames = 0  # a message id outside the dialect (its CRC cannot be checked)
        self.unsigned_rejected = 0
        self.bad_signature = 0
        self.sent = 0
        self.blocked = 0  # outgoing messages with a non-finite field (never sent)
        self.unsent = 0  # the link was not open, or nobody to send to yet
        self.send_errors = 0
        self.handler_errors = 0  # exceptions raised by deliver(), counted, not fatal
        self.open_failures = 0
        self.reconnects = 0
        self._opened = 0
        self._logged_errors: set[type] = set()
        self._transport: asyncio.BaseTransport | None = None
        self._lost_future: asyncio.Future[None] | None = None
        self._task: asyncio.Task[None] | None = None
        self.deliver: Deliver = lambda msg, t: None  # set by start()

    @classmethod
    def from_config(cls, mc: MavlinkConfig,
                    is_autopilot: Callable[[mav.MAVLink_message], bool] | None = None
                    ) -> MavlinkLink:
        """The link of ``mavlink.*``; a bad endpoint or key file fails here, naming the key."""
        return cls(mc.endpoint, mc.source_system, mc.source_component,
                   max_peers=mc.max_peers, signing=signing_state(mc.signing),
                   is_autopilot=is_autopilot)

    # ------------------------------------------------------------------ lifecycle

    def start(self, loop: asyncio.AbstractEventLoop, deliver: Deliver) -> None:
        self.deliver = deliver
        self._task = loop.create_task(self._keep_open(loop), name="mavlink-link")

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self.state = "closed"

    def _set_state(self, state: str, why: str) -> None:
        if state != self.state:
            (log.info if state == "open" else log.warning)(
                "MAVLink %s %s: %s", self._describe(), state, why)
            self.state = state

    def _describe(self) -> str:
        ep = self.endpoint
        return f"{ep.address},{ep.baud}" if ep.kind == "serial" else \
            f"{ep.kind}:{ep.address}:{ep.port}"

    async def _keep_open(self, loop: asyncio.AbstractEventLoop) -> None:
        while True:
            try:
                self._transport = await self._open(loop)
            except OSError as exc:  # incl. serial.SerialException: absent, refused, busy
                self.open_failures += 1
                self._set_state("waiting", f"{exc}; retrying every {self.retry_s:g} s")
                await asyncio.sleep(self.retry_s)
                continue
            self._opened += 1
            self.reconnects = self._opened - 1
            self._set_state("open", "transport up")
            self._lost_future = loop.create_future()
            await self._lost_future
            self._transport = None
            self._set_state("waiting", "transport lost; re-opening")
            await asyncio.sleep(self.retry_s)

    async def _open(self, loop: asyncio.AbstractEventLoop) -> asyncio.BaseTransport:
        ep = self.endpoint
        tr: asyncio.BaseTransport
        if ep.kind == "udpin":
            tr, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self), local_addr=(ep.address, ep.port))
        elif ep.kind == "udpout":
            tr, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self), remote_addr=(ep.address, ep.port))
        elif ep.kind == "tcp":
            tr, _ = await loop.create_connection(lambda: _Stream(self), ep.address, ep.port)
        else:
            tr, _ = await serial_asyncio_fast.create_serial_connection(
                loop, lambda: _Stream(self), ep.address, baudrate=ep.baud)
        return tr

    def _lost(self, exc: Exception | None) -> None:
        if self._lost_future is not None and not self._lost_future.done():
            self._lost_future.set_result(None)

    # ------------------------------------------------------------------ receive

    def received(self, data: bytes, addr: Address | None) -> None:
        """Bytes from the transport (``addr``: the UDP source; None on a stream). Also the
        entry of ``benchmarks/fuzz_mavlink.py``, which feeds frames without a socket."""
        t = time.monotonic()
        for msg in self.mav.parse_buffer(data) or []:
            self._frame(msg, addr, t)
        if addr is not None and self.mav.buf_len() > 0:
            self.bad_frames += 1  # a datagram ends inside a frame: truncated
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = mav.HEADER_LEN_V1 + 2

    def _frame(self, msg: mav.MAVLink_message, addr: Address | None, t: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            if msg.reason == "Invalid signature":
                if signed_frame(msg.data):
                    self.bad_signature += 1
                else:
                    self.unsigned_rejected += 1
            else:
                self.bad_frames += 1
            return
        if kind.startswith("UNKNOWN_"):
            self.unknown_frames += 1
            return
        self.frames_received += 1
        if addr is not None:
            self.peers.heard(addr)
        try:
            self.deliver(msg, t)
            if addr is not None and self.is_autopilot(msg):
                self.peers.pin(addr)
        except Exception as exc:  # a handler bug must not stop the link
            self.handler_errors += 1
            if type(exc) not in self._logged_errors:  # one traceback per kind, then counted
                self._logged_errors.add(type(exc))
                log.exception("handling %s failed (further %s counted in handler_errors)",
                              kind, type(exc).__name__)

    # ------------------------------------------------------------------ send

    def send(self, msg: mav.MAVLink_message) -> None:
        """Encode and write ``msg`` at once; a non-finite field is never sent (counted)."""
        if not all_finite(msg):
            self.blocked += 1
            log.error("refused to send %s with a non-finite field", msg.get_type())
            return
        tr = self._transport
        if tr is None or tr.is_closing() or (self.endpoint.kind == "udpin"
                                             and not self.peers.targets()):
            self.unsent += 1
            return
        if (self.endpoint.kind in ("tcp", "serial")
                and tr.get_write_buffer_size() > WRITE_BUFFER_LIMIT):  # type: ignore[attr-defined]
            self.unsent += 1  # the peer does not read: drop rather than grow without bound
            return
        try:
            self.mav.send(msg)
            self.sent += 1
        except (OSError, ValueError) as exc:
            self.send_errors += 1
            log.warning("MAVLink send failed: %s", exc)

    def write(self, buf: bytes) -> None:
        """The ``file`` of ``mavlink.MAVLink``: its ``send`` packs and calls this."""
        tr = self._transport
        if self.endpoint.kind == "udpin":
            for addr in self.peers.targets():
                tr.sendto(buf, addr)  # type: ignore[union-attr]
        elif self.endpoint.kind == "udpout":
            tr.sendto(buf)  # type: ignore[union-attr]
        else:
            tr.write(buf)  # type: ignore[union-attr]

    # ------------------------------------------------------------------ health

    def health(self) -> dict[str, Any]:
        """The link's counters for the health line (docs/companion.md "Link")."""
        out: dict[str, Any] = {
            "state": self.state, "frames_received": self.frames_received,
            "bad_frames": self.bad_frames, "unknown_frames": self.unknown_frames,
            "sent": self.sent, "blocked": self.blocked, "unsent": self.unsent,
            "send_errors": self.send_errors, "handler_errors": self.handler_errors,
            "open_failures": self.open_failures, "reconnects": self.reconnects,
        }
        if self.endpoint.kind == "udpin":
            out |= {"peers": self.peers.size(), "peers_evicted": self.peers.evicted}
        if self.signing is not None:
            out |= {"signing": True, "unsigned_rejected": self.unsigned_rejected,
                    "bad_signature": self.bad_signature}
        return out

