"""The serving loop shared by the simulated CAN devices (µSharp hub, T-79).

WHY a base class: both emulators are "answer what the host sends, and emit periodic
traffic" over any python-can bus (the ``virtual`` bus in one process, the slcan pty
endpoint across processes). The protocol logic stays in ``handle``/``tick``, which are
plain functions of (frame, time) and testable without threads.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

import can

from companion.drivers.can_frame import CanFrame, CanFrameError
from companion.drivers.can_link import from_message, to_message


class CanEmulator:
    """Serves ``bus`` from a thread until ``stop()``; subclasses answer frames."""

    def __init__(self, bus: can.BusABC, clock: Callable[[], float] = time.monotonic) -> None:
        self.bus = bus
        self.clock = clock
        self.received: deque[CanFrame] = deque(maxlen=1000)  # recent, for tests
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def handle(self, frame: CanFrame, now: float) -> list[CanFrame]:
        """Frames to send in answer to ``frame``."""
        raise NotImplementedError

    def tick(self, now: float) -> list[CanFrame]:
        """Unsolicited frames due at ``now`` (none by default)."""
        del now
        return []

    def idle_s(self, now: float) -> float:
        """How long the loop may block waiting for the host before ``tick`` is due."""
        del now
        return 0.05

    def respond(self, frame: CanFrame | None, now: float) -> list[CanFrame]:
        """Everything due now: periodic output, then the answer to ``frame`` (if any)."""
        out = self.tick(now)
        if frame is not None:
            self.received.append(frame)
            out += self.handle(frame, now)
        return out

    def start(self) -> CanEmulator:
        self._thread = threading.Thread(target=serve, args=(self.bus, [self], self._stop),
                                        name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


def serve(bus: can.BusABC, emulators: list[CanEmulator], stop: threading.Event) -> None:
    """One loop for every emulator on ``bus`` (several T-79s can share one adapter)."""
    while not stop.is_set():
        msg = bus.recv(timeout=min(e.idle_s(e.clock()) for e in emulators))
        try:
            frame = None if msg is None else from_message(msg)
        except CanFrameError:
            frame = None  # RTR/error frames mean nothing to these devices
        for e in emulators:
            for f in e.respond(frame, e.clock()):
                bus.send(to_message(f))
