"""Ainstein T-79 "ZOI" CAN codec (docs/protocols.md §4.1), pure: frames in, values out.

Classic CAN, 11-bit ids, from AinsteinAI/ainstein_radar's ``radar_interface_t79``:

- host -> radar on ``0x100`` (start ``01 FF MM FF..``, stop ``02 FF..``); the radar acks on
  ``0x101`` with byte 0 echoing the command. Start/stop carry no radar id.
- radar n (0..9) -> host: start of frame ``0x420+n``, raw target ``0x4A0+n``, tracked
  target ``0x490+n``, end of frame ``0x480+n``. SOF/EOF payloads are never parsed
  upstream ([unknown]); this codec accepts any payload and the emulator sends ``FF``s.
- a target is ``>BBhhh``: id, SNR (raw count), range 0.01 m, radial speed 0.01 m/s
  (+ away), azimuth 0.01° (sign [inferred]; see ``azimuth_sign``).

``ScanAssembler`` groups one radar's frames into scans between SOF and EOF.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from companion.drivers.can_frame import CanFrame, CanFrameError
from companion.drivers.health import DriverHealth

COMMAND_ID = 0x100
ACK_ID = 0x101
SOF_BASE = 0x420
EOF_BASE = 0x480
TRACKED_BASE = 0x490
RAW_BASE = 0x4A0
RADAR_BASES = (SOF_BASE, EOF_BASE, TRACKED_BASE, RAW_BASE)
N_RADAR_IDS = 10
MAX_TARGETS_PER_SCAN = 64  # T-79 spec; the assembler allows a margin above it
_TARGET = struct.Struct(">BBhhh")
_INT16 = (-32768, 32767)
_FILL = 0xFF


class T79FrameError(CanFrameError):
    """A frame on a T-79 identifier that does not decode."""


class CommandCode(IntEnum):
    START = 1
    STOP = 2
    SET_PARAMS = 3
    SET_ZOI = 4


class StreamMask(IntFlag):
    """Start-command byte 2: which target streams the radar sends."""

    TRACKED = 1
    RAW = 2


@dataclass(frozen=True, slots=True)
class Command:
    code: CommandCode
    data: bytes  # the full 8-byte payload


@dataclass(frozen=True, slots=True)
class Ack:
    code: CommandCode


@dataclass(frozen=True, slots=True)
class StartOfFrame:
    radar: int


@dataclass(frozen=True, slots=True)
class EndOfFrame:
    radar: int


@dataclass(frozen=True, slots=True)
class Target:
    """One target frame in wire units (counts)."""

    radar: int
    tracked: bool
    target_id: int
    snr: int
    range_cm: int
    speed_cms: int
    azimuth_cdeg: int

    @property
    def range_m(self) -> float:
        return self.range_cm / 100.0

    @property
    def radial_speed_mps(self) -> float:
        return self.speed_cms / 100.0

    def bearing_rad(self, azimuth_sign: int) -> float:
        """CCW bearing: the wire azimuth times the configured sign ([inferred] -1)."""
        return math.radians(azimuth_sign * self.azimuth_cdeg / 100.0)


T79Message = Command | Ack | StartOfFrame | EndOfFrame | Target


def encode_start(mask: StreamMask = StreamMask.RAW) -> CanFrame:
    if not 1 <= int(mask) <= 3:
        raise T79FrameError(f"stream mask must be 1, 2 or 3, got {int(mask)}")
    return CanFrame(COMMAND_ID, bytes([CommandCode.START, _FILL, int(mask)]) + bytes([_FILL] * 5))


def encode_stop() -> CanFrame:
    return CanFrame(COMMAND_ID, bytes([CommandCode.STOP]) + bytes([_FILL] * 7))


def encode_ack(code: CommandCode) -> CanFrame:
    return CanFrame(ACK_ID, bytes([code]) + bytes([_FILL] * 7))


def encode_sof(radar: int) -> CanFrame:
    return CanFrame(SOF_BASE + _check_radar(radar), bytes([_FILL] * 8))


def encode_eof(radar: int) -> CanFrame:
    return CanFrame(EOF_BASE + _check_radar(radar), bytes([_FILL] * 8))


def encode_target(t: Target) -> CanFrame:
    if not (0 <= t.target_id <= 255 and 0 <= t.snr <= 255 and all(
            _INT16[0] <= v <= _INT16[1] for v in (t.range_cm, t.speed_cms, t.azimuth_cdeg))):
        raise T79FrameError(f"target fields out of the wire's byte/int16 ranges: {t}")
    base = TRACKED_BASE if t.tracked else RAW_BASE
    return CanFrame(base + _check_radar(t.radar),
                    _TARGET.pack(t.target_id, t.snr, t.range_cm, t.speed_cms, t.azimuth_cdeg))


def quantise_target(radar: int, tracked: bool, target_id: int, snr: int, range_m: float,
                    bearing_rad: float, radial_speed_mps: float, azimuth_sign: int) -> Target:
    """Physical values (CCW bearing) to wire counts, rounding to the 0.01 resolution."""
    counts = [round(v * 100.0) for v in (range_m, radial_speed_mps,
                                         azimuth_sign * math.degrees(bearing_rad))]
    return Target(radar, tracked, target_id, snr, *counts)


def decode(frame: CanFrame) -> T79Message | None:
    """Decode one frame; None for identifiers that are not T-79 ones.

    Raises ``T79FrameError`` for a T-79 identifier with a bad payload.
    """
    if frame.is_extended_id:
        return None
    ident, data = frame.arbitration_id, frame.data
    if ident in (COMMAND_ID, ACK_ID):
        if not data or data[0] not in CommandCode._value2member_map_:
            raise T79FrameError(f"0x{ident:03X}: unknown command byte {data[:1].hex() or 'none'}")
        code = CommandCode(data[0])
        if ident == ACK_ID:
            return Ack(code)
        if len(data) != 8:
            raise T79FrameError(f"command frame must have DLC 8, got {len(data)}")
        return Command(code, bytes(data))
    base, radar = ident & ~0xF, ident & 0xF
    if base not in RADAR_BASES or radar >= N_RADAR_IDS:
        return None
    if base == SOF_BASE:
        return StartOfFrame(radar)
    if base == EOF_BASE:
        return EndOfFrame(radar)
    if len(data) != _TARGET.size:
        raise T79FrameError(f"target frame 0x{ident:03X} must have DLC 8, got {len(data)}")
    return Target(radar, base == TRACKED_BASE, *_TARGET.unpack(data))


@dataclass(frozen=True, slots=True)
class AssembledScan:
    radar: int
    raw: tuple[Target, ...]
    tracked: tuple[Target, ...]


class ScanAssembler:
    """Groups one radar's targets between SOF and EOF into a scan.

    Decisions (documented in docs/radars.md):
    - A SOF while a scan is open (its EOF was lost) *discards* the open scan and starts a
      new one, as the upstream driver does (it clears its buffers on SOF): without the EOF
      nothing says the scan was complete. The discarded targets count as ``dropped``.
    - Targets outside any scan (before the first SOF, after an EOF) are dropped too.
    - An EOF without an open scan is ignored; more than ``max_targets`` targets in one scan
      drop the scan (a stuck stream must not grow memory without bound).
    Frames of other radars and acks/commands are ignored here.
    """

    def __init__(self, radar: int, health: DriverHealth,
                 max_targets: int = 4 * MAX_TARGETS_PER_SCAN) -> None:
        self.radar = _check_radar(radar)
        self.health = health
        self.max_targets = max_targets
        self._raw: list[Target] = []
        self._tracked: list[Target] = []
        self._open = False

    def feed(self, msg: T79Message | None) -> AssembledScan | None:
        """Take one decoded frame; returns the scan an EOF completes, else None."""
        if getattr(msg, "radar", None) != self.radar:
            return None
        if isinstance(msg, StartOfFrame):
            self._discard()
            self._open = True
        elif isinstance(msg, Target):
            if not self._open:
                self.health.mark_dropped()
            elif len(self._raw) + len(self._tracked) >= self.max_targets:
                self._discard()
                self.health.mark_dropped()
            else:
                (self._tracked if msg.tracked else self._raw).append(msg)
        elif isinstance(msg, EndOfFrame) and self._open:
            scan = AssembledScan(self.radar, tuple(self._raw), tuple(self._tracked))
            self._raw, self._tracked, self._open = [], [], False
            return scan
        return None

    def _discard(self) -> None:
        n = len(self._raw) + len(self._tracked)
        if n:
            self.health.mark_dropped(n)
        self._raw, self._tracked, self._open = [], [], False


def _check_radar(radar: int) -> int:
    if not 0 <= radar < N_RADAR_IDS:
        raise T79FrameError(f"radar id must be 0..{N_RADAR_IDS - 1}, got {radar}")
    return radar
