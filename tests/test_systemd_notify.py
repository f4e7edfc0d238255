"""systemd's notify protocol from the companion (companion/systemd_notify.py, companion/app.py).

Each test stands in for systemd with a real AF_UNIX datagram socket named by
``NOTIFY_SOCKET`` (a path, or an abstract name starting with ``@``) and reads what the
companion sends: READY=1 once the guidance loop runs, WATCHDOG=1 from the loop every half
WatchdogSec (``WATCHDOG_USEC``), STATUS lines, STOPPING=1 on the way out; and none of it
while the loop is stalled.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import socket
import threading
import time
from pathlib import Path

import pytest

from companion.app import CompanionApp, MavlinkLink
from companion.config import parse_config
from companion.systemd_notify import Notifier, watchdog_interval_s
from tests.test_companion_app import OpenSky, _free_port


class FakeSystemd:
    """The manager's end: a bound datagram socket; a thread stamps each datagram on arrival."""

    def __init__(self, address: str | bytes) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.settimeout(0.05)
        self.got: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            self.got.append((time.monotonic(), data.decode()))

    def close(self) -> list[tuple[float, str]]:
        time.sleep(0.1)  # what is in flight arrives
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()
        return self.got


@pytest.fixture
def systemd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    path = tmp_path / "notify"
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    monkeypatch.setenv("WATCHDOG_USEC", "400000")  # WatchdogSec=0.4: a ping every 0.2 s
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    manager = FakeSystemd(str(path))
    yield manager
    manager.close()


def _run_app(seconds: float, stall_at_s: float | None = None, stall_s: float = 0.0) -> CompanionApp:
    """The app at 10 Hz for ``seconds``; ``core.step`` blocks ``stall_s`` once, after
    ``stall_at_s`` (a loop stuck in a blocking call)."""
    cfg = parse_config({"mavlink": {"endpoint": f"udpin:127.0.0.1:{_free_port()}"},
                        "sensors": [{"id": "lw20", "kind": "laser"}]})
    app = CompanionApp(cfg, drivers={"lw20": OpenSky()})
    if stall_at_s is not None:
        step, start = app.core.step, time.monotonic()
        stalled = []

        def slow_step(now: float):
            if not stalled and time.monotonic() - start >= stall_at_s:
                stalled.append(True)
                time.sleep(stall_s)
            return step(now)

        app.core.step = slow_step  # type: ignore[method-assign]

    async def main() -> None:
        task = asyncio.create_task(app.run(MavlinkLink(cfg.mavlink.endpoint, 1, 191)))
        await asyncio.sleep(seconds)
        app.stop()
        await task

    asyncio.run(main())
    return app


def test_a_running_app_says_ready_then_pings_from_its_loop_then_stopping(systemd, monkeypatch):
    import companion.app as app_module

    monkeypatch.setattr(app_module, "HEALTH_PERIOD_S", 0.5)  # a STATUS with each health line
    app = _run_app(1.5)
    got = [text for _, text in systemd.close()]
    # READY once the UDP transport has opened (the first tick or the next ones)
    assert got.count("READY=1") == 1 and got.index("READY=1") <= 3, got
    assert got[-1] == "STOPPING=1"
    pings = got.count("WATCHDOG=1")
    assert 5 <= pings <= 9, got  # every 0.2 s over 1.5 s, from the first tick
    assert pings == app.notifier.pings
    statuses = [t for t in got if t.startswith("STATUS=")]
    # the first health line comes at the first tick: no autopilot on this link yet
    assert len(statuses) >= 3 and statuses[0].startswith("STATUS=monitor; link ")
    assert statuses[-1] == "STATUS=monitor; link open; failsafe: no autopilot heartbeat"
    assert all("\n" not in t for t in got)


def test_a_stalled_loop_sends_no_keep_alive_so_systemd_would_restart_it(systemd):
    _run_app(2.0, stall_at_s=0.5, stall_s=0.9)
    pings = [t for t, text in systemd.close() if text == "WATCHDOG=1"]
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    assert max(gaps) >= 0.85  # the 0.4 s watchdog would have fired during the stall
    # otherwise every 2-3 ticks of 0.1 s (a ping is due 0.2 s after the last one)
    assert sorted(gaps)[len(gaps) // 2] < 0.45


def test_outside_systemd_it_sends_nothing_and_the_app_runs(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = Notifier()
    assert not notifier.enabled
    notifier.tick(0.0)
    notifier.status("x")
    notifier.stopping()
    assert notifier.pings == 0 and not notifier.ready
    app = _run_app(0.3)
    assert not app.notifier.enabled and app.notifier.pings == 0


def test_an_abstract_notify_socket_is_reached(monkeypatch):
    name = f"fixedwing-avoid-test-{os.getpid()}"
    monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    manager = FakeSystemd(b"\0" + name.encode())
    notifier = Notifier()
    for t in range(5):
        notifier.tick(float(t))
    notifier.status("engaged;\nfailsafe: none")
    got = [text for _, text in manager.close()]
    # no WatchdogSec: ready, but no keep-alives; a status stays one line
    assert got == ["READY=1", "STATUS=engaged; failsafe: none"]


def test_keep_alives_are_rate_limited_to_half_the_watchdog_interval(systemd):
    notifier = Notifier()
    assert notifier.ping_every_s == pytest.approx(0.2)
    for k in range(34):  # 1 s of loop ticks every 30 ms
        notifier.tick(k * 0.03)
    assert notifier.pings == 5  # at the ticks 0, 0.21, 0.42, 0.63, 0.84 s


def test_ready_waits_for_the_mavlink_transport(systemd):
    notifier = Notifier()
    notifier.tick(0.0, link_up=False)
    notifier.tick(0.1, link_up=False)
    assert not notifier.ready and notifier.pings == 1  # kept alive while it waits
    notifier.tick(0.3, link_up=True)
    assert notifier.ready
    assert [text for _, text in systemd.close()] == ["WATCHDOG=1", "READY=1", "WATCHDOG=1"]


@pytest.mark.parametrize(("env", "expected"), [
    ({"WATCHDOG_USEC": "3000000"}, 3.0),
    ({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "4242"}, 3.0),
    ({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "99"}, None),  # another process's
    ({"WATCHDOG_USEC": "0"}, None),
    ({"WATCHDOG_USEC": "soon"}, None),
    ({}, None),
])
def test_the_watchdog_interval_is_read_as_sd_watchdog_enabled_reads_it(env, expected):
    assert watchdog_interval_s(env, 4242) == expected
