"""LW20 LWNX binary protocol codec: packets, CRC, the resyncing stream parser, cmd 44.

Packet (research/protocols.md §1.4, little-endian)::

    0xAA | flags u16 (bits 15..6 payload length incl. the ID byte, bit 0 = write)
         | cmd id | data (length-1 bytes) | CRC-16/XMODEM u16 over 0xAA..last data byte

WHY the parser validates length and CRC before it believes a 0xAA: 0xAA is a common byte
inside data and garbage, so a start byte alone proves nothing; a failed candidate costs
one byte and the scan resumes right after it, so no real packet behind garbage is lost.
A candidate still waiting for the bytes its length claims may be a false start too, so it
does not hold back a complete, valid packet that starts behind it (see ``feed``).
Pure: the driver and the SITL emulator both use these functions.
"""

from __future__ import annotations

import binascii
import functools
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from companion.errors import ProtocolError

START = 0xAA
MAX_PAYLOAD = 1023  # 10-bit length field

CMD_PRODUCT = 0
CMD_HARDWARE = 1
CMD_FIRMWARE = 2
CMD_SERIAL = 3
CMD_TEXT = 7
CMD_TOKEN = 10
CMD_DISTANCE_MASK = 27
CMD_COMM_MODE = 28
CMD_STREAM = 30
CMD_DISTANCE_DATA = 44
CMD_MODE = 93

STREAM_OFF = 0
STREAM_DISTANCE = 5  # cmd 44 at the measurement rate

# cmd 27 bit order = field order in cmd 44 (int16 each; cm, strengths in %)
FIELD_NAMES: tuple[str, ...] = (
    "first_raw", "first_closest", "first_median", "first_furthest", "first_strength",
    "last_raw", "last_closest", "last_median", "last_furthest", "last_strength",
    "noise",
)
STRENGTH_FIELDS = frozenset({"first_strength", "last_strength", "noise"})


class LwnxError(ProtocolError):
    """A packet or payload is malformed (bad length, bad CRC, wrong field count)."""


def crc16(data: bytes) -> int:
    """CRC-16/XMODEM (poly 0x1021, init 0, no reflection, no final XOR)."""
    return binascii.crc_hqx(bytes(data), 0)


@dataclass(frozen=True)
class Packet:
    cmd: int
    data: bytes = b""
    write: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.cmd <= 255:
            raise LwnxError(f"command id must be 0..255, got {self.cmd!r}")
        if len(self.data) + 1 > MAX_PAYLOAD:
            raise LwnxError(f"payload of {len(self.data) + 1} bytes exceeds {MAX_PAYLOAD}")

    def encode(self) -> bytes:
        flags = ((len(self.data) + 1) << 6) | int(self.write)
        body = bytes([START]) + struct.pack("<HB", flags, self.cmd) + bytes(self.data)
        return body + struct.pack("<H", crc16(body))


def read_request(cmd: int) -> bytes:
    return Packet(cmd).encode()


def write_request(cmd: int, data: bytes) -> bytes:
    return Packet(cmd, data, write=True).encode()


def decode_at_start(buf: bytes | bytearray, max_payload: int = MAX_PAYLOAD
                    ) -> tuple[Packet | None, int]:
    """Decode the packet that starts at ``buf[0]``.

    Returns ``(packet, bytes_used)``, or ``(None, 0)`` if more bytes are needed; raises
    ``LwnxError`` if ``buf[0]`` cannot start a valid packet.
    """
    if not buf:
        return None, 0
    if buf[0] != START:
        raise LwnxError(f"start byte 0x{buf[0]:02X} is not 0xAA")
    if len(buf) < 3:
        return None, 0
    flags = buf[1] | (buf[2] << 8)
    length = flags >> 6
    if not 1 <= length <= max_payload:
        raise LwnxError(f"payload length {length} outside 1..{max_payload}")
    total = 3 + length + 2
    if len(buf) < total:
        return None, 0
    body = bytes(buf[: 3 + length])
    crc = buf[total - 2] | (buf[total - 1] << 8)
    if crc != crc16(body):
        raise LwnxError(f"CRC 0x{crc:04X} != 0x{crc16(body):04X}")
    return Packet(body[3], body[4:], bool(flags & 1)), total


def decode_packet(frame: bytes, max_payload: int = MAX_PAYLOAD) -> Packet:
    """Decode exactly one complete packet."""
    pkt, used = decode_at_start(frame, max_payload)
    if pkt is None or used != len(frame):
        raise LwnxError(f"frame of {len(frame)} bytes is not exactly one packet")
    return pkt


class LwnxStreamParser:
    """Incremental parser: feed bytes, get valid packets; garbage is skipped and counted.

    ``malformed`` counts garbage runs (consecutive discarded bytes between good packets),
    ``discarded_bytes`` the bytes. ``max_payload`` bounds how long a false start can
    delay the stream (a driver expecting short packets passes a small value).
    """

    def __init__(self, max_payload: int = MAX_PAYLOAD) -> None:
        self.max_payload = max_payload
        self._buf = bytearray()
        self._in_garbage = False
        self.malformed = 0
        self.discarded_bytes = 0

    def _discard(self, n: int) -> None:
        if n <= 0:
            return
        del self._buf[:n]
        self.discarded_bytes += n
        if not self._in_garbage:
            self._in_garbage = True
            self.malformed += 1

    def _complete_packet_behind_head(self) -> int | None:
        """Offset of the first later 0xAA that starts a complete, CRC-valid packet.

        WHY: the head candidate is waiting for the bytes its length claims. If it is a
        false start (e.g. the last 0xAA of a garbage run, whose "length" is a real packet's
        bytes), waiting would hold a complete packet behind it until up to
        ``max_payload`` more bytes arrive, forever if the sender then goes quiet (a reply
        to a request). Both can only be true at once if the head is a real packet whose
        data embeds a whole valid packet, CRC included; then the embedded one wins.
        """
        j = self._buf.find(START, 1)
        while j > 0:
            try:
                pkt, _ = decode_at_start(self._buf[j:], self.max_payload)
            except LwnxError:
                pkt = None
            if pkt is not None:
                return j
            j = self._buf.find(START, j + 1)
        return None

    def feed(self, data: bytes) -> list[Packet]:
        self._buf += data
        out: list[Packet] = []
        while self._buf:
            i = self._buf.find(START)
            if i < 0:
                self._discard(len(self._buf))
                break
            self._discard(i)
            try:
                pkt, used = decode_at_start(self._buf, self.max_payload)
            except LwnxError:
                self._discard(1)
                continue
            if pkt is None:
                behind = self._complete_packet_behind_head()
                if behind is None:
                    break
                self._discard(behind)
                continue
            del self._buf[:used]
            self._in_garbage = False
            out.append(pkt)
        return out


# ------------------------------------------------------------------------ payloads


def u8(v: int) -> bytes:
    return struct.pack("<B", v)


def u32(v: int) -> bytes:
    return struct.pack("<I", v)


def unpack_uint(data: bytes) -> int:
    """A u8/u16/u32 payload (LE) by its length."""
    fmt = {1: "<B", 2: "<H", 4: "<I"}.get(len(data))
    if fmt is None:
        raise LwnxError(f"integer payload of {len(data)} bytes")
    return int(struct.unpack(fmt, data)[0])


def encode_product_name(name: str) -> bytes:
    raw = name.encode("ascii")
    if len(raw) > 15:
        raise LwnxError(f"product name {name!r} longer than 15 bytes")
    return raw.ljust(16, b"\x00")


def decode_product_name(data: bytes) -> str:
    """cmd 0 reply: a 16-byte NUL-terminated string."""
    if len(data) != 16:
        raise LwnxError(f"product name payload must be 16 bytes, got {len(data)}")
    raw = data.split(b"\x00", 1)[0]
    try:
        return raw.decode("ascii")
    except UnicodeDecodeError as exc:
        raise LwnxError(f"product name {raw!r} is not ASCII") from exc


def mask_of(names: Iterable[str]) -> int:
    """The cmd 27 bitmask enabling the named cmd 44 fields."""
    mask = 0
    for n in names:
        if n not in FIELD_NAMES:
            raise LwnxError(f"unknown distance field {n!r}; known: {', '.join(FIELD_NAMES)}")
        mask |= 1 << FIELD_NAMES.index(n)
    return mask


def fields_of(mask: int) -> tuple[str, ...]:
    if not 0 <= mask < (1 << len(FIELD_NAMES)):
        raise LwnxError(f"distance mask 0x{mask:X} has bits beyond {len(FIELD_NAMES)}")
    return tuple(n for i, n in enumerate(FIELD_NAMES) if mask >> i & 1)


def encode_distance_data(values: Mapping[str, int], mask: int) -> bytes:
    """cmd 44 payload: the mask's fields in bit order, int16 LE (cm or %)."""
    try:
        return b"".join(struct.pack("<h", values[n]) for n in fields_of(mask))
    except (KeyError, struct.error) as exc:
        raise LwnxError(f"cannot encode distance data {dict(values)!r}: {exc}") from exc


@functools.lru_cache(maxsize=64)
def _distance_layout(mask: int) -> tuple[tuple[str, ...], struct.Struct]:
    """The field names of ``mask`` and their int16 LE layout, built once per mask
    (cmd 44 is decoded ~400 times a second per laser)."""
    names = fields_of(mask)
    return names, struct.Struct(f"<{len(names)}h")


def decode_distance_data(data: bytes, mask: int) -> dict[str, int]:
    """Inverse of ``encode_distance_data``; the length must match the mask."""
    names, layout = _distance_layout(mask)
    if len(data) != layout.size:
        raise LwnxError(f"cmd 44 payload of {len(data)} bytes, mask 0x{mask:X} needs "
                        f"{layout.size}")
    return dict(zip(names, layout.unpack(data), strict=True))
