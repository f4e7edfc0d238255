"""python-can's ``slcan`` bus, reading its serial port in bulk rather than byte by byte.

WHY: ``can.interfaces.slcan.slcanBus._read`` (python-can 4.x) reads one byte per
``serial.read(1)`` call, each a ``select`` plus a ``read`` system call that releases and
re-takes the GIL, and its port is opened with a 1 ms read timeout, so an idle bus is
polled a thousand times a second. A T-79 at 90 Hz (~360 frames of ~22 ASCII bytes a
second) cost its worker thread ~20 % of a core that way, and the GIL hand-offs delayed the
event loop (docs/companion.md "Onboard cost"). This subclass changes only how bytes come
off the port: it takes everything the port holds in one ``read``, keeps what follows the
first terminator in the bus's own buffer for the next call, and waits for the first
byte in ``select`` on the port for what is left of the caller's timeout instead of
spinning. Everything else (opening, the bitrate and ``O``/``C`` commands, the line
parser in ``_recv_internal``, ``send``) is python-can's own.

A line is what the stock ``_read`` returns: the bytes up to and including the first
``\\r`` (OK) or ``\\a`` (error), decoded. ``tests/test_slcan_bulk.py`` checks the two
return the same messages for the same bytes, however the bytes are split.
"""

from __future__ import annotations

import io
import select
import time

from can.exceptions import error_check
from can.interfaces.slcan import slcanBus


class BulkSlcanBus(slcanBus):
    """``slcanBus`` with a bulk ``_read``; the constructor's arguments are python-can's."""

    def _take_line(self) -> str | None:
        """The first complete line in the buffer (removed from it), or None."""
        buf = self._buffer
        ends = [i for i in (buf.find(self._OK), buf.find(self._ERROR)) if i >= 0]
        if not ends:
            return None
        end = min(ends) + 1
        line = buf[:end].decode()
        del buf[:end]
        return line

    def _wait_readable(self, timeout: float | None) -> None:
        """Block until the port has a byte or ``timeout`` passes (no busy polling)."""
        port = self.serialPortOrig
        try:
            fd = port.fileno()
        except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
            data = port.read(1)  # a port without a descriptor: its own read timeout
            self._buffer.extend(data)
            return
        select.select([fd], [], [], timeout)

    def _read(self, timeout: float | None) -> str | None:
        """The next line, waiting up to ``timeout`` (None: for ever) for it to complete."""
        deadline = None if timeout is None else time.monotonic() + timeout
        port = self.serialPortOrig
        with error_check("Could not read from serial device"):
            while True:
                line = self._take_line()
                if line is not None:
                    return line
                waiting = port.in_waiting
                if waiting:
                    self._buffer.extend(port.read(waiting))
                    continue
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0.0:
                    return None
                self._wait_readable(remaining)
