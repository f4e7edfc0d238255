"""LW20 driver end to end through a real pseudo-terminal against the emulator.

Each test runs the flight driver (pyserial-asyncio-fast on the pty slave) against
``LW20PtyEmulator`` and checks the driver reproduces, in order, every distance the
emulator put on the wire, to the wire's 0.01 m resolution, with no-return as None. Each
takes 1-3 s, so they stay in the lean tier.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from companion import cli
from companion.drivers.capture import CaptureWriter, ReplaySerialLink, read_capture
from companion.drivers.lw20.driver import LW20Driver, LW20Settings, Measurement
from companion.measurement import Return, Scan
from sitl.devices.lw20_emulator import LW20Device, LW20PtyEmulator

RESOLUTION = 0.005 + 1e-9  # values go on the wire with 2 decimals


def ranges() -> Callable[[float, float], float | None]:
    """A deterministic sequence of true ranges with a no-return every 7th and one beyond
    the 100 m range every 11th sample."""
    counter = itertools.count()

    def true_range(_t: float, _bearing: float) -> float | None:
        k = next(counter)
        if k % 7 == 6:
            return None
        if k % 11 == 10:
            return 150.0
        return 0.3 + (k * 7.313) % 99.0
    return true_range


@pytest.fixture
def link(tmp_path: Path) -> Path:
    return tmp_path / "ttyLW20"


def settings(link: Path, **kw: object) -> LW20Settings:
    base: dict[str, object] = {"sensor_id": "lw20", "sigma_range_m": 0.07,
                               "sigma_bearing_rad": 0.001, "port": str(link), "rate_hz": 100.0,
                               "poll_hz": 60.0, "reply_timeout_s": 0.15,
                               "reopen_interval_s": 0.05}
    return LW20Settings(**{**base, **kw})  # type: ignore[arg-type]


@pytest.fixture
def emulator(link: Path, request: pytest.FixtureRequest) -> Iterator[LW20PtyEmulator]:
    device = LW20Device(ranges(), **getattr(request, "param", {}))
    emu = LW20PtyEmulator(link, device).start()
    try:
        yield emu
    finally:
        emu.stop()


async def collect(driver: LW20Driver, until: Callable[[list[Measurement]], bool],
                  timeout: float = 5.0, during: Callable[[list[Measurement]], None] | None = None
                  ) -> list[Measurement]:
    """Measurements until ``until(got)`` holds; ``during`` may act on the link meanwhile."""
    got: list[Measurement] = []

    async def consume() -> None:
        async for m in driver.measurements():
            got.append(m)
            if during is not None:
                during(got)
            if until(got):
                return
    await asyncio.wait_for(consume(), timeout)
    return got


def assert_reproduces(got: list[Measurement], sent: list[tuple[float, float, float | None]],
                      minimum: int = 30) -> None:
    returns = [m for m in got if isinstance(m, Return)]
    assert len(returns) >= minimum
    assert len(returns) <= len(sent)
    for r, (_t, _b, true) in zip(returns, sent, strict=False):
        if true is None:
            assert r.range_m is None
        else:
            assert r.range_m is not None and abs(r.range_m - true) <= RESOLUTION
    assert any(r.range_m is None for r in returns) and any(r.range_m for r in returns)


def enough(n: int) -> Callable[[list[Measurement]], bool]:
    return lambda got: len(got) >= n


@pytest.mark.parametrize(("protocol", "mode"), [
    ("mmi", "legacy"), ("mmi", "poll"), ("mmi", "stream"), ("lwnx", "stream"),
])
def test_driver_reproduces_emulated_ranges(emulator: LW20PtyEmulator, link: Path,
                                           protocol: str, mode: str) -> None:
    driver = LW20Driver(settings(link, protocol=protocol, mmi_mode=mode), clock=time.monotonic)
    got = asyncio.run(collect(driver, enough(40)))
    assert_reproduces(got, emulator.device.sent)
    assert driver.product and driver.product.startswith("LW20")
    h = driver.health["lw20"]
    assert h.malformed == 0 and h.reconnects == 0 and h.frames >= 40
    assert h.no_return >= 5  # both the None and the beyond-range samples
    if mode in ("stream", "poll"):
        assert driver.rate_code == (4 if protocol == "mmi" else 5)  # 97 Hz in either table
        rate = emulator.device.mmi_rate_table if protocol == "mmi" else \
            emulator.device.lwnx_rate_table
        assert rate[driver.rate_code] == 97.0


@pytest.mark.parametrize("emulator", [{"servo_sign": -1, "scan_step_deg": 5.0}], indirect=True)
def test_servo_scan_becomes_scans(emulator: LW20PtyEmulator, link: Path) -> None:
    driver = LW20Driver(settings(link, mmi_mode="scan", scan_low_deg=-30, scan_high_deg=30,
                                 scan_angle_sign=-1), clock=time.monotonic)
    got = asyncio.run(collect(driver, lambda g: len(g) >= 3))
    scans = [m for m in got if isinstance(m, Scan)]
    assert len(scans) == 3
    sent = emulator.device.sent
    i = 0
    for scan in scans:
        assert len(scan.ranges_m) >= 10
        for bearing, r in zip(scan.bearings_rad, scan.ranges_m, strict=True):
            _t, true_bearing, true = sent[i]
            assert bearing == pytest.approx(true_bearing, abs=1e-9)
            if true is None:
                assert math.isnan(r)
            else:
                assert abs(r - true) <= RESOLUTION
            i += 1
    assert max(abs(b) for s in scans for b in s.bearings_rad) == pytest.approx(math.radians(30))
    assert emulator.device.settings["SFL"] == "-30" and emulator.device.settings["SFH"] == "30"


@pytest.mark.parametrize(("protocol", "garbage"), [
    ("mmi", b"\x00\xfe\xff\x13\x80"),
    ("lwnx", b"\xaa\x41\x01\x1e\x05\x00"),  # a false start: truncated write-stream packet
    ("lwnx", b"\xaa\x00\x00\xff\x80"),  # a false start with an impossible length
])
def test_garbage_between_frames_is_skipped_and_counted(link: Path, protocol: str,
                                                       garbage: bytes) -> None:
    device = LW20Device(ranges(), banner=b"", garbage=garbage, garbage_every=4)
    with LW20PtyEmulator(link, device):
        driver = LW20Driver(settings(link, protocol=protocol, mmi_mode="stream"),
                            clock=time.monotonic)
        got = asyncio.run(collect(driver, enough(60)))
        assert_reproduces(got, device.sent, minimum=60)
        assert device.garbage_sent >= 14
        # every injected run is counted once; the last one may still be in flight
        assert device.garbage_sent - 1 <= driver.health["lw20"].malformed <= device.garbage_sent


def test_unplug_and_replug_recovers_without_restart(emulator: LW20PtyEmulator,
                                                    link: Path) -> None:
    driver = LW20Driver(settings(link, mmi_mode="stream"), clock=time.monotonic)
    marks: dict[str, int] = {}

    def unplug_then_replug(got: list[Measurement]) -> None:
        if len(got) == 20:
            emulator.unplug()
            assert not link.exists()
            asyncio.get_running_loop().call_later(0.4, replug, len(got))

    def replug(n: int) -> None:
        marks["got"], marks["sent"] = n, len(emulator.device.sent)
        emulator.replug()

    got = asyncio.run(collect(driver, lambda g: "got" in marks and len(g) >= marks["got"] + 30,
                              during=unplug_then_replug))
    assert driver.health["lw20"].reconnects >= 1
    assert_reproduces(got[marks["got"]:], emulator.device.sent[marks["sent"]:])


@pytest.mark.parametrize("stall_s", [0.0, 0.45])
def test_silence_triggers_reinitialisation(emulator: LW20PtyEmulator, link: Path,
                                           stall_s: float) -> None:
    """WHY counts of *samples sent*, not of measurements or wall times: under CPU load the
    driver reads the pty in bursts, so when the 20th measurement is consumed dozens of
    samples the unit sent before it rebooted may still be unread (seen: 40, which filled a
    fixed count of 60 with no re-initialisation at all). Everything is split at the number
    of samples on the wire when the unit rebooted, and the test waits, bounded, for 30
    measurements of samples sent after it. ``stall_s`` blocks the event loop once before
    the reboot, as a loaded CPU does, so that backlog is there on every run."""
    silence_s = 0.5
    driver = LW20Driver(settings(link, mmi_mode="stream", silence_s=silence_s),
                        clock=time.monotonic)
    marks: dict[str, int] = {}

    def reboot(got: list[Measurement]) -> None:
        if len(got) == 5:
            time.sleep(stall_s)  # ~44 samples pile up in the pty meanwhile
        if len(got) == 20:
            emulator.power_cycle()  # the unit reboots: streams stop until re-selected
            marks["sent"] = len(emulator.device.sent)  # nothing more until re-selected

    got = asyncio.run(collect(driver, lambda g: "sent" in marks and len(g) >= marks["sent"] + 30,
                              timeout=10.0, during=reboot))
    assert driver.health["lw20"].reconnects >= 1
    assert emulator.device.state == "mmi" and emulator.device.streams
    k, sent = marks["sent"], emulator.device.sent
    assert_reproduces(got[:k], sent[:k], minimum=20)  # every sample from before the reboot
    # silent until re-initialised: nothing for silence_s after the last pre-reboot sample
    assert got[k].t - got[k - 1].t > silence_s
    assert_reproduces(got[k:], sent[k:])


@pytest.mark.parametrize("protocol", ["mmi", "lwnx"])
def test_capture_then_replay_gives_the_same_measurements(emulator: LW20PtyEmulator, link: Path,
                                                         tmp_path: Path, protocol: str) -> None:
    path = tmp_path / "lw20.jsonl"
    with CaptureWriter(path) as capture:
        live = LW20Driver(settings(link, protocol=protocol, mmi_mode="stream"),
                          clock=time.monotonic, capture=capture)
        original = asyncio.run(collect(live, enough(40)))
    records = read_capture(path)
    assert {r.dir for r in records} == {"rx", "tx"}
    replay = ReplaySerialLink(records)
    again = LW20Driver(settings(link, protocol=protocol, mmi_mode="stream"),
                       clock=replay.clock, opener=replay.open)
    replayed = asyncio.run(collect(again, lambda _g: False))  # runs to the end of the capture
    assert len(replayed) >= len(original)
    assert replayed[: len(original)] == original
    assert again.health["lw20"].frames == len(replayed)


def test_probe_cli_prints_readings_and_health(emulator: LW20PtyEmulator, link: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli.main(["probe", "lw20", "--port", str(link), "--protocol", "lwnx",
                   "--rate-hz", "97", "--seconds", "1.5", "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    assert rc == 0
    assert summary["product"] == "LW20" and summary["rate_code"] == 5
    assert summary["frames"] >= 50 and summary["malformed"] <= 1  # the banner, in LWNX
    assert any(line.startswith("health ") for line in out)
    assert any("range=" in line for line in out)


def test_probe_cli_fails_clearly_without_a_device(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli.main(["probe", "lw20", "--port", str(tmp_path / "nothing"), "--seconds", "0.3"])
    assert rc == 1
    assert "the port does not exist" in capsys.readouterr().err
