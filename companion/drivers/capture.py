"""Raw capture and replay of device traffic (serial chunks and CAN frames).

WHY: a field problem ("the laser read 130 m over the river") must be reproducible on the
ground. The driver records every raw rx/tx chunk with the time it stamped it, and replay
feeds the recorded rx bytes back through the *same* driver and codecs with a clock that
returns the recorded times, so replay yields the very measurements the flight produced.

File format: JSON lines, one record per chunk/frame::

    {"t": 12.5, "dir": "rx", "kind": "serial", "data": "6c64663a..."}
    {"t": 12.6, "dir": "tx", "kind": "can", "id": 288, "ext": false, "data": "0102"}
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

import can

from companion.drivers.serial_link import LinkExhaustedError
from companion.errors import ProtocolError

Direction = Literal["rx", "tx"]


class CaptureError(ProtocolError):
    """A capture file line is not a valid record; the message names file and line."""


@dataclass(frozen=True)
class CaptureRecord:
    t: float
    dir: Direction
    kind: Literal["serial", "can"]
    data: bytes
    id: int | None = None
    ext: bool | None = None

    def can_message(self) -> can.Message:
        """The python-can message of a CAN record (for CAN replay)."""
        if self.kind != "can" or self.id is None:
            raise CaptureError(f"record at t={self.t} is not a CAN record")
        return can.Message(timestamp=self.t, arbitration_id=self.id,
                           is_extended_id=bool(self.ext), data=self.data, is_rx=self.dir == "rx")


class CaptureWriter:
    """Appends records to a JSON-lines file; flushed per record so a crash loses nothing."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] = self.path.open("w", encoding="utf-8")

    def _write(self, rec: dict[str, Any]) -> None:
        self._fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
        self._fh.flush()

    def serial(self, t: float, direction: Direction, data: bytes) -> None:
        self._write({"t": t, "dir": direction, "kind": "serial", "data": bytes(data).hex()})

    def can(self, t: float, direction: Direction, msg: can.Message) -> None:
        self._write({"t": t, "dir": direction, "kind": "can", "id": int(msg.arbitration_id),
                     "ext": bool(msg.is_extended_id), "data": bytes(msg.data).hex()})

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _record(obj: Any) -> CaptureRecord:
    if not isinstance(obj, dict):
        raise ValueError("not a JSON object")
    t = obj["t"]
    if isinstance(t, bool) or not isinstance(t, int | float):
        raise ValueError(f"t must be a number, got {t!r}")
    if obj["dir"] not in ("rx", "tx") or obj["kind"] not in ("serial", "can"):
        raise ValueError(f"dir/kind invalid: {obj['dir']!r}/{obj['kind']!r}")
    data = bytes.fromhex(obj["data"])
    if obj["kind"] == "can":
        if not isinstance(obj["id"], int) or not isinstance(obj["ext"], bool):
            raise ValueError("CAN record needs int 'id' and bool 'ext'")
        return CaptureRecord(float(t), obj["dir"], "can", data, obj["id"], obj["ext"])
    return CaptureRecord(float(t), obj["dir"], "serial", data)


def read_capture(path: str | Path) -> list[CaptureRecord]:
    """All records of a capture file, in file order."""
    p = Path(path)
    out: list[CaptureRecord] = []
    with p.open(encoding="utf-8") as fh:
        for n, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            try:
                out.append(_record(json.loads(line)))
            except (ValueError, KeyError, TypeError) as exc:
                raise CaptureError(f"{p}:{n}: invalid capture record ({exc})") from exc
    return out


class ReplaySerialLink:
    """A ``SerialLink`` that plays back the rx chunks of a serial capture.

    ``clock`` returns the recorded time of the chunk last delivered; give it to the driver
    as its clock and the replayed measurements carry the original timestamps. Writes are
    kept in ``written`` (they go nowhere: the recording already holds the answers).
    """

    def __init__(self, records: Iterable[CaptureRecord]) -> None:
        self._rx = [r for r in records if r.kind == "serial" and r.dir == "rx"]
        self._i = 0
        self._t = self._rx[0].t if self._rx else 0.0
        self.written: list[bytes] = []
        self._opened = False

    def clock(self) -> float:
        return self._t

    async def open(self) -> ReplaySerialLink:
        """The driver's opener: a replay can be opened once (a re-open means it is over)."""
        if self._opened:
            raise LinkExhaustedError("capture already replayed")
        self._opened = True
        return self

    async def read(self) -> bytes:
        await asyncio.sleep(0)  # let the driver's control task run, as real I/O would
        if self._i >= len(self._rx):
            raise LinkExhaustedError("end of capture")
        rec = self._rx[self._i]
        self._i += 1
        self._t = rec.t
        return rec.data

    async def write(self, data: bytes) -> None:
        self.written.append(bytes(data))

    async def close(self) -> None:
        return None
