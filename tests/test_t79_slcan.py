"""T-79 driver over python-can's real ``slcan`` interface, emulator in another process."""

from __future__ import annotations

import math

import pytest

from companion.drivers.t79.driver import T79Driver
from tests.can_helpers import radar_sensor, slcan_emulator_process


@pytest.mark.slow
def test_two_t79s_over_slcan_pty_across_processes() -> None:
    with slcan_emulator_process("t79", "--radar-id", "0", "--radar-id", "1",
                                "--target", "0:15.2:-10:-3.5", "--target", "1:30.01:12.5:2",
                                "--target", "1:4:-59.99:-0.01") as path:
        sensors = [radar_sensor(f"t{n}", interface="slcan", channel=path, radar_id=n,
                                protocol="t79")
                   for n in (0, 1)]
        driver = T79Driver(sensors, bus_kwargs={"sleep_after_open": 0.0})
        driver.open()
        scans = []
        try:
            end = driver.clock() + 1.0
            while driver.clock() < end:
                scans += driver.step(0.05)
        finally:
            driver.close()
    expect = {"t0": [(15.2, -10.0, -3.5)], "t1": [(30.01, 12.5, 2.0), (4.0, -59.99, -0.01)]}
    for sid, truth in expect.items():
        mine = [s for s in scans if s.sensor_id == sid]
        assert len(mine) >= 10  # 20 Hz for ~1 s
        for s in mine:
            r, az, v = zip(*truth, strict=True)
            assert list(s.ranges_m) == pytest.approx(r, abs=1e-9)
            assert [math.degrees(b) for b in s.bearings_rad] == pytest.approx(az, abs=1e-9)
            assert list(s.radial_speed_mps) == pytest.approx(v, abs=1e-9)
    assert driver.health["link"].malformed == 0
