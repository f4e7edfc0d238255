"""The MAVLink telemetry log (``.tlog``): every message received and sent, with its time.

WHY the tlog: it is what MAVProxy and Mission Planner write, so pymavlink's
``mavlogdump.py``, MAVExplorer and Mission Planner read a companion's flight as they read a
ground station's. Format: each message's bytes (as on the wire, signature included) after
an 8-byte big-endian timestamp in µs since the Unix epoch. pymavlink reads it
(``mavutil.mavlogfile``: ``pre_message`` unpacks ``>Q``, the low two bits become the
message's ``_link``, which ``mavlogdump.py --link N`` filters on); it writes it only
inside ``mavfile.recv_msg`` (``struct.pack('>Q', usec) + msg.get_msgbuf()`` with
``usec & ~3``), so the writer here opens a ``mavlogfile`` for writing and frames each
message the same way. The two link bits say the direction: ``RECEIVED`` (0, from the
autopilot's link) and ``SENT`` (1, by the companion).

The clock: the app stamps each received message with the loop's monotonic clock on
arrival, and that is the time the core decides on. The tlog holds that clock shifted by
one constant, ``unix_offset_s`` (``time.time() - time.monotonic()`` when the log
started, kept in ``meta.json``), so a ground tool shows wall-clock dates while replay
subtracts the same constant and feeds the core the very times it saw (to 4 µs, the
two link bits).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

RECEIVED, SENT = 0, 1
_LINK_BITS = 0x3


class TlogWriter:
    """Appends timestamped messages to a ``.tlog`` (pymavlink's ``mavlogfile`` in write mode)."""

    def __init__(self, path: str | Path, unix_offset_s: float) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.unix_offset_s = unix_offset_s
        self._log = mavutil.mavlogfile(str(self.path), write=True)
        self.messages = 0

    def write(self, t: float, msgbuf: bytes, link: int) -> None:
        """``msgbuf`` (one packed message) at monotonic time ``t``, direction ``link``."""
        usec = (round((t + self.unix_offset_s) * 1e6) & ~_LINK_BITS) | (link & _LINK_BITS)
        self._log.write(struct.pack(">Q", usec) + bytes(msgbuf))
        self.messages += 1

    def flush(self) -> None:
        self._log.f.flush()

    def close(self) -> None:
        self._log.close()


@dataclass(frozen=True)
class TlogEntry:
    """One logged message: monotonic time (s), direction (``RECEIVED``/``SENT``), message."""

    t: float
    link: int
    msg: mav.MAVLink_message


def read_tlog(path: str | Path, unix_offset_s: float = 0.0) -> list[TlogEntry]:
    """Every message of a tlog in file order, its time back on the monotonic clock.

    Read with pymavlink's ``mavlogfile`` (as ``mavlogdump.py`` does; it switches to
    MAVLink 2 on the first v2 frame). Bytes that do not parse (a log cut by power loss)
    are skipped.
    """
    log = mavutil.mavlogfile(str(path), robust_parsing=True)
    out: list[TlogEntry] = []
    try:
        while (m := log.recv_msg()) is not None:
            if m.get_type() == "BAD_DATA":
                continue
            out.append(TlogEntry(m._timestamp - unix_offset_s, int(m._link), m))
    finally:
        log.close()
    return out
