"""The CAN transport shared by the radar drivers: python-can bus, health, capture, reopen.

WHY one wrapper: both radar drivers need the same shell around python-can - open the bus
named by the config (socketcan, slcan, virtual, or an injected bus such as the replay
source), convert ``can.Message`` <-> ``CanFrame``, record raw traffic, count frames that
are not classic data frames as malformed, and survive a transport error (unplugged
adapter) by re-opening instead of raising out of the driver loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import Any, Protocol

import can

from companion.config import CanTransport
from companion.drivers.base import AsyncClosing
from companion.drivers.can_frame import CanFrame, CanFrameError
from companion.drivers.capture import Direction
from companion.drivers.health import DriverHealth
from companion.drivers.slcan_bulk import BulkSlcanBus
from companion.errors import DriverError

INTERFACES = ("socketcan", "slcan", "virtual")
_END = object()


class CanTransportError(DriverError, RuntimeError):
    """The CAN interface could not be opened; the message names interface and channel."""


class CaptureSink(Protocol):
    def can(self, t: float, direction: Direction, msg: can.Message) -> None: ...


def parse_can_spec(spec: str) -> tuple[str, str]:
    """``INTERFACE:CHANNEL`` (``socketcan:can0``, ``slcan:/dev/ttyACM0``, ``virtual:x``)."""
    interface, sep, channel = spec.partition(":")
    if not sep or not channel or interface not in INTERFACES:
        raise CanTransportError(
            f"CAN spec {spec!r} must be INTERFACE:CHANNEL with INTERFACE one of "
            + ", ".join(INTERFACES))
    return interface, channel


def open_bus(transport: CanTransport, **kwargs: Any) -> can.BusABC:
    """Open the bus a ``CanTransport`` names; extra kwargs go to python-can.

    The bitrate is passed to slcan (it sets the adapter, ``S6`` = 500k). SocketCAN takes
    its bitrate from the kernel (``ip link set can0 type can bitrate 500000``) and the
    virtual bus has none. slcan is python-can's ``slcanBus`` reading its port in bulk
    (``BulkSlcanBus``, companion/drivers/slcan_bulk.py: the stock one reads byte by byte).
    """
    if transport.interface not in INTERFACES:
        raise CanTransportError(f"transport.interface {transport.interface!r} is not one of "
                                + ", ".join(INTERFACES))
    try:
        if transport.interface == "slcan":  # python-can's slcan, read in bulk
            kwargs.setdefault("bitrate", transport.bitrate)
            return BulkSlcanBus(channel=transport.channel, **kwargs)
        return can.Bus(interface=transport.interface, channel=transport.channel, **kwargs)
    except (can.CanError, OSError, ValueError) as exc:
        raise CanTransportError(
            f"cannot open CAN {transport.interface}:{transport.channel}: {exc}") from exc


def to_message(frame: CanFrame) -> can.Message:
    return can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                       is_extended_id=frame.is_extended_id)


def from_message(msg: can.Message) -> CanFrame:
    """Classic data frames only: RTR, error and FD frames raise ``CanFrameError``."""
    if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
        raise CanFrameError(f"not a classic data frame: {msg}")
    return CanFrame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)


class CanLink:
    """A python-can bus that never raises out of ``send``/``recv`` once opened.

    ``open_fn`` builds the bus (``lambda: open_bus(cfg)``, or returns an injected bus);
    after a transport error the bus is shut down, ``health.reconnects`` is counted and the
    bus is re-opened no sooner than ``reopen_delay_s`` later.
    """

    def __init__(self, open_fn: Callable[[], can.BusABC], health: DriverHealth,
                 clock: Callable[[], float], capture: CaptureSink | None = None,
                 reopen_delay_s: float = 1.0) -> None:
        self._open_fn = open_fn
        self.health = health
        self.clock = clock
        self.capture = capture
        self.reopen_delay_s = reopen_delay_s
        self._bus: can.BusABC | None = None
        self._retry_at = 0.0

    @property
    def bus(self) -> can.BusABC | None:
        return self._bus

    def open(self) -> None:
        """First open: a failure here is a start-up error and raises ``CanTransportError``."""
        try:
            self._bus = self._open_fn()
        except (can.CanError, OSError, ValueError) as exc:
            raise CanTransportError(f"cannot open CAN bus: {exc}") from exc

    def send(self, frame: CanFrame) -> bool:
        """Send one frame; False if the bus is down (it will be re-opened later)."""
        bus = self._ensure_bus()
        if bus is None:
            return False
        msg = to_message(frame)
        try:
            bus.send(msg, timeout=0.1)
        except (can.CanError, OSError) as exc:
            self._lost(exc)
            return False
        if self.capture is not None:
            self.capture.can(self.clock(), "tx", msg)
        return True

    def recv(self, timeout: float) -> CanFrame | None:
        """The next classic data frame, or None on timeout, a bad frame or a lost bus."""
        bus = self._ensure_bus()
        if bus is None:
            time.sleep(max(0.0, min(timeout, self._retry_at - self.clock())))
            return None
        try:
            msg = bus.recv(timeout=max(0.0, timeout))
        except (can.CanError, OSError, ValueError) as exc:
            self._lost(exc)
            return None
        if msg is None:
            return None
        if self.capture is not None:
            self.capture.can(self.clock(), "rx", msg)
        try:
            return from_message(msg)
        except CanFrameError:
            self.health.mark_malformed()
            return None

    def close(self) -> None:
        if self._bus is not None:
            self._shutdown(self._bus)
            self._bus = None

    def _ensure_bus(self) -> can.BusABC | None:
        if self._bus is None and self.clock() >= self._retry_at:
            try:
                self._bus = self._open_fn()
            except (can.CanError, OSError, ValueError, CanTransportError):
                self._retry_at = self.clock() + self.reopen_delay_s
        return self._bus

    def _lost(self, exc: Exception) -> None:
        del exc  # the counter is the report; the next open attempt shows if it persists
        self.health.mark_reconnect()
        if self._bus is not None:
            self._shutdown(self._bus)
        self._bus = None
        self._retry_at = self.clock() + self.reopen_delay_s

    @staticmethod
    def _shutdown(bus: can.BusABC) -> None:
        with contextlib.suppress(can.CanError, OSError):
            bus.shutdown()


class ThreadedCanDriver(AsyncClosing):
    """The driver contract (companion/drivers/base.py) around a blocking ``run(sink, stop)``.

    WHY a worker thread: python-can's ``recv`` blocks (and the virtual bus has no file
    descriptor to hand to the event loop), so the driver loop runs in a worker thread and
    its items cross to the event loop through a queue. Leaving the ``async for`` or
    ``aclose()`` stops the loop; the loop's own ``finally`` closes the bus, and ``aclose``
    closes it too if the driver was only opened (``open()``) and never iterated.
    """

    _stopping: threading.Event | None = None
    _worker: asyncio.Future[None] | None = None

    def run(self, sink: Callable[[Any], None], stop: Callable[[], bool]) -> None:
        raise NotImplementedError  # pragma: no cover - each CAN driver has its loop

    def close(self) -> None:
        raise NotImplementedError  # pragma: no cover

    async def measurements(self) -> AsyncIterator[Any]:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[Any] = asyncio.Queue()
        stopping = self._stopping = threading.Event()

        def sink(item: Any) -> None:
            loop.call_soon_threadsafe(queue.put_nowait, item)

        done = self._worker = loop.run_in_executor(None, self.run, sink, stopping.is_set)
        done.add_done_callback(lambda _f: queue.put_nowait(_END))
        try:
            while (item := await queue.get()) is not _END:
                yield item
            done.result()  # re-raise a programming error from the loop
        finally:
            stopping.set()
            with contextlib.suppress(Exception):
                await done

    async def aclose(self) -> None:
        if self._stopping is not None:
            self._stopping.set()
        if self._worker is not None:
            with contextlib.suppress(Exception):
                await self._worker
        self.close()
