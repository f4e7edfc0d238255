"""µSharp Patch CAN hub wire codec (docs/protocols.md §2.2-2.4), pure: frames in, values out.

Everything here comes from one public source, Aerotenna's 2017 ArduPilot fork
(``AP_Proximity_uSharpPatch``); see ``docs/radars.md`` for what is [undocumented].

- All frames use 29-bit identifiers. Host commands are DLC-0 *data* frames whose meaning
  is entirely in the identifier (``0x0155xxxx``); hub replies are ``0x155AA5xx``.
- The state frame ``0x155AA555`` carries one state byte per radar (codes undocumented).
- Each radar (sector 0..7, one per 45°, clockwise from the nose) answers a data request
  with two DLC-8 frames F1/F2 holding five big-endian unsigned centimetre distances and
  their SNR bytes. The F1 id's low byte is thermometer-coded (00, 80, C0, ... FE); F2 = F1+1.
- Distance 0 is an empty slot; 0xFFFF is what the reference driver reads when a radar
  sent no frame at all (its 0xFF buffer fill). Both mean "no return".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from companion.drivers.can_frame import CanFrame, CanFrameError


class UsharpFrameError(CanFrameError):
    """A frame in the hub's identifier space that does not decode (wrong DLC or id)."""


class Command(IntEnum):
    """Host -> hub commands (DLC 0; the identifier is the command)."""

    INIT = 0x0155AAAA
    CHECK_LED = 0x0155AACC
    REQ_STATE = 0x0155AADD
    REQ_DATA = 0x0155BB01
    REQ_ALL = 0x0155AABB  # defined by the reference driver, never sent by it


STATE_ID = 0x155AA555
REPLY_BASE_ID = 0x155AA500
SECTOR_LOW_BYTES = (0x00, 0x80, 0xC0, 0xE0, 0xF0, 0xF8, 0xFC, 0xFE)  # thermometer code
N_SECTORS = len(SECTOR_LOW_BYTES)
TARGETS_PER_SECTOR = 5
SECTOR_WIDTH_RAD = math.radians(45.0)
EMPTY_SLOT_CM = 0
NO_FRAME_CM = 0xFFFF
MAX_CM = 0xFFFF
SNR_MAX = 0xFF

_COMMANDS = {int(c): c for c in Command}
# F1/F2 id -> (sector, part)
_DATA_IDS = {REPLY_BASE_ID | low | part - 1: (sector, part)
             for sector, low in enumerate(SECTOR_LOW_BYTES) for part in (1, 2)}
# Within a sector: the five distance slots and SNR slots, as (slot, byte offset) per frame.
_F1_DIST = ((0, 0), (1, 3), (2, 6))
_F1_SNR = ((0, 2), (1, 5))
_F2_DIST = ((3, 1), (4, 4))
_F2_SNR = ((2, 0), (3, 3), (4, 6))


@dataclass(frozen=True, slots=True)
class StateReport:
    """The hub's radar-state frame: ``codes[i]`` is the state byte of sector i."""

    codes: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class DataPart:
    """One of the two data frames of a sector: the slots it carries, as (slot, value)."""

    sector: int
    part: int  # 1 = F1, 2 = F2
    distances_cm: tuple[tuple[int, int], ...]
    snrs: tuple[tuple[int, int], ...]


@dataclass(frozen=True, slots=True)
class SectorReading:
    """A sector's five slots after merging F1 and F2; None = that frame did not arrive."""

    sector: int
    distances_cm: tuple[int | None, ...]
    snrs: tuple[int | None, ...]

    def targets(self) -> list[tuple[int, int, int | None]]:
        """(slot, distance cm, SNR byte) of every slot holding a real detection."""
        return [(i, d, self.snrs[i]) for i, d in enumerate(self.distances_cm)
                if d is not None and d not in (EMPTY_SLOT_CM, NO_FRAME_CM)]


def data_ids(sector: int) -> tuple[int, int]:
    """The (F1, F2) identifiers of a sector."""
    _check_sector(sector)
    f1 = REPLY_BASE_ID | SECTOR_LOW_BYTES[sector]
    return f1, f1 + 1


def sector_bearing_rad(sector: int) -> float:
    """Sector centre as a CCW bearing in (-π, π]: the wire counts 45° steps clockwise."""
    _check_sector(sector)
    b = -sector * SECTOR_WIDTH_RAD
    return b + 2.0 * math.pi if b <= -math.pi else b


def encode_command(cmd: Command) -> CanFrame:
    return CanFrame(int(cmd), b"", True)


def encode_state(codes: Sequence[int]) -> CanFrame:
    if len(codes) != N_SECTORS or any(not 0 <= c <= 0xFF for c in codes):
        raise UsharpFrameError(f"state needs {N_SECTORS} bytes 0..255, got {list(codes)}")
    return CanFrame(STATE_ID, bytes(codes), True)


def encode_sector(sector: int, distances_cm: Sequence[int],
                  snrs: Sequence[int] | None = None) -> tuple[CanFrame, CanFrame]:
    """F1 and F2 of a sector; missing slots are sent as empty (0 cm, SNR 0), F2 byte 7 = 0."""
    if len(distances_cm) > TARGETS_PER_SECTOR:
        raise UsharpFrameError(f"at most {TARGETS_PER_SECTOR} targets, got {len(distances_cm)}")
    snrs = list(snrs) if snrs is not None else [0] * len(distances_cm)
    if len(snrs) != len(distances_cm):
        raise UsharpFrameError("need one SNR byte per distance")
    dist = [*distances_cm, *[EMPTY_SLOT_CM] * (TARGETS_PER_SECTOR - len(distances_cm))]
    snr = [*snrs, *[0] * (TARGETS_PER_SECTOR - len(snrs))]
    if any(not 0 <= d <= MAX_CM for d in dist) or any(not 0 <= s <= SNR_MAX for s in snr):
        raise UsharpFrameError(f"distances must be 0..{MAX_CM} cm and SNRs 0..255")
    f1_id, f2_id = data_ids(sector)
    return (CanFrame(f1_id, _pack(_F1_DIST, _F1_SNR, dist, snr), True),
            CanFrame(f2_id, _pack(_F2_DIST, _F2_SNR, dist, snr), True))


def decode(frame: CanFrame) -> Command | StateReport | DataPart | None:
    """Decode one frame; None for a frame outside the hub's identifier space.

    Raises ``UsharpFrameError`` for a frame in that space with the wrong shape.
    """
    if not frame.is_extended_id:
        return None
    ident = frame.arbitration_id
    if ident in _COMMANDS:
        if frame.data:
            raise UsharpFrameError(f"command 0x{ident:08X} must have DLC 0, got {len(frame.data)}")
        return _COMMANDS[ident]
    if ident & 0xFFFFFF00 != REPLY_BASE_ID:
        return None
    if len(frame.data) != 8:
        raise UsharpFrameError(f"hub frame 0x{ident:08X} must have DLC 8, got {len(frame.data)}")
    if ident == STATE_ID:
        return StateReport(tuple(frame.data))
    if ident not in _DATA_IDS:
        raise UsharpFrameError(f"0x{ident:08X} is no state or sector data identifier")
    sector, part = _DATA_IDS[ident]
    dist, snr = (_F1_DIST, _F1_SNR) if part == 1 else (_F2_DIST, _F2_SNR)
    d = frame.data
    return DataPart(sector, part,
                    tuple((slot, (d[o] << 8) | d[o + 1]) for slot, o in dist),
                    tuple((slot, d[o]) for slot, o in snr))


def merge(sector: int, parts: Sequence[DataPart]) -> SectorReading:
    """Combine the F1/F2 parts received for one sector (a later duplicate wins)."""
    dist: list[int | None] = [None] * TARGETS_PER_SECTOR
    snr: list[int | None] = [None] * TARGETS_PER_SECTOR
    for p in parts:
        if p.sector != sector:
            raise UsharpFrameError(f"part of sector {p.sector} merged into sector {sector}")
        for slot, v in p.distances_cm:
            dist[slot] = v
        for slot, v in p.snrs:
            snr[slot] = v
    return SectorReading(sector, tuple(dist), tuple(snr))


def _pack(dist_slots: tuple[tuple[int, int], ...], snr_slots: tuple[tuple[int, int], ...],
          dist: list[int], snr: list[int]) -> bytes:
    out = bytearray(8)
    for slot, o in dist_slots:
        out[o:o + 2] = dist[slot].to_bytes(2, "big")
    for slot, o in snr_slots:
        out[o] = snr[slot]
    return bytes(out)


def _check_sector(sector: int) -> None:
    if not 0 <= sector < N_SECTORS:
        raise UsharpFrameError(f"sector must be 0..{N_SECTORS - 1}, got {sector}")
