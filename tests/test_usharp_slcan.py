"""µSharp driver over python-can's real ``slcan`` interface on a pty (LAWICEL ASCII)."""

from __future__ import annotations

import math

import pytest
import serial

from companion.drivers.usharp.driver import UsharpDriver, UsharpTiming
from sitl.devices.slcan_pty import SlcanPtyEndpoint
from sitl.devices.usharp_emulator import UsharpHubEmulator
from tests.can_helpers import radar_sensor, slcan_emulator_process

FAST = UsharpTiming(init_wait_s=0.0, led_wait_s=0.0, state_timeout_s=0.5)
SLCAN = {"sleep_after_open": 0.0}  # python-can waits 2 s for Arduino-style adapters


def _drive(path: str, sectors: tuple[int, ...]) -> tuple[UsharpDriver, list]:
    driver = UsharpDriver(radar_sensor(interface="slcan", channel=path, rate_hz=20.0),
                          timing=FAST, sectors=sectors, bus_kwargs=SLCAN)
    driver.open()
    try:
        assert driver.initialise()
        cycles = [driver.poll() for _ in range(4)]
    finally:
        driver.close()
    return driver, cycles


def test_slcan_pty_in_process() -> None:
    endpoint = SlcanPtyEndpoint()
    hub = UsharpHubEmulator(endpoint, lambda t: {0: [12.34, 20.0], 2: [0.57]},
                            present=[0, 2]).start()
    try:
        driver, cycles = _drive(endpoint.slave_path, (0, 2))
    finally:
        hub.stop()
        endpoint.shutdown()
    assert endpoint.commands[:3] == [b"C", b"S6", b""]  # python-can sets 500 kbit/s, then O
    assert b"O" in endpoint.commands
    for c in cycles[1:]:
        assert [r.range_m for r in c.returns] == [12.34, 20.0, 0.57]
    assert driver.state_codes == (1, 0, 1, 0, 0, 0, 0, 0)
    assert driver.health["radar0"].malformed == 0


@pytest.mark.slow
def test_slcan_pty_across_processes() -> None:
    with slcan_emulator_process("usharp", "--range", "0:12.34", "--range", "0:49.99",
                                "--range", "1:3.07", "--present", "0,1") as path:
        driver, cycles = _drive(path, (0, 1))
    for c in cycles[1:]:
        assert [r.range_m for r in c.returns] == [12.34, 49.99, 3.07]
        assert [r.bearing_rad for r in c.returns] == pytest.approx([0.0, 0.0, -math.pi / 4])
    assert driver.state_codes == (1, 1, 0, 0, 0, 0, 0, 0)


def test_slcan_endpoint_speaks_lawicel() -> None:
    endpoint = SlcanPtyEndpoint()
    port = serial.Serial(endpoint.slave_path, timeout=0.5)
    try:
        port.write(b"T0155BB010\r")  # before O: the adapter is closed -> error bell
        assert endpoint.recv(timeout=0.1) is None
        assert port.read(1) == b"\a"
        port.write(b"S6\rO\rT0155BB010\rTXYZ\rt1233AABBCC\r")
        got = [endpoint.recv(timeout=0.5), endpoint.recv(timeout=0.5)]
        assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [
            (0x0155BB01, True, b""), (0x123, False, b"\xaa\xbb\xcc")]
        assert port.read(7) == b"\r\rZ\r\az\r"  # ok, ok, frame ack, bad line, frame ack
        endpoint.send(got[1])
        assert port.read_until(b"\r") == b"t1233AABBCC\r"
    finally:
        port.close()
        endpoint.shutdown()
