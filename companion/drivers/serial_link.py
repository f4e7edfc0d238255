"""The serial transport of the LW20 driver: a tiny async byte-pipe interface.

WHY an interface of our own rather than handing the driver a pyserial object: the same
driver must run over a real port (pyserial-asyncio-fast), a pseudo-terminal (SITL), and a
recorded capture (replay), and must tell "the port went away, re-open it" (``LinkLostError``)
apart from "the recording is over, stop" (``LinkExhaustedError``).
"""

from __future__ import annotations

import asyncio
from typing import Protocol

import serial
import serial_asyncio_fast

from companion.errors import DriverError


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


class PyserialLink:
    """A real serial port (or pty) through pyserial-asyncio-fast streams."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._reader = reader
        self._writer = writer

    async def read(self) -> bytes:
        try:
            data = await self._reader.read(4096)
        except (serial.SerialException, OSError) as exc:
            raise LinkLostError(str(exc)) from exc
        if not data:
            raise LinkLostError("serial port closed")
        return data

    async def write(self, data: bytes) -> None:
        if self._writer.is_closing():
            raise LinkLostError("serial port closed")
        try:
            self._writer.write(data)
            await self._writer.drain()
        except (serial.SerialException, OSError) as exc:
            raise LinkLostError(str(exc)) from exc

    async def close(self) -> None:
        self._writer.close()


async def open_serial_link(port: str, baud: int) -> PyserialLink:
    """Open ``port`` at ``baud`` 8N1, no flow control (LW20 defaults, docs/protocols.md §1.1).

    Raises ``OSError`` (incl. ``serial.SerialException``) if the port does not exist yet;
    the driver keeps retrying, which is how an unplugged device is picked up again.
    """
    reader, writer = await serial_asyncio_fast.open_serial_connection(
        url=port, baudrate=baud, bytesize=8, parity="N", stopbits=1, rtscts=False,
        xonxoff=False)
    return PyserialLink(reader, writer)
