"""Shared fixtures for the CAN radar tests (virtual-bus channels, sensors, pty emulators)."""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
import time
import uuid
from collections import deque
from collections.abc import AsyncIterator, Iterator
from contextlib import contextmanager

import can

from companion.config import CanTransport, SensorConfig
from companion.drivers.can_link import from_message, to_message

# Half the 0.01 m / 0.01 m/s wire resolution, plus a float ulp: a value exactly halfway
# between two counts (0.875 m) rounds to 0.88 and is then 0.005 + 1e-16 away.
HALF_CENTI = 0.005 + 1e-9


def unique_channel() -> str:
    """A fresh python-can virtual channel so parallel tests never hear each other."""
    return f"test-{uuid.uuid4().hex}"


def radar_sensor(sid: str = "radar0", *, channel: str = "unused", interface: str = "virtual",
                 radar_id: int = 0, rate_hz: float = 50.0, range_m: float = 120.0,
                 azimuth_sign: int = -1) -> SensorConfig:
    return SensorConfig(id=sid, kind="radar", rate_hz=rate_hz, range_m=range_m,
                        transport=CanTransport(protocol="t79", interface=interface,
                                               channel=channel, radar_id=radar_id,
                                               azimuth_sign=azimuth_sign))


@contextmanager
def virtual_bus(channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        yield bus
    finally:
        bus.shutdown()


@contextmanager
def slcan_emulator_process(*args: str) -> Iterator[str]:
    """Run ``python -m sitl.devices.slcan_pty ARGS`` in another process; yield its pty path."""
    proc = subprocess.Popen([sys.executable, "-m", "sitl.devices.slcan_pty", *args],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), f"emulator printed {path!r}"
        yield path
    finally:
        assert proc.stdin is not None
        proc.stdin.close()  # the emulator stops when its stdin closes
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class LoopbackBus(can.BusABC):
    """A synchronous bus on a simulated clock: attached devices answer each sent frame at
    once and stream on ``tick``; a receive with nothing queued advances the clock by its
    timeout. Deterministic and thread-free, so property tests can run whole drivers."""

    def __init__(self, t0: float = 100.0) -> None:
        self.t = t0
        self.devices: list = []
        self.queue: deque[can.Message] = deque()
        super().__init__(channel="loopback")

    def clock(self) -> float:
        return self.t

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        frame = from_message(msg)
        for d in self.devices:
            self.queue.extend(to_message(f) for f in d.respond(frame, self.t))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        for d in self.devices:
            self.queue.extend(to_message(f) for f in d.tick(self.t))
        if self.queue:
            return self.queue.popleft()
        self.t += timeout or 0.0
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), False


def wait_for(condition, timeout_s: float = 2.0) -> bool:
    """Poll ``condition`` until true or ``timeout_s`` passes (for another thread's effect)."""
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def take(measurements: AsyncIterator, n: int) -> list:
    """The first ``n`` items of a driver's async ``measurements()``, then close it."""
    async def first() -> list:
        out: list = []
        async with contextlib.aclosing(measurements) as items:
            async for item in items:
                out.append(item)
                if len(out) == n:
                    break
        return out

    return asyncio.run(first())
