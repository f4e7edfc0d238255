"""The one driver contract, the registry, and driver time stamps carried into fusion."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Sequence
from dataclasses import replace

import numpy as np
import pytest
import yaml

from companion.app import build_drivers
from companion.batch import EgoBatch
from companion.config import CanTransport, Config, SensorConfig, SerialTransport, parse_config
from companion.drivers import base
from companion.drivers.base import AsyncClosing, Backend, SensorDriver, snapshot
from companion.drivers.health import DriverHealth
from companion.drivers.lw20.driver import LW20Driver
from companion.drivers.t79.driver import T79Driver
from companion.drivers.usharp.driver import UsharpDriver
from companion.errors import ConfigError, DriverConfigError, ProtocolError
from companion.fusion.pipeline import fusion_step, init_tracker
from companion.measurement import Return
from companion.sensor_inbox import SensorInbox
from sitl.devices.t79_emulator import T79Emulator, TrueTarget
from tests.can_helpers import radar_sensor, unique_channel, virtual_bus, wait_for

# ----------------------------------------------------------------- the worked example
# docs/drivers.md "Adding a device": a hypothetical serial altimeter, one backend class...


class AltimeterDriver(AsyncClosing):
    """Reads ``"<metres>\\n"`` lines; here from a list instead of a port, to stay small."""

    def __init__(self, sensor: SensorConfig, lines: Sequence[bytes]) -> None:
        self.sensor, self.lines = sensor, lines
        self.counters = DriverHealth()
        self.closed = False

    @classmethod
    def from_sensors(cls, sensors: Sequence[SensorConfig]) -> AltimeterDriver:
        (sensor,) = sensors
        return cls(sensor, [b"12.5\n", b"oops\n", b"7.25\n"])

    @property
    def health(self) -> dict[str, DriverHealth]:
        return {self.sensor.id: self.counters}

    async def measurements(self) -> AsyncIterator[Return]:
        for t, line in enumerate(self.lines):
            try:
                r = float(line)
            except ValueError:
                self.counters.mark_malformed()
                continue
            self.counters.mark_frame(float(t))
            yield Return(self.sensor.id, float(t), r, sigma_range_m=0.05)

    async def aclose(self) -> None:
        self.closed = True


@pytest.fixture
def altimeter_registered():
    # ...and one registry line (in a test, registered for the test only)
    base.register("altx", Backend(AltimeterDriver, SerialTransport, ("laser",)))
    yield
    base.unregister("altx")


def _altimeter_config() -> Config:
    # the layout names the new protocol in YAML like any built-in one
    return parse_config(yaml.safe_load("""
sensors:
  - id: alt
    kind: laser
    transport: {kind: serial, port: /dev/ttyS3, protocol: altx}
"""))


def test_a_new_device_is_one_backend_and_one_registry_line(altimeter_registered) -> None:
    drivers = build_drivers(_altimeter_config())
    assert list(drivers) == ["alt"]
    driver = drivers["alt"]
    assert isinstance(driver, AltimeterDriver) and isinstance(driver, SensorDriver)

    async def read() -> list[Return]:
        async with driver:
            return [m async for m in driver.measurements()]

    got = asyncio.run(read())
    assert [m.range_m for m in got] == [12.5, 7.25]
    assert snapshot(driver, 2.0)["alt"]["malformed"] == 1
    assert driver.closed  # `async with` closed it


def test_without_its_registry_line_the_protocol_is_refused_naming_the_key() -> None:
    with pytest.raises(ConfigError) as err:
        build_drivers(_altimeter_config())
    assert err.value.key == "sensors[0].transport.protocol"
    assert "mmi" in str(err.value) and "t79" in str(err.value)


def test_registry_refuses_duplicates_and_names_the_known_protocols() -> None:
    with pytest.raises(DriverConfigError, match="already registered"):
        base.register("t79", base.lookup("t79"))
    with pytest.raises(DriverConfigError, match="lwnx, mmi, t79, usharp"):
        base.lookup("sonar")


def test_transport_must_fit_the_backend_and_the_kind() -> None:
    cfg = parse_config({"sensors": [{"id": "r", "kind": "radar"}]})
    serial_radar = replace(cfg.sensors[0], transport=SerialTransport(port="/dev/x"))
    with pytest.raises(ConfigError) as err:
        build_drivers(replace(cfg, sensors=(serial_radar,)))
    assert err.value.key == "sensors[0].transport.protocol"  # mmi drives a laser, not a radar
    laser = parse_config({"sensors": [{"id": "l", "kind": "laser"}]}).sensors[0]
    can_laser = replace(laser, transport=CanTransport(protocol="usharp"))
    with pytest.raises(ConfigError) as err:
        build_drivers(replace(cfg, sensors=(can_laser,)))
    assert err.value.key == "sensors[0].transport.protocol"
    no_port = replace(laser, transport=SerialTransport(port=""))
    with pytest.raises(ConfigError) as err:
        build_drivers(replace(cfg, sensors=(no_port,)))
    assert err.value.key == "sensors[0].transport.port"


def test_every_registered_driver_keeps_the_contract() -> None:
    drivers = build_drivers(parse_config({"sensors": [
        {"id": "l", "kind": "laser", "transport": {"kind": "serial", "port": "/dev/ttyS9",
                                                   "protocol": "lwnx"}},
        {"id": "u", "kind": "radar", "transport": {"kind": "can", "protocol": "usharp"}},
        {"id": "a", "kind": "radar", "transport": {"kind": "can", "protocol": "t79"}},
        {"id": "b", "kind": "radar", "transport": {"kind": "can", "protocol": "t79",
                                                   "radar_id": 1}}]}))
    assert {n: type(d) for n, d in drivers.items()} == {
        "l": LW20Driver, "u": UsharpDriver, "t79@socketcan:can0": T79Driver}
    for d in drivers.values():
        assert isinstance(d, SensorDriver)
        assert all(isinstance(h, DriverHealth) for h in d.health.values())
        asyncio.run(d.aclose())  # closing a never-opened driver is a no-op
    assert sorted(drivers["t79@socketcan:can0"].health) == ["a", "b", "link"]


def test_codec_errors_are_protocol_errors_and_still_value_errors() -> None:
    from companion.drivers.can_frame import CanFrameError
    from companion.drivers.capture import CaptureError
    from companion.drivers.lw20.lwnx import LwnxError
    from companion.drivers.lw20.mmi import MmiError
    from companion.drivers.t79.codec import T79FrameError
    from companion.drivers.usharp.codec import UsharpFrameError

    for cls in (MmiError, LwnxError, CanFrameError, T79FrameError, UsharpFrameError,
                CaptureError):
        assert issubclass(cls, ProtocolError) and issubclass(cls, ValueError)
    with pytest.raises(DriverConfigError, match="stream"):
        T79Driver([radar_sensor(protocol="t79")], stream="fast")


def test_async_with_closes_a_can_driver_mid_stream() -> None:
    ch = unique_channel()
    with virtual_bus(ch) as bus:
        emu = T79Emulator(bus, lambda t: [TrueTarget(8.0, 0.0, 0.0)]).start()
        driver = T79Driver([radar_sensor("t0", channel=ch, protocol="t79")])

        async def two() -> list:
            got = []
            async with driver:
                async for scan in driver.measurements():
                    got.append(scan)
                    if len(got) == 2:
                        await driver.aclose()  # from inside: the stream ends
            return got

        try:
            scans = asyncio.run(asyncio.wait_for(two(), 10.0))
            stopped = wait_for(lambda: emu.mask is None)
        finally:
            emu.stop()
    assert len(scans) >= 2 and [list(s.ranges_m) for s in scans[:2]] == [[8.0]] * 2
    assert stopped and driver.link.bus is None  # the radars were stopped, the bus closed


# --------------------------------------------------------- time stamps into fusion

def _ego(t: float) -> EgoBatch:
    """Own-ship flying north at 12 m/s from the origin at t = 0."""
    return EgoBatch(pos=np.array([[0.0, 12.0 * t]]), heading=np.array([math.pi / 2]),
                    speed=np.array([12.0]))


def _fuse(cfg: Config, looks: list[tuple[float, float, float]]) -> np.ndarray:
    """Feed (measured t, arrival t, range) looks through the inbox; the track state after."""
    inbox = SensorInbox(cfg)
    state = init_tracker(1, cfg, 1)
    for t_meas, t_arrive, r in looks:
        inbox.put(Return("laser0", t_meas, r, sigma_range_m=0.07), t_arrive)
        state = fusion_step(state, inbox.frames(), _ego(t_arrive), t_arrive, cfg)
    return np.concatenate([state.tracks.x.ravel(), state.tracks.P.ravel()])


def test_a_delayed_measurement_is_fused_at_its_own_time() -> None:
    cfg = parse_config({"sensors": [{"kind": "laser"}]})
    # an obstacle 100 m north of the origin, ranged from the moving aircraft
    early = [(0.1 * k, 0.1 * k, 100.0 - 1.2 * k) for k in range(5)]
    late_t, arrive = 0.5, 0.8  # measured at 0.5 s, delivered 0.3 s late
    delayed = _fuse(cfg, [*early, (late_t, arrive, 100.0 - 12.0 * late_t)])
    # reference: the same look delivered on time, then predicted (no look) to the arrival
    inbox = SensorInbox(cfg)
    state = init_tracker(1, cfg, 1)
    for t_meas, t_arrive, r in [*early, (late_t, late_t, 100.0 - 12.0 * late_t)]:
        inbox.put(Return("laser0", t_meas, r, sigma_range_m=0.07), t_arrive)
        state = fusion_step(state, inbox.frames(), _ego(t_arrive), t_arrive, cfg)
    state = fusion_step(state, inbox.frames(), _ego(arrive), arrive, cfg)  # nothing fresh
    reference = np.concatenate([state.tracks.x.ravel(), state.tracks.P.ravel()])
    np.testing.assert_allclose(delayed, reference, rtol=1e-12, atol=1e-9)
    # re-stamping on arrival (the old behaviour) puts the obstacle 3.6 m off
    restamped = _fuse(cfg, [*early, (arrive, arrive, 100.0 - 12.0 * late_t)])
    assert not np.allclose(delayed, restamped, atol=1e-3)


def test_the_inbox_keeps_the_measurement_time_for_ages_and_clamps_a_future_stamp() -> None:
    inbox = SensorInbox(parse_config({"sensors": [{"kind": "laser"}]}))
    inbox.put(Return("laser0", 1.0, 5.0), 1.5)
    assert inbox.ages(2.0)["laser0"] == pytest.approx(1.0)  # as old as its data
    assert inbox.frames()[0].t == 1.0
    inbox.put(Return("laser0", 9.0, 5.0), 2.0)  # a stamp after its arrival
    assert inbox.frames()[0].t == 2.0
