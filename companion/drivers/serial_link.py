"""The serial transport of the LW20 driver: a tiny async byte-pipe interface.

WHY an interface of our own rather than handing the driver a pyserial object: the same
driver must run over a real port (pyserial-asyncio-fast), a pseudo-terminal (SITL), and a
recorded capture (replay), and must tell "the port went away, re-open it" (``LinkLostError``)
apart from "the recording is over, stop" (``LinkExhaustedError``).
"""

from __future__ import annotations

import asyncio
import math
from typing import Protocol

import serial
import serial_asyncio_fast

from companion.errors import DriverError

READ_GRID_S = 0.01  # the default held-off read instants (multiples on the loop's clock)
TICK_AFTER_READ_S = 0.002  # a guidance tick this long after a grid instant finds its reads done


def after_read_grid(t: float, grid_s: float = READ_GRID_S) -> float:
    """The first instant >= ``t`` that is ``TICK_AFTER_READ_S`` after a multiple of ``grid_s``.

    WHY: a guidance tick there fuses every byte the held-off serial links read at that
    instant (they decode without waiting on I/O, so ~1 ms is plenty), so holding reads
    off adds nothing to the measurement-to-command latency while the tick period is a
    multiple of the grid (docs/companion.md "Onboard cost").
    """
    return math.ceil((t - TICK_AFTER_READ_S) / grid_s) * grid_s + TICK_AFTER_READ_S


class LinkLostError(DriverError, ConnectionError):
    """The device disappeared (unplugged, EIO, closed): the driver re-opens the port."""


class LinkExhaustedError(DriverError, EOFError):
    """A finite source (a replayed capture) has no more data: the driver stops."""


class SerialLink(Protocol):
    """What the driver needs from a byte transport."""

    async def read(self) -> bytes:
        """At least one byte; raises ``LinkLostError`` or ``LinkExhaustedError``."""
        ...

    async def write(self, data: bytes) -> None:
        """Queue bytes for the device; raises ``LinkLostError`` if the port is gone."""
        ...

    async def close(self) -> None: ...


class _ReadBuffer(asyncio.Protocol):
    """What the transport delivers, kept until ``PyserialLink.read`` takes it."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.lost: Exception | None = None
        self._waiter: asyncio.Future[None] | None = None

    def data_received(self, data: bytes) -> None:
        self.buffer += data
        self._wake()

    def connection_lost(self, exc: Exception | None) -> None:
        self.lost = exc if exc is not None else LinkLostError("serial port closed")
        self._wake()

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    async def wait(self) -> None:
        """Until there are bytes or the port is gone."""
        while not self.buffer and self.lost is None:
            self._waiter = asyncio.get_running_loop().create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None


class PyserialLink:
    """A real serial port (or pty) through a pyserial-asyncio-fast transport.

    ``min_read_interval_s``: at most one read per interval; between reads the port is
    not watched (``pause_reading``) and its bytes wait in the kernel's buffer, so one
    wake-up of the event loop takes all that came, read straight off the port
    (``transport.serial``) while bytes keep coming; the transport watches the port
    again only when it has nothing. WHY: an LW20 streaming at 388 Hz otherwise wakes
    the loop for every 9-byte packet, and on this class of machine a wake-up (epoll,
    the transport, the driver's task) costs far more than decoding the packet
    (docs/companion.md "Onboard cost"). The next read is due at the next multiple of
    the interval on the loop's clock (not a full interval after the last one), the same
    instants for every link with that interval, so two LW20s are read in the same
    wake-up. The price: a packet is read
    (and stamped) up to that interval after it arrived.
    """

    def __init__(self, transport: serial_asyncio_fast.SerialTransport, protocol: _ReadBuffer,
                 min_read_interval_s: float = 0.0) -> None:
        self._transport = transport
        self._protocol = protocol
        self.min_read_interval_s = min_read_interval_s
        self._next_read_t = -math.inf

    def _take(self) -> bytes:
        data = bytes(self._protocol.buffer)
        self._protocol.buffer.clear()
        return data

    async def _read_held_off(self) -> bytes:
        """Sleep to the next read instant with the port unwatched, then take what came."""
        loop = asyncio.get_running_loop()
        wait = self._next_read_t - loop.time()
        if wait > 0.0:
            self._transport.pause_reading()
            await asyncio.sleep(wait)
        c = self.min_read_interval_s
        self._next_read_t = (math.floor(loop.time() / c) + 1) * c
        port = self._transport.serial
        data = self._take()  # what the transport read before it was paused comes first
        if port is not None and not self._transport.is_closing():
            waiting = port.in_waiting
            if waiting:
                data += port.read(waiting)
        if not data:
            self._transport.resume_reading()
        return data

    async def read(self) -> bytes:
        try:
            if self.min_read_interval_s > 0.0 and self._protocol.lost is None:
                data = await self._read_held_off()
                if data:
                    return data
            await self._protocol.wait()
        except (serial.SerialException, OSError) as exc:
            raise LinkLostError(str(exc)) from exc
        if self._protocol.buffer:
            return self._take()
        lost = self._protocol.lost
        raise lost if isinstance(lost, LinkLostError) else LinkLostError(str(lost))

    async def write(self, data: bytes) -> None:
        if self._transport.is_closing():
            raise LinkLostError("serial port closed")
        try:
            self._transport.write(data)
        except (serial.SerialException, OSError) as exc:
            raise LinkLostError(str(exc)) from exc

    async def close(self) -> None:
        self._transport.close()


async def open_serial_link(port: str, baud: int, min_read_interval_s: float = 0.0
                           ) -> PyserialLink:
    """Open ``port`` at ``baud`` 8N1, no flow control (LW20 defaults, docs/protocols.md §1.1).

    Raises ``OSError`` (incl. ``serial.SerialException``) if the port does not exist yet;
    the driver keeps retrying, which is how an unplugged device is picked up again.
    """
    transport, protocol = await serial_asyncio_fast.create_serial_connection(
        asyncio.get_running_loop(), _ReadBuffer, url=port, baudrate=baud, bytesize=8,
        parity="N", stopbits=1, rtscts=False, xonxoff=False)
    assert isinstance(protocol, _ReadBuffer)
    return PyserialLink(transport, protocol, min_read_interval_s)
