"""µSharp driver against the hub emulator: ranges, no-return, garbage, handshake, replay."""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.drivers.can_frame import CanFrame
from companion.drivers.can_link import to_message
from companion.drivers.can_replay import ReplayBus
from companion.drivers.capture import CaptureWriter, read_capture
from companion.drivers.usharp import codec
from companion.drivers.usharp.driver import UsharpDriver, UsharpTiming, snr_byte_to_db
from companion.errors import DriverConfigError
from companion.measurement import Scan
from sitl.devices.usharp_emulator import UsharpHubEmulator
from tests.can_helpers import (
    HALF_CENTI,
    LoopbackBus,
    radar_sensor,
    take,
    unique_channel,
    virtual_bus,
)

FAST = UsharpTiming(init_wait_s=0.0, led_wait_s=0.0)


@contextmanager
def _loopback(truth: dict[int, list[float]], present: list[int], sectors: tuple[int, ...],
              **kw) -> Iterator[tuple[UsharpDriver, LoopbackBus]]:
    """An opened driver on a hub emulator; the bus is shut down on exit."""
    with LoopbackBus() as bus:
        bus.devices.append(UsharpHubEmulator(bus, lambda t: truth, present=present))
        driver = UsharpDriver(radar_sensor(**kw), bus=bus, clock=bus.clock, sleep=lambda s: None,
                              timing=FAST, sectors=sectors)
        driver.open()
        yield driver, bus


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.integers(0, 7), st.lists(st.floats(0.5, 50.0), max_size=5),
                       min_size=1))
def test_driver_reproduces_emulated_ranges_within_1cm(truth: dict[int, list[float]]) -> None:
    sectors = tuple(sorted(truth))
    with _loopback(truth, list(sectors), sectors) as (driver, _):
        cycle = driver.poll()
        for sector in sectors:
            bearing = codec.sector_bearing_rad(sector)
            got = [r for r in cycle.returns if r.bearing_rad == bearing]
            if truth[sector]:
                assert [r.range_m for r in got] == pytest.approx(sorted(truth[sector]),
                                                                 abs=HALF_CENTI)
            else:
                assert [r.range_m for r in got] == [None]
        assert len(cycle.scan.ranges_m) == len(cycle.returns)
        assert driver.health["radar0"].no_return == sum(not v for v in truth.values())


def test_virtual_bus_end_to_end_with_handshake() -> None:
    ch = unique_channel()
    truth = {0: [12.345, 3.21], 6: [7.5]}
    with virtual_bus(ch) as hub_bus:
        hub = UsharpHubEmulator(hub_bus, lambda t: truth, present=[0, 6]).start()
        driver = UsharpDriver(radar_sensor(channel=ch, rate_hz=10.0), timing=FAST, sectors=(0, 6))
        try:
            driver.open()
            assert driver.initialise()
            assert driver.state_codes == (1, 0, 0, 0, 0, 0, 1, 0)
            cycles = [driver.poll() for _ in range(3)]
        finally:
            driver.close()
            hub.stop()
    for c in cycles:
        assert [(r.range_m, r.bearing_rad) for r in c.returns] == [
            (3.21, 0.0), (12.34, 0.0), (7.5, math.pi / 2)]  # 12.345 m -> 1234 cm on the wire
        assert all(r.sigma_bearing_rad == pytest.approx(math.radians(45) / math.sqrt(12))
                   for r in c.returns)
        assert c.returns[0].snr == 0xB8
    assert [f.arbitration_id for f in hub.received][:4] == [
        codec.Command.INIT, codec.Command.CHECK_LED, codec.Command.REQ_STATE,
        codec.Command.REQ_DATA]
    assert driver.health["radar0"].frames == 1 + 3 * 4 and driver.health["radar0"].malformed == 0


def test_led_wait_is_honoured_and_configurable() -> None:
    ch = unique_channel()
    with virtual_bus(ch) as hub_bus:
        hub = UsharpHubEmulator(hub_bus, lambda t: {}, present=[0], mute_after_led_s=0.2).start()
        try:
            impatient = UsharpDriver(radar_sensor(channel=ch, rate_hz=10.0), timing=FAST)
            impatient.open()
            assert not impatient.initialise()  # REQ_STATE lands while the hub blinks
            impatient.close()
            patient = UsharpDriver(radar_sensor(channel=ch, rate_hz=10.0),
                                   timing=UsharpTiming(led_wait_s=0.5, state_timeout_s=0.2))
            patient.open()
            assert patient.initialise()
            patient.close()
        finally:
            hub.stop()


def test_garbage_frames_are_counted_and_skipped() -> None:
    ch = unique_channel()
    with virtual_bus(ch) as hub_bus, virtual_bus(ch) as noise:
        hub = UsharpHubEmulator(hub_bus, lambda t: {0: [10.0]}, present=[0]).start()
        driver = UsharpDriver(radar_sensor(channel=ch, rate_hz=10.0), timing=FAST)
        driver.open()
        try:
            for frame in (CanFrame(0x155AA500, b"\x01\x02", True),  # short data frame
                          CanFrame(0x155AA5A0, bytes(8), True),  # no such sector
                          CanFrame(0x155AA555, b"", True)):  # empty state
                noise.send(to_message(frame))
            noise.send(can.Message(arbitration_id=0x155AA501, is_extended_id=True,
                                   is_remote_frame=True, dlc=8))
            noise.send(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))
            cycles = [driver.poll() for _ in range(2)]
        finally:
            driver.close()
            hub.stop()
    # the foreign 0x123 frame is not ours, not malformed
    assert driver.health["radar0"].malformed == 4
    assert all([r.range_m for r in c.returns] == [10.0] for c in cycles)


def test_absent_radar_emits_nothing_and_unpolled_sector_is_recorded() -> None:
    with _loopback({0: [5.0], 4: [6.0]}, present=[0, 4], sectors=(0, 1)) as (driver, _):
        cycle = driver.poll()
        assert [r.range_m for r in cycle.returns] == [5.0]  # sector 1 has no radar: no data
        assert cycle.scan.meta["sectors_missing"] == 1.0
        assert driver.unexpected_sectors == {4} and driver.health["radar0"].dropped == 2


def test_out_of_range_distance_becomes_no_return() -> None:
    with _loopback({0: [40.0]}, present=[0], sectors=(0,), range_m=30.0) as (driver, _):
        cycle = driver.poll()
        assert [r.range_m for r in cycle.returns] == [None]
        assert math.isnan(cycle.scan.ranges_m[0])
        assert driver.health["radar0"].out_of_range == 1 and driver.health["radar0"].no_return == 1


def test_no_frame_fill_0xffff_is_no_return() -> None:
    with LoopbackBus() as bus:
        driver = UsharpDriver(radar_sensor(), bus=bus, clock=bus.clock, timing=FAST)
        driver.open()
        f1, f2 = codec.encode_sector(0, [0xFFFF, 0xFFFF, 0xFFFF, 0xFFFF, 0xFFFF], [0xFF] * 5)
        bus.queue.extend([to_message(f1), to_message(f2)])
        assert [r.range_m for r in driver.poll().returns] == [None]


def test_snr_scales() -> None:
    assert snr_byte_to_db(0xB8) == pytest.approx(25.05, abs=0.01)  # docs/protocols.md §2.6
    with LoopbackBus() as bus, pytest.raises(DriverConfigError, match="snr_scale"):
        UsharpDriver(radar_sensor(), bus=bus, snr_scale="dB")


def test_capture_replays_through_the_same_driver(tmp_path) -> None:
    path = tmp_path / "usharp.jsonl"
    truth = {0: [12.0, 30.0], 1: [2.5]}
    with LoopbackBus() as bus:
        bus.devices.append(UsharpHubEmulator(bus, lambda t: {k: [r + 0.01 * t for r in v]
                                                             for k, v in truth.items()}))
        with CaptureWriter(path) as cap:
            live = UsharpDriver(radar_sensor(), bus=bus, clock=bus.clock, timing=FAST,
                                sectors=(0, 1), capture=cap, sleep=lambda s: None)
            live.open()
            live.initialise()
            flown = [live.poll().returns for _ in range(5)]
        with ReplayBus(read_capture(path)) as replay:
            again = UsharpDriver(radar_sensor(), bus=replay, clock=replay.clock, timing=FAST,
                                 sectors=(0, 1), sleep=lambda s: None)
            again.open()
            assert again.initialise()
            replayed = [again.poll().returns for _ in range(5)]
            assert replayed == flown
            assert replay.exhausted


def test_run_loop_survives_a_failing_transport() -> None:
    class Flaky(LoopbackBus):
        fails = 2

        def recv(self, timeout=None):
            if self.fails:
                self.fails -= 1
                raise can.CanOperationError("adapter unplugged")
            return super().recv(timeout)

    with Flaky() as bus:
        bus.devices.append(UsharpHubEmulator(bus, lambda t: {0: [9.0]}, present=[0]))
        driver = UsharpDriver(radar_sensor(), bus=bus, clock=bus.clock, timing=FAST)
        driver.link.reopen_delay_s = 0.0
        seen: list = []
        driver.run(seen.append, stop=lambda: len(seen) >= 4, initialise=False)
        assert driver.health["radar0"].reconnects == 2
        assert list(seen[-1].ranges_m) == [9.0]


def test_async_measurements_for_the_asyncio_shell() -> None:
    ch = unique_channel()

    with virtual_bus(ch) as hub_bus:
        hub = UsharpHubEmulator(hub_bus, lambda t: {0: [4.2]}, present=[0]).start()
        try:
            driver = UsharpDriver(radar_sensor(channel=ch, rate_hz=10.0), timing=FAST)
            scans = take(driver.measurements(), 3)
        finally:
            hub.stop()
    assert [list(s.ranges_m) for s in scans] == [[4.2]] * 3
    assert all(isinstance(s, Scan) and s.sensor_id == "radar0" for s in scans)
    assert driver.link.bus is None  # leaving the loop stopped the worker and closed the bus
