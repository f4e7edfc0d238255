"""Tier 2's devices: every layout sensor is its emulator read by the companion's real driver.

Short flights (3 s of JSBSim) towards a 10 m obstacle 150 m north: what reaches the core
is what the driver decoded from the emulator's bytes or CAN frames, at the device's rate,
with the truth's range (to the wire resolution).
"""

from __future__ import annotations

import pytest

from companion.config import Config, parse_config
from companion.errors import DriverConfigError
from companion.measurement import Return, Scan
from sitl.fastsim.world import Circle
from sitl.inprocess import Flight, LayoutError, MemoryBus, check_layout, north_mission

MISSION = north_mission((1000.0,))
AHEAD = (Circle(0.0, 150.0, 10.0),)
TOLERANCE_M = 2.0  # the clearance is sampled every guidance tick: 0.1 s = 1.5 m at 15 m/s
BASE = {"airframe": {"speed_mps": 15, "max_yaw_rate_dps": 20, "max_roll_deg": 45},
        "avoidance": {"r_c_m": 8, "r_s_m": 15, "r_a_m": 60, "look_ahead_s": 10},
        "mavlink": {"guidance_rate_hz": 10}}


def _cfg(sensor: dict) -> Config:
    return parse_config({**BASE, "sensors": [sensor]})


def _fly(cfg: Config, seconds: float = 3.0) -> tuple[Flight, list[tuple[object, float]]]:
    seen: list[tuple[object, float]] = []
    with Flight(cfg, MISSION, AHEAD) as flight:
        deliver = flight.core.on_measurement
        flight.core.on_measurement = lambda m, t: (seen.append((m, flight.min_clearance_m)),
                                                   deliver(m, t))
        flight.fly(seconds)
    return flight, seen


def test_a_laser_is_the_lw20_emulator_read_by_the_lw20_driver_after_its_handshake():
    flight, seen = _fly(_cfg({"id": "lw20", "kind": "laser", "range_m": 100}))
    driver = flight.devices[0].driver
    assert driver.product == "LW20,1.6.4,12" and driver.rate_code is not None  # ?P, #LM read
    assert seen and all(isinstance(m, Return) and m.sensor_id == "lw20" for m, _ in seen)
    assert abs(len(seen) - 20 * 3.0) <= 12  # polled at 20 Hz once the handshake is done
    hits = [(m, c) for m, c in seen if m.range_m is not None]
    assert hits, "the obstacle came within 100 m"
    m, clearance = hits[-1]
    assert abs(m.range_m - clearance) < TOLERANCE_M
    assert driver.counters.malformed == 0


def test_a_usharp_hub_is_polled_by_the_usharp_driver():
    flight, seen = _fly(_cfg({"id": "hub", "kind": "radar", "range_m": 50, "fov_deg": 45,
                              "rate_hz": 20, "transport": {"kind": "can", "protocol": "usharp"}}),
                        seconds=8.0)
    assert all(isinstance(m, Scan) and m.sensor_id == "hub" for m, _ in seen)
    # polled on the 50 Hz autopilot ticks: a 0.05 s window closes on the first tick after it
    assert 16.0 * 8.0 < len(seen) <= 20 * 8.0
    hits = [(m, c) for m, c in seen if m.ranges_m.size and m.ranges_m[0] == m.ranges_m[0]]
    assert hits, "the obstacle came within 50 m"
    m, clearance = hits[-1]
    assert abs(m.ranges_m[0] - clearance) < TOLERANCE_M and m.bearings_rad[0] == 0.0  # sector 0
    assert flight.devices[0].driver.counters.malformed == 0


def test_memory_bus_recv_never_blocks_and_delivers_in_order():
    import can

    a, b = MemoryBus.pair()
    assert b.recv(5.0) is None  # returns at once
    for i in range(3):
        a.send(can.Message(arbitration_id=0x100 + i, data=b"", is_extended_id=False))
    assert [b.recv(0).arbitration_id for _ in range(3)] == [0x100, 0x101, 0x102]
    assert b.recv(0) is None
    a.shutdown()
    b.shutdown()


def test_a_layout_sensor_on_the_wrong_transport_is_refused():
    cfg = _cfg({"id": "r", "kind": "radar",
                "transport": {"kind": "serial", "port": "/dev/x", "protocol": "mmi"}})
    with pytest.raises(LayoutError, match="cannot use protocol 'mmi'"):
        check_layout(cfg)


def test_a_registered_device_without_an_emulator_is_refused(monkeypatch):
    from companion.drivers import base

    monkeypatch.setitem(base.BACKENDS, "acme", base.Backend(
        "x:Y", base.CanTransport, ("radar",)))
    cfg = _cfg({"id": "r", "kind": "radar", "transport": {"kind": "can", "protocol": "acme"}})
    with pytest.raises(LayoutError, match="no emulator for protocol 'acme'"):
        check_layout(cfg)
    assert issubclass(LayoutError, ValueError) and not issubclass(LayoutError, DriverConfigError)
