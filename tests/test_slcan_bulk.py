"""``BulkSlcanBus``: the same frames as python-can's ``slcanBus``, without its byte-wise poll."""

from __future__ import annotations

import io
import threading
import time
from collections import deque
from queue import SimpleQueue

import can
import pytest
from can.interfaces.slcan import slcanBus
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import CanTransport
from companion.drivers.can_link import open_bus
from companion.drivers.slcan_bulk import BulkSlcanBus
from sitl.devices.slcan_pty import SlcanPtyEndpoint


class ChunkPort:
    """A serial port whose bytes arrive in the given chunks (``in_waiting``: the current one)."""

    def __init__(self, chunks: list[bytes]) -> None:
        self.chunks = deque(c for c in chunks if c)

    @property
    def in_waiting(self) -> int:
        return len(self.chunks[0]) if self.chunks else 0

    def read(self, n: int = 1) -> bytes:
        if not self.chunks:
            return b""
        head = self.chunks.popleft()
        if len(head) > n:
            self.chunks.appendleft(head[n:])
        return head[:n]

    def fileno(self) -> int:
        raise io.UnsupportedOperation("no descriptor")


def _bus(cls: type[slcanBus], chunks: list[bytes]) -> slcanBus:
    """A bus of ``cls`` on a ``ChunkPort``, with the state ``slcanBus.__init__`` sets up."""
    bus = cls.__new__(cls)
    bus.serialPortOrig = ChunkPort(chunks)
    bus._buffer = bytearray()
    bus._queue = SimpleQueue()
    return bus


def _drain(bus: slcanBus) -> list[tuple]:
    out = []
    for _ in range(1000):
        msg, _filtered = bus._recv_internal(0.0)
        if msg is None and not bus.serialPortOrig.chunks and not bus._buffer:
            break
        if msg is not None:
            out.append((msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
                        msg.dlc, bytes(msg.data)))
    return out


def _line(ident: int, ext: bool, data: bytes, remote: bool) -> bytes:
    head = ("R" if ext else "r") if remote else ("T" if ext else "t")
    width = 8 if ext else 3
    return f"{head}{ident:0{width}X}{len(data)}{'' if remote else data.hex().upper()}\r".encode()


frames = st.lists(st.one_of(
    st.builds(_line, st.integers(0, 0x7FF), st.just(False), st.binary(max_size=8),
              st.booleans()),
    st.builds(_line, st.integers(0, 0x1FFFFFFF), st.just(True), st.binary(max_size=8),
              st.booleans()),
    st.sampled_from([b"\r", b"\a", b"z\r", b"Z\r", b"V1013\r"])), max_size=25)


@settings(max_examples=200, deadline=None)
@given(frames, st.lists(st.integers(1, 40), min_size=1, max_size=30))
def test_bulk_read_parses_what_the_stock_read_parses_however_the_bytes_are_split(
        lines: list[bytes], cuts: list[int]) -> None:
    stream = b"".join(lines)
    chunks, i, k = [], 0, 0
    while i < len(stream):
        n = cuts[k % len(cuts)]
        chunks.append(stream[i:i + n])
        i, k = i + n, k + 1
    stock, bulk = _drain(_bus(slcanBus, chunks)), _drain(_bus(BulkSlcanBus, chunks))
    assert bulk == stock
    assert len(bulk) == sum(1 for line in lines if line[:1] in b"tTrR")


def test_an_idle_bus_waits_in_select_and_frames_come_through_the_pty() -> None:
    endpoint = SlcanPtyEndpoint()
    stop = threading.Event()

    def adapter() -> None:  # the adapter side answers O/C/S6 and forwards frames
        while not stop.is_set():
            endpoint.recv(0.02)

    worker = threading.Thread(target=adapter, daemon=True)
    worker.start()
    bus = open_bus(CanTransport(protocol="t79", interface="slcan", channel=endpoint.slave_path),
                   sleep_after_open=0.0)
    try:
        assert isinstance(bus, BulkSlcanBus)
        while bus.recv(0.05) is not None:
            pass  # the adapter's replies to the set-up commands
        cpu0, wall0 = time.thread_time(), time.monotonic()
        assert bus.recv(0.3) is None
        cpu, wall = time.thread_time() - cpu0, time.monotonic() - wall0
        assert wall == pytest.approx(0.3, abs=0.15)
        assert cpu < 0.008, cpu  # the stock bus polls every 1 ms: ~0.025 s of CPU here
        sent = [can.Message(arbitration_id=0x500 + n, data=bytes([n] * n), is_extended_id=False)
                for n in range(6)]
        for msg in sent:
            endpoint.send(msg)
        got = []
        end = time.monotonic() + 2.0
        while len(got) < len(sent) and time.monotonic() < end:
            msg = bus.recv(0.1)
            if msg is not None:
                got.append((msg.arbitration_id, bytes(msg.data)))
        assert got == [(m.arbitration_id, bytes(m.data)) for m in sent]
    finally:
        bus.shutdown()
        stop.set()
        worker.join(2.0)
        endpoint.shutdown()
