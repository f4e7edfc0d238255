"""LW20 MMI (ASCII) protocol codec: requests, ``tag:value`` replies, legacy ``d`` replies,
``$``-streamed lines and servo-scan samples. Pure: bytes in, typed items out, and back.

WHY both directions here: the driver encodes requests and parses replies; the SITL
emulator parses requests and formats replies with these same functions, so the two ends
cannot drift apart (docs/architecture.md: one description of each protocol, two ends).

Wire facts (research/protocols.md §1.3): requests ``<type><channel><param>[,<value>]``
with type ``? # $ %``, case-insensitive, ended by ``\\r`` or ``\\r\\n``; replies are the
lowercase mnemonic, ``:``, comma-separated values, ``\\r\\n``. Distance replies carry the
filter index (``ldf,0:12.34``). The legacy single byte ``d`` is answered by a bare number.
Streamed lines are ``$``-prefixed over serial ([inferred] from the official API). Banner
or other unparseable printable lines are tolerated (returned as ``MmiText``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from companion.errors import ProtocolError

SELECT_SERIAL = b"www\r\n"  # first bytes after power-up: select the serial interface
LEGACY_DISTANCE_REQUEST = b"d"
STREAM_CLEAR = b"$\r\n"
MAX_LINE = 64  # requests are at most 32 chars; replies are short. Longer = garbage.
DISTANCE_TAGS = ("ld", "ldf", "ldl")
SCAN_TAG = "ss"

_REQUEST_RE = re.compile(r"^([?#$%])([1-5])?([A-Za-z]*)(?:,(.*))?$")
_TAG_RE = re.compile(r"^(\$)?(%?[a-z]+)(?:,([0-9]+))?$")
_NUMBER_RE = re.compile(r"^-?[0-9]+(?:\.[0-9]+)?$")


class MmiError(ProtocolError):
    """A line or request is malformed (non-ASCII, bad number, bad field count)."""


@dataclass(frozen=True)
class MmiRequest:
    """One request, e.g. ``?LDF,0`` = ``MmiRequest("?", "LDF", ("0",))``.

    ``slot`` is the stream channel of ``$1LDL,1`` (1..5); ``mnemonic`` is upper-case and
    may be empty (``?`` = product, ``$`` = clear streams).
    """

    kind: str
    mnemonic: str = ""
    args: tuple[str, ...] = ()
    slot: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in "?#$%" or len(self.kind) != 1:
            raise MmiError(f"request type must be one of ? # $ %, got {self.kind!r}")
        if not re.fullmatch(r"[A-Z]*", self.mnemonic):
            raise MmiError(f"mnemonic must be letters, got {self.mnemonic!r}")
        if self.slot is not None and not 1 <= self.slot <= 5:
            raise MmiError(f"stream slot must be 1..5, got {self.slot!r}")
        if any(not re.fullmatch(r"[A-Za-z0-9.+-]+", a) for a in self.args):
            raise MmiError(f"request arguments must be plain tokens, got {self.args!r}")

    def encode(self) -> bytes:
        text = self.kind + ("" if self.slot is None else str(self.slot)) + self.mnemonic
        if self.args:
            text += "," + ",".join(self.args)
        return (text + "\r\n").encode("ascii")


def read(mnemonic: str, *args: object) -> bytes:
    """``?<mnemonic>[,args]``, e.g. ``read("LDF", 0)`` -> ``b"?LDF,0\\r\\n"``."""
    return MmiRequest("?", mnemonic.upper(), tuple(str(a) for a in args)).encode()


def set_value(mnemonic: str, *args: object) -> bytes:
    """``#<mnemonic>,args``, e.g. ``set_value("LM", 4)`` -> ``b"#LM,4\\r\\n"``."""
    return MmiRequest("#", mnemonic.upper(), tuple(str(a) for a in args)).encode()


def stream(slot: int, mnemonic: str, *args: object) -> bytes:
    """``$<slot><mnemonic>[,args]``, e.g. ``stream(1, "LDF", 0)`` -> ``b"$1LDF,0\\r\\n"``."""
    return MmiRequest("$", mnemonic.upper(), tuple(str(a) for a in args), slot).encode()


def _ascii(line: bytes | str) -> str:
    if isinstance(line, bytes):
        try:
            line = line.decode("ascii")
        except UnicodeDecodeError as exc:
            raise MmiError(f"non-ASCII bytes in line {line!r}") from exc
    if any(not 32 <= ord(c) < 127 for c in line.rstrip("\r\n")):
        raise MmiError(f"control characters in line {line!r}")
    return line.strip()


def parse_request(line: bytes | str) -> MmiRequest:
    """Parse one request line (without or with its terminator); case-insensitive."""
    text = _ascii(line)
    m = _REQUEST_RE.match(text)
    if not m:
        raise MmiError(f"not an MMI request: {text!r}")
    kind, slot, mnemonic, args = m.groups()
    return MmiRequest(kind, mnemonic.upper(), tuple(args.split(",")) if args else (),
                      int(slot) if slot else None)


# ------------------------------------------------------------------------- replies


@dataclass(frozen=True)
class MmiReply:
    """A generic ``tag[,index]:v1,v2`` reply (``p:LW20,1.6.4,12``, ``lm:4``, ``lhf:87``)."""

    tag: str
    values: tuple[str, ...]
    index: int | None = None
    streamed: bool = False


@dataclass(frozen=True)
class MmiDistance:
    """A distance in metres as sent (no-return codes included; see ``distance.classify``).

    ``tag`` is ``ld``/``ldf``/``ldl``, or ``legacy`` for the bare ``d`` reply.
    """

    tag: str
    value_m: float
    filter: int | None = None
    streamed: bool = False


@dataclass(frozen=True)
class MmiScanSample:
    """One servo-scan sample ``ss:<angle_deg>,<first_m>,<last_m>``."""

    angle_deg: float
    first_m: float
    last_m: float
    streamed: bool = True


@dataclass(frozen=True)
class MmiText:
    """A printable line that is no reply (the start-up banner, HMI text): tolerated."""

    text: str


MmiItem = MmiReply | MmiDistance | MmiScanSample | MmiText


def _number(text: str, line: str) -> float:
    if not _NUMBER_RE.match(text):
        raise MmiError(f"bad number {text!r} in line {line!r}")
    return float(text)


def parse_line(line: bytes | str) -> MmiItem | None:
    """Parse one reply line; ``None`` for an empty line; ``MmiError`` if malformed."""
    text = _ascii(line)
    if not text:
        return None
    if _NUMBER_RE.match(text):
        return MmiDistance("legacy", float(text))
    tag_part, sep, value_part = text.partition(":")
    m = _TAG_RE.match(tag_part.lower()) if sep else None
    if not m:
        return MmiText(text)
    streamed, tag, index = bool(m.group(1)), m.group(2), m.group(3)
    idx = int(index) if index is not None else None
    values = tuple(v.strip() for v in value_part.split(",")) if value_part.strip() else ()
    if tag in DISTANCE_TAGS:
        if len(values) != 1:
            raise MmiError(f"distance reply needs one value: {text!r}")
        return MmiDistance(tag, _number(values[0], text), idx, streamed)
    if tag == SCAN_TAG and (streamed or len(values) == 3):
        if len(values) != 3:
            raise MmiError(f"scan sample needs angle,first,last: {text!r}")
        a, f, last = (_number(v, text) for v in values)
        return MmiScanSample(a, f, last, streamed)
    return MmiReply(tag, values, idx, streamed)


def format_reply(tag: str, values: tuple[object, ...] = (), index: int | None = None,
                 streamed: bool = False) -> bytes:
    """``[$]tag[,index]:v1,v2\\r\\n``; values are formatted by the caller (str())."""
    head = ("$" if streamed else "") + tag.lower() + ("" if index is None else f",{index}")
    return (head + ":" + ",".join(str(v) for v in values) + "\r\n").encode("ascii")


def format_distance(tag: str, value_m: float, index: int | None = None,
                    streamed: bool = False) -> bytes:
    """A distance reply with the wire's 2-decimal metres, e.g. ``ldf,0:12.34``."""
    return format_reply(tag, (f"{value_m:.2f}",), index, streamed)


def format_legacy(value_m: float) -> bytes:
    """The bare reply to the legacy ``d`` request, e.g. ``78.32\\r\\n``."""
    return f"{value_m:.2f}\r\n".encode("ascii")


def format_scan_sample(angle_deg: float, first_m: float, last_m: float) -> bytes:
    """A streamed servo-scan sample ``$ss:<deg>,<first>,<last>``."""
    return format_reply(SCAN_TAG, (f"{angle_deg:.1f}", f"{first_m:.2f}", f"{last_m:.2f}"),
                        streamed=True)


class MmiStreamParser:
    """Splits a serial byte stream into lines and parses them, never raising.

    A run of non-printable bytes (other than CR/LF) is garbage: it is dropped, the partial
    line it interrupted is dropped with it, and the run counts once in ``malformed``; so
    do malformed lines and over-long lines. Banner text comes out as ``MmiText``.
    """

    def __init__(self) -> None:
        self._line = bytearray()
        self._corrupt = False
        self._in_garbage = False
        self.malformed = 0

    def _end_line(self, out: list[MmiItem]) -> None:
        if self._corrupt:
            self._corrupt = False
        elif self._line:
            try:
                item = parse_line(bytes(self._line))
            except MmiError:
                self.malformed += 1
            else:
                if item is not None:
                    out.append(item)
        self._line.clear()

    def feed(self, data: bytes) -> list[MmiItem]:
        out: list[MmiItem] = []
        for b in data:
            if b in (0x0D, 0x0A):
                self._in_garbage = False
                self._end_line(out)
            elif 0x20 <= b < 0x7F:
                self._in_garbage = False
                if self._corrupt:
                    continue
                self._line.append(b)
                if len(self._line) > MAX_LINE:
                    self.malformed += 1
                    self._corrupt = True
                    self._line.clear()
            elif not self._in_garbage:
                self._in_garbage = True
                self.malformed += 1
                self._line.clear()
        return out
