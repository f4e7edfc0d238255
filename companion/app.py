"""The asyncio companion app: MAVLink link, drivers, the guidance loop, health, shutdown.

The imperative shell around ``CompanionCore`` (companion/core.py), which holds every
decision; this module only owns time, I/O and scheduling:

- MAVLink: ``companion.link.transport.MavlinkLink`` (``mavlink.endpoint``), an asyncio
  transport under pymavlink's parser, all on the loop thread; each message is handed to
  the core stamped with the monotonic clock on arrival. Every outgoing message is checked
  for non-finite fields once more before it is encoded; one that fails is counted and
  dropped. Its counters are the health line's ``link`` (docs/companion.md "Link").
- Drivers, from each sensor's ``transport``: LW20/C on ``serial`` (laser, or lidar = the
  LW20 on its servo); radars on ``can`` by ``transport.protocol``: ``usharp`` (one hub
  driver per sensor) or ``t79`` (one driver per bus for every T-79 on it). A driver that
  fails (port absent, bus down) is logged and restarted after ``DRIVER_RETRY_S``; until
  it delivers, the core's stale-sensor failsafe keeps the companion from engaging.
- The guidance loop at ``guidance_rate_hz`` on the loop's monotonic clock (no drift: the
  next tick is scheduled from the previous one, and skipped ticks are counted).
- Health: ``CompanionCore.health`` and the drivers' counters (``DriverStream.snapshot``)
  logged as one JSON line every ``HEALTH_PERIOD_S``.

``companion run --config FILE`` runs it until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import Config, ConfigError, SensorConfig, load_config
from companion.core import CompanionCore, check_supported
from companion.link.transport import MavlinkLink
from companion.measurement import Return, Scan
from companion.sensor_inbox import UnknownSensorError

log = logging.getLogger("companion")

DRIVER_RETRY_S = 1.0
HEALTH_PERIOD_S = 5.0


# ---------------------------------------------------------------------------- drivers

MeasurementStream = Callable[[], AsyncIterator[Return | Scan]]


class DriverStream:
    """A device's measurement stream and its driver's health, for the health line.

    One driver object for the app's life, so its counters (frames, malformed, rate,
    reconnects) survive a stream restart and the health line shows the device as a
    whole, not its latest attempt. Constructing a driver opens nothing (the transports
    open on the first measurement), so building the streams is safe at start-up.
    """

    def __init__(self, measurements: MeasurementStream,
                 snapshot: Callable[[float], dict[str, Any]]) -> None:
        self._measurements = measurements
        self.snapshot = snapshot

    def __call__(self) -> AsyncIterator[Return | Scan]:
        return self._measurements()


def _lw20(sensor: SensorConfig) -> DriverStream:
    from companion.drivers.lw20.driver import LW20Driver, LW20Settings

    driver = LW20Driver(LW20Settings.from_sensor(sensor), clock=time.monotonic)
    return DriverStream(driver.measurements, driver.health.snapshot)


def _usharp(sensor: SensorConfig) -> DriverStream:
    from companion.drivers.usharp.driver import UsharpDriver

    driver = UsharpDriver(sensor)

    async def stream() -> AsyncIterator[Return | Scan]:
        async for cycle in driver.measurements():
            yield cycle.scan
    return DriverStream(stream, driver.health.snapshot)


def _t79(sensors: list[SensorConfig]) -> DriverStream:
    from companion.drivers.t79.driver import T79Driver

    driver = T79Driver(sensors)

    def snapshot(now: float) -> dict[str, Any]:
        """The bus link's counters and each radar's, one T-79 driver owning the bus."""
        return {"link": driver.link_health.snapshot(now),
                **{f"radar{n}": h.snapshot(now) for n, h in driver.health.items()}}
    return DriverStream(driver.measurements, snapshot)


def build_drivers(cfg: Config) -> dict[str, DriverStream]:
    """One measurement stream per device, from the transports; bad ones fail naming the key."""
    streams: dict[str, DriverStream] = {}
    t79_buses: dict[tuple[str, str], list[SensorConfig]] = {}
    for i, s in enumerate(cfg.sensors):
        tr, key = s.transport, f"sensors[{i}].transport"
        if s.kind in ("laser", "lidar"):
            if tr.kind != "serial" or not tr.port:
                raise ConfigError(f"{key}.kind", tr.kind,
                                  "serial with a port (the LW20/C) for `companion run`")
            streams[s.id] = _lw20(s)
        else:
            if tr.kind != "can":
                raise ConfigError(f"{key}.kind", tr.kind, "can (a radar) for `companion run`")
            if tr.protocol == "usharp":
                streams[s.id] = _usharp(s)
            elif tr.protocol == "t79":
                t79_buses.setdefault((tr.interface, tr.channel), []).append(s)
            else:
                raise ConfigError(f"{key}.protocol", tr.protocol, "usharp or t79")
    for (interface, channel), sensors in t79_buses.items():
        streams[f"t79@{interface}:{channel}"] = _t79(sensors)
    return streams


async def _run_driver(name: str, stream: MeasurementStream, core: CompanionCore,
                      loop: asyncio.AbstractEventLoop) -> None:
    """Feed one device into the core forever; a failure is logged and the driver restarted."""
    while True:
        try:
            async for m in stream():
                try:
                    core.on_measurement(m, loop.time())
                except UnknownSensorError as exc:
                    log.warning("%s", exc)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # a device problem must not stop the app
            log.error("driver %s failed: %s; restarting in %.1f s", name, exc, DRIVER_RETRY_S)
        await asyncio.sleep(DRIVER_RETRY_S)


# ---------------------------------------------------------------------------- the app

class CompanionApp:
    """Wires the link, the drivers and the core; ``run()`` until ``stop()``."""

    def __init__(self, cfg: Config, drivers: dict[str, MeasurementStream] | None = None) -> None:
        check_supported(cfg)
        self.cfg = cfg
        self.core = CompanionCore(cfg)
        self.drivers = build_drivers(cfg) if drivers is None else drivers
        self.overruns = 0
        self.link: MavlinkLink | None = None
        self._stopping = asyncio.Event()

    def stop(self) -> None:
        self._stopping.set()

    async def run(self, link: MavlinkLink | None = None) -> None:
        loop = asyncio.get_running_loop()
        mc = self.cfg.mavlink
        link = self.link = link or MavlinkLink.from_config(mc, self._is_autopilot)

        def deliver(msg: mav.MAVLink_message, t: float) -> None:
            for reply in self.core.on_message(msg, t):
                link.send(reply)

        link.start(loop, deliver)
        tasks = [asyncio.create_task(_run_driver(n, s, self.core, loop), name=n)
                 for n, s in self.drivers.items()]
        period = 1.0 / mc.guidance_rate_hz
        next_t = next_health = loop.time()
        try:
            while not self._stopping.is_set():
                now = loop.time()
                for msg in self.core.step(now):
                    link.send(msg)
                if now >= next_health:
                    next_health = now + HEALTH_PERIOD_S
                    log.info("health %s", json.dumps(self.health(now), default=str))
                next_t += period
                if next_t < loop.time():
                    self.overruns += 1
                    next_t = loop.time() + period
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(max(0.0, next_t - loop.time())):
                        await self._stopping.wait()
        finally:
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
            link.close()

    def _is_autopilot(self, msg: mav.MAVLink_message) -> bool:
        """The link answers the address of the autopilot the core has locked on."""
        return (msg.get_type() == "HEARTBEAT"
                and self.core.target == (msg.get_srcSystem(), msg.get_srcComponent()))

    def health(self, now: float) -> dict[str, Any]:
        # the loop's clock is time.monotonic, the drivers' clock too; injected test streams
        # that are plain callables have no health of their own
        drivers = {name: s.snapshot(now) for name, s in self.drivers.items()
                   if isinstance(s, DriverStream)}
        link = {} if self.link is None else {"link": self.link.health()}
        return {**self.core.health(now), "loop_overruns": self.overruns, "drivers": drivers,
                **link}


def _run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    try:
        cfg = load_config(args.config)
        check_supported(cfg)
        build_drivers(cfg)  # transport errors fail here, before anything is opened

        async def main() -> None:
            app = CompanionApp(cfg)
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, app.stop)
            await app.run()

        asyncio.run(main())
    except ConfigError as exc:
        print(f"companion run: {exc}", file=sys.stderr, flush=True)
        return 2
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``run`` to the ``companion`` command."""
    parser = subparsers.add_parser("run", help="run the companion on the aircraft")
    parser.add_argument("--config", required=True, help="the YAML config (docs/configuration.md)")
    parser.set_defaults(func=_run)
