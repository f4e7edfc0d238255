"""T-79 driver against the emulator: scans, two radars, missing EOF, garbage, replay."""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.drivers.can_frame import CanFrame
from companion.drivers.can_link import to_message
from companion.drivers.can_replay import ReplayBus
from companion.drivers.capture import CaptureWriter, read_capture
from companion.drivers.t79 import codec
from companion.drivers.t79.driver import T79Driver
from sitl.devices.t79_emulator import T79Emulator, TrueTarget
from tests.can_helpers import (
    HALF_CENTI,
    LoopbackBus,
    radar_sensor,
    take,
    unique_channel,
    virtual_bus,
    wait_for,
)

true_targets = st.lists(st.builds(
    TrueTarget, st.floats(0.5, 80.0), st.floats(-math.radians(60), math.radians(60)),
    st.floats(-55.0, 55.0), st.integers(0, 255)), max_size=12)


def _sensors(*ids: int, **kw) -> list:
    return [radar_sensor(f"t79-{n}", radar_id=n, protocol="t79", **kw) for n in ids]


def _collect(driver: T79Driver, clock, seconds: float) -> list:
    end, out = clock() + seconds, []
    while clock() < end:
        out += driver.step(0.01)
    return out


def _assert_matches(scan, truth: list[TrueTarget]) -> None:
    assert scan.ranges_m == pytest.approx([t.range_m for t in truth], abs=HALF_CENTI)
    assert scan.bearings_rad == pytest.approx([t.azimuth_rad for t in truth],
                                              abs=math.radians(0.005) + 1e-12)
    assert scan.radial_speed_mps == pytest.approx([t.radial_speed_mps for t in truth],
                                                  abs=HALF_CENTI)
    assert list(scan.snr) == [t.snr for t in truth]


@settings(max_examples=40, deadline=None)
@given(true_targets, true_targets, st.sampled_from([-1, 1]))
def test_two_radars_reproduce_emulated_targets(a: list[TrueTarget], b: list[TrueTarget],
                                               sign: int) -> None:
    with LoopbackBus() as bus:
        for n, truth in ((0, a), (1, b)):
            bus.devices.append(T79Emulator(bus, lambda t, x=truth: x, radar_id=n,
                                           azimuth_sign=sign))
        driver = T79Driver(_sensors(0, 1, azimuth_sign=sign), bus=bus, clock=bus.clock)
        driver.open()
        scans = _collect(driver, bus.clock, 0.2)
        by_sensor = {s: [x for x in scans if x.sensor_id == s] for s in ("t79-0", "t79-1")}
        assert all(len(v) >= 3 for v in by_sensor.values())
        for scan in by_sensor["t79-0"]:
            _assert_matches(scan, a)
        for scan in by_sensor["t79-1"]:
            _assert_matches(scan, b)
        assert driver.acks == 2  # both radars ack the one start command
        driver.close()


def test_virtual_bus_two_radars_negative_azimuth_and_speed() -> None:
    ch = unique_channel()
    t0 = [TrueTarget(15.2, math.radians(-10.0), -3.5, 40)]
    t1 = [TrueTarget(30.0, math.radians(12.5), 2.0, 50), TrueTarget(4.0, -0.5, -0.25, 9)]
    with virtual_bus(ch) as b0, virtual_bus(ch) as b1:
        e0 = T79Emulator(b0, lambda t: t0, radar_id=0).start()
        e1 = T79Emulator(b1, lambda t: t1, radar_id=1).start()
        driver = T79Driver(_sensors(0, 1, channel=ch))
        try:
            driver.open()
            scans = _collect(driver, driver.clock, 0.4)
            driver.close()
            stopped = wait_for(lambda: e0.mask is None and e1.mask is None)
        finally:
            driver.close()
            e0.stop()
            e1.stop()
    for sid, truth in (("t79-0", t0), ("t79-1", t1)):
        mine = [s for s in scans if s.sensor_id == sid]
        assert len(mine) >= 4
        for s in mine:
            _assert_matches(s, truth)
    assert stopped  # close() sent the stop command to both radars
    assert driver.acks >= 2


class LossyT79(T79Emulator):
    """Drops the EOF of every other scan."""

    n = 0

    def scan_frames(self, now: float) -> list[CanFrame]:
        frames = super().scan_frames(now)
        self.n += 1
        return frames[:-1] if self.n % 2 else frames


def test_missing_eof_scan_is_discarded_not_merged() -> None:
    with LoopbackBus() as bus:
        truth = [TrueTarget(10.0, 0.1, 1.0), TrueTarget(20.0, -0.1, -1.0)]
        bus.devices.append(LossyT79(bus, lambda t: truth))
        driver = T79Driver(_sensors(0), bus=bus, clock=bus.clock)
        driver.open()
        scans = _collect(driver, bus.clock, 0.5)
        assert len(scans) >= 4
        for s in scans:
            _assert_matches(s, truth)  # never 4 targets: a lost EOF does not merge two scans
        assert driver.health["t79-0"].dropped == 2 * sum(1 for n in range(1, bus.devices[0].n, 2))


def test_garbage_is_counted_per_radar_and_ack_ignored_by_scans() -> None:
    with LoopbackBus() as bus:
        truth = [TrueTarget(10.0, 0.2, 0.0)]
        bus.devices.append(T79Emulator(bus, lambda t: truth))
        driver = T79Driver(_sensors(0), bus=bus, clock=bus.clock)
        driver.open()
        bus.queue.extend([
            to_message(CanFrame(0x4A0, b"\x01\x02\x03")),  # short target -> radar 0
            to_message(CanFrame(0x100, b"\x09" + bytes(7))),  # unknown command -> link
            can.Message(arbitration_id=0x420, is_remote_frame=True, is_extended_id=False),
            to_message(CanFrame(0x101, bytes.fromhex("01ffffffffffffff"))),  # a stray ack
            to_message(CanFrame(0x4A5, bytes(8))),  # radar 5 is not configured: ignored
        ])
        scans = _collect(driver, bus.clock, 0.3)
        assert driver.health["t79-0"].malformed == 1
        assert driver.health["link"].malformed == 2
        assert driver.acks == 2
        assert len(scans) >= 4
        for s in scans:
            _assert_matches(s, truth)


def test_range_validation() -> None:
    with LoopbackBus() as bus:
        driver = T79Driver(_sensors(0, range_m=50.0), bus=bus, clock=bus.clock)
        driver.open()
        frames = [codec.encode_sof(0), *[codec.encode_target(codec.Target(0, False, i, 1, r, 0, 0))
                                         for i, r in enumerate((-100, 20, 6000, 1234))],
                  codec.encode_eof(0)]
        scans = [s for f in frames for s in driver.handle(f)]
        assert [list(s.ranges_m) for s in scans] == [[12.34]]
        h = driver.health["t79-0"]
        assert (h.malformed, h.out_of_range) == (1, 2)  # -1 m is nonsense; 0.2 m and 60 m are out


def test_empty_scan_counts_no_return() -> None:
    with LoopbackBus() as bus:
        driver = T79Driver(_sensors(0), bus=bus)
        scans = driver.handle(codec.encode_sof(0)) + driver.handle(codec.encode_eof(0))
    assert len(scans) == 1 and scans[0].ranges_m.size == 0
    assert driver.health["t79-0"].no_return == 1


def test_tracked_stream_is_requested_and_used() -> None:
    with LoopbackBus() as bus:
        truth = [TrueTarget(7.0, 0.0, 0.0)]
        emu = T79Emulator(bus, lambda t: truth)
        bus.devices.append(emu)
        driver = T79Driver(_sensors(0), bus=bus, clock=bus.clock, stream="tracked")
        driver.open()
        scans = _collect(driver, bus.clock, 0.2)
        assert emu.mask == codec.StreamMask.TRACKED
        assert scans and all(list(s.ranges_m) == [7.0] for s in scans)


def test_silent_radar_is_restarted() -> None:
    with LoopbackBus() as bus:
        emu = T79Emulator(bus, lambda t: [TrueTarget(5.0, 0.0, 0.0)])
        bus.devices.append(emu)
        driver = T79Driver(_sensors(0), bus=bus, clock=bus.clock, restart_after_s=0.5)
        driver.open()
        assert _collect(driver, bus.clock, 0.2)
        emu.mask = None  # the radar reset and stopped streaming
        assert _collect(driver, bus.clock, 0.4) == []
        assert _collect(driver, bus.clock, 0.6)  # start re-sent after 0.5 s of silence
        assert driver.health["t79-0"].reconnects == 1


def test_capture_replays_through_the_same_driver(tmp_path) -> None:
    path = tmp_path / "t79.jsonl"
    with LoopbackBus() as bus:
        bus.devices.append(T79Emulator(bus, lambda t: [TrueTarget(10.0 + t % 7, -0.3, -1.25)]))
        with CaptureWriter(path) as cap:
            live = T79Driver(_sensors(0), bus=bus, clock=bus.clock, capture=cap)
            live.open()
            flown = _collect(live, bus.clock, 0.5)
        with ReplayBus(read_capture(path)) as replay:
            again = T79Driver(_sensors(0), bus=replay, clock=replay.clock)
            again.open()
            replayed = []
            while not replay.exhausted:
                replayed += again.step(0.01)
            assert len(replayed) == len(flown) >= 9
            for a, b in zip(flown, replayed, strict=True):
                assert (a.t, list(a.ranges_m), list(a.bearings_rad)) == (
                    b.t, list(b.ranges_m), list(b.bearings_rad))


def test_async_measurements_for_the_asyncio_shell() -> None:
    ch = unique_channel()

    with virtual_bus(ch) as bus:
        emu = T79Emulator(bus, lambda t: [TrueTarget(8.0, 0.0, 0.0)]).start()
        try:
            scans = take(T79Driver(_sensors(0, channel=ch)).measurements(), 3)
            stopped = wait_for(lambda: emu.mask is None)
        finally:
            emu.stop()
    assert [list(s.ranges_m) for s in scans] == [[8.0]] * 3
    assert stopped  # the worker's exit stopped the radar
