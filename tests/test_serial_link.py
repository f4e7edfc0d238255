"""``PyserialLink`` on a pty (every byte in order, reads held off to the grid, a vanished port
is lost) and the app's ticks just after the grid's read instants."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import os
import threading
import time
import tty

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.app import CompanionApp, MavlinkLink
from companion.config import parse_config
from companion.drivers.serial_link import (
    READ_GRID_S,
    TICK_AFTER_READ_S,
    LinkLostError,
    after_read_grid,
    open_serial_link,
)
from sitl.processes import free_udp_port


def _pty() -> tuple[int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)  # the link opens it by name
    return master, path


def _write_packets(master: int, n: int, gap_s: float) -> bytes:
    """``n`` numbered 4-byte writes ``gap_s`` apart from a thread (a streaming device)."""
    payload = b"".join(i.to_bytes(4, "little") for i in range(n))

    def run() -> None:
        with contextlib.suppress(OSError):  # the test closed the pty: the device is gone
            for i in range(n):
                os.write(master, payload[4 * i:4 * i + 4])
                time.sleep(gap_s)

    threading.Thread(target=run, daemon=True).start()
    return payload


async def _read_all(interval_s: float, n: int) -> tuple[bytes, int, bytes]:
    master, path = _pty()
    try:
        link = await open_serial_link(path, 115200, interval_s)
        payload = _write_packets(master, n, 0.002)
        got, reads = b"", 0
        async with asyncio.timeout(10.0):
            while len(got) < len(payload):
                got += await link.read()
                reads += 1
        await link.close()
        return got, reads, payload
    finally:
        os.close(master)


@pytest.mark.parametrize("interval_s", [0.0, 0.02])
def test_every_byte_arrives_in_order(interval_s: float) -> None:
    got, reads, payload = asyncio.run(_read_all(interval_s, 150))
    assert got == payload
    if interval_s:  # ~0.3 s of writes in reads >= 20 ms apart: at most ~16, not 150
        assert reads <= 0.3 / interval_s * 1.5 + 3, reads


def test_reads_are_held_off_to_the_shared_grid() -> None:
    async def run() -> list[float]:
        master, path = _pty()
        try:
            link = await open_serial_link(path, 115200, 0.025)
            _write_packets(master, 200, 0.001)
            loop = asyncio.get_running_loop()
            stamps = []
            for _ in range(6):
                await link.read()
                stamps.append(loop.time())
            await link.close()
            return stamps
        finally:
            os.close(master)

    stamps = asyncio.run(run())[1:]  # the first read is not held off
    slots = [math.floor(t / 0.025) for t in stamps]
    assert slots == sorted(set(slots)), stamps  # one read per 25 ms slot at most
    phases = [t % 0.025 for t in stamps]
    # read just after a multiple of 25 ms (a loaded machine may be late now and then)
    assert sum(p < 0.01 for p in phases) >= len(phases) // 2, phases


@pytest.mark.parametrize("interval_s", [0.0, 0.02])
def test_a_port_that_goes_away_is_a_lost_link(interval_s: float) -> None:
    async def run() -> None:
        master, path = _pty()
        link = await open_serial_link(path, 115200, interval_s)
        os.write(master, b"abc")
        assert await link.read() == b"abc"
        os.close(master)  # the device is unplugged: the slave hangs up
        with pytest.raises(LinkLostError):
            async with asyncio.timeout(5.0):
                while True:
                    await link.read()
        await link.close()

    asyncio.run(run())


@given(st.floats(0.0, 1e6, allow_nan=False), st.sampled_from([0.005, 0.01, 0.02]))
def test_after_read_grid_is_the_next_tick_instant_behind_a_read_instant(t: float,
                                                                       grid: float) -> None:
    tick = after_read_grid(t, grid)
    assert t - 1e-9 <= tick < t + grid + 1e-9
    k = (tick - TICK_AFTER_READ_S) / grid
    assert abs(k - round(k)) < 1e-6 * max(1.0, k)


def test_the_apps_ticks_fall_just_after_the_read_instants() -> None:
    """After the first tick, every tick is scheduled TICK_AFTER_READ_S after a multiple of
    READ_GRID_S (the held-off LW20 reads): the tick fuses what was read then."""
    port = free_udp_port()
    cfg = parse_config({"mavlink": {"endpoint": f"udpin:127.0.0.1:{port}"},
                        "sensors": [{"id": "lw20", "kind": "laser"}]})
    app = CompanionApp(cfg, drivers={})
    ticks: list[float] = []
    step = app.core.step

    def recording(t: float) -> list:
        ticks.append(t)
        return step(t)

    app.core.step = recording  # type: ignore[method-assign]

    async def main() -> None:
        task = asyncio.create_task(app.run(MavlinkLink(cfg.mavlink.endpoint, 1, 191)))
        await asyncio.sleep(1.0)
        app.stop()
        await task

    asyncio.run(main())
    assert len(ticks) >= 6
    late = sorted((t - TICK_AFTER_READ_S) % READ_GRID_S for t in ticks[1:])
    assert late[len(late) // 2] < 0.004, late  # on time but for the loop's wake-up delay
    periods = [b - a for a, b in itertools.pairwise(ticks[1:])]
    assert sorted(periods)[len(periods) // 2] == pytest.approx(0.1, abs=0.01)
