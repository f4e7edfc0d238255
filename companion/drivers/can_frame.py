"""A CAN frame as the pure radar codecs see it: identifier, id width and payload.

WHY not python-can's ``Message``: the codecs are pure (docs/architecture.md: bytes in, typed frames
out) and are fuzzed with millions of inputs, so they take a small immutable value that
validates itself. The transport (``can_link.py``) converts to and from ``can.Message``.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.errors import ProtocolError

STANDARD_ID_MAX = 0x7FF
EXTENDED_ID_MAX = 0x1FFFFFFF
MAX_DLC = 8  # classic CAN 2.0: both radars speak it, CAN FD is out of scope


class CanFrameError(ProtocolError):
    """A frame is not valid classic CAN, or not valid for the protocol decoding it.

    Each radar codec raises a subclass, so a driver counts it as malformed and a fuzzer can
    tell a typed rejection from a crash.
    """


@dataclass(frozen=True, slots=True)
class CanFrame:
    """One classic CAN data frame (no RTR, no FD)."""

    arbitration_id: int
    data: bytes = b""
    is_extended_id: bool = False

    def __post_init__(self) -> None:
        limit = EXTENDED_ID_MAX if self.is_extended_id else STANDARD_ID_MAX
        if not 0 <= self.arbitration_id <= limit:
            width = "29-bit" if self.is_extended_id else "11-bit"
            raise CanFrameError(f"identifier 0x{self.arbitration_id:X} exceeds {width}")
        if len(self.data) > MAX_DLC:
            raise CanFrameError(f"payload of {len(self.data)} bytes exceeds DLC {MAX_DLC}")

    def __str__(self) -> str:
        width = 8 if self.is_extended_id else 3
        ident = f"{self.arbitration_id:0{width}X}"
        return f"{ident}#{self.data.hex().upper()}"


def frame_from_bytes(raw: bytes) -> CanFrame:
    """Fuzz/replay helper: byte 0 bit 0 = extended flag, bytes 1..4 = id (BE), rest = data.

    Raises ``CanFrameError`` for inputs shorter than 5 bytes or an invalid frame.
    """
    if len(raw) < 5:
        raise CanFrameError(f"need at least 5 bytes (flags + id), got {len(raw)}")
    return CanFrame(int.from_bytes(raw[1:5], "big"), bytes(raw[5:]), bool(raw[0] & 1))


def frame_to_bytes(frame: CanFrame) -> bytes:
    """Inverse of ``frame_from_bytes``."""
    return bytes([int(frame.is_extended_id)]) + frame.arbitration_id.to_bytes(4, "big") + frame.data
