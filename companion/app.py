"""The asyncio companion app: MAVLink link, drivers, the guidance loop, health, shutdown.

The imperative shell around ``CompanionCore`` (companion/core.py), which holds every
decision; this module only owns time, I/O and scheduling:

- MAVLink: ``companion.link.transport.MavlinkLink`` (``mavlink.endpoint``), an asyncio
  transport under pymavlink's parser, all on the loop thread; each message is handed to
  the core stamped with the monotonic clock on arrival. Every outgoing message is checked
  for non-finite fields once more before it is encoded; one that fails is counted and
  dropped. Its counters are the health line's ``link`` (docs/companion.md "Link").
- Drivers, looked up by each sensor's ``transport.protocol`` in the driver registry
  (companion/drivers/base.py, docs/drivers.md): ``mmi``/``lwnx`` (the LW20/C on serial;
  a lidar is the LW20 on its servo), ``usharp`` (one hub driver per sensor), ``t79`` (one
  driver per bus for every T-79 on it). A stream that fails (port absent, bus down) is
  logged and restarted after ``DRIVER_RETRY_S``; until it delivers, the core's
  stale-sensor failsafe keeps the companion from engaging. Measurements keep their
  driver's time stamp into fusion.
- The guidance loop at ``guidance_rate_hz`` on the loop's monotonic clock (no drift: the
  next tick is scheduled from the previous one, and skipped ticks are counted). Its
  phase: each tick falls just after an instant at which the serial drivers read their
  ports (companion/drivers/serial_link.py ``after_read_grid``), so what they read then
  is fused by that tick.
- Health: ``CompanionCore.health``, the drivers' counters (``drivers.base.snapshot``)
  and the loop's timing over the last window (``LoopTiming``: the tick period and the
  step's duration, p50/p99) logged as one line ``health {json}`` every
  ``HEALTH_PERIOD_S``. The JSON is strict (RFC 8259): a non-finite number (a sensor never
  seen: age inf) is written null, so any JSON parser reads the line.
- systemd (``companion.systemd_notify``, deploy/companion.service): READY=1 at the first
  tick with the MAVLink transport open, the watchdog keep-alive from the loop's ticks,
  STATUS with each health line, STOPPING=1 on the way out; nothing outside systemd.

``companion run --config FILE`` runs it until SIGINT/SIGTERM; with ``--log-dir DIR`` a
``companion.logs.recorder.Recorder`` hears every message in and out and each step
(``--capture``: the drivers' raw traffic too), docs/logs.md.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import os
import signal
import time
from collections.abc import Hashable
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import (
    CanTransport,
    Config,
    ConfigError,
    SensorConfig,
    SerialTransport,
    load_config,
)
from companion.core import CompanionCore, check_supported
from companion.drivers.base import BACKENDS, SensorDriver, lookup, snapshot
from companion.drivers.serial_link import after_read_grid
from companion.errors import DriverConfigError
from companion.link.transport import MavlinkLink, parse_endpoint
from companion.logs import RecordingError
from companion.logs.recorder import Recorder, attach_capture, run_directory
from companion.sensor_inbox import UnknownSensorError
from companion.systemd_notify import Notifier

log = logging.getLogger("companion")

DRIVER_RETRY_S = 1.0
HEALTH_PERIOD_S = 5.0
SHUTDOWN_FLUSH_S = 0.2  # after the stop's hand-back, before the link closes


# ---------------------------------------------------------------------------- drivers

def build_drivers(cfg: Config) -> dict[str, SensorDriver]:
    """One driver per device, looked up by ``transport.protocol`` (companion/drivers/base.py).

    Sensors a backend shares (every T-79 of one CAN bus) get one driver, named
    ``<protocol>@<interface>:<channel>``; every other driver is named by its sensor id. A
    bad transport fails naming the key. Constructing a driver opens nothing (transports
    open on the first measurement), so this is safe at start-up, and each driver lives for
    the app's life, so its counters survive a restart of its stream.
    """
    groups: dict[tuple[str, Hashable], list[SensorConfig]] = {}
    for i, s in enumerate(cfg.sensors):
        tr, key = s.transport, f"sensors[{i}].transport"
        if tr is None:
            raise ConfigError(f"{key}.kind", "none", "serial or can for `companion run`")
        try:
            backend = lookup(tr.protocol)
        except DriverConfigError:
            raise ConfigError(f"{key}.protocol", tr.protocol,
                              "one of " + ", ".join(sorted(BACKENDS))) from None
        if not isinstance(tr, backend.transport):
            raise ConfigError(f"{key}.kind", type(tr).__name__,
                              f"{backend.transport.__name__} for protocol {tr.protocol}")
        if s.kind not in backend.kinds:
            raise ConfigError(f"{key}.protocol", tr.protocol,
                              f"a protocol for a {s.kind} (this one drives "
                              + ", ".join(backend.kinds) + ")")
        if isinstance(tr, SerialTransport) and not tr.port:
            raise ConfigError(f"{key}.port", tr.port, "a serial device path")
        groups.setdefault((tr.protocol, backend.group(s)), []).append(s)
    drivers: dict[str, SensorDriver] = {}
    for (protocol, group), sensors in groups.items():
        tr = sensors[0].transport
        name = sensors[0].id if group == sensors[0].id else (
            f"{protocol}@{tr.interface}:{tr.channel}" if isinstance(tr, CanTransport)
            else f"{protocol}@{group}")
        drivers[name] = lookup(protocol).load()(sensors)
    return drivers


async def _run_driver(name: str, driver: SensorDriver, core: CompanionCore,
                      loop: asyncio.AbstractEventLoop) -> None:
    """Feed one device into the core forever; a failure is logged and the stream restarted.

    Each measurement keeps its driver's stamp (``m.t``, ``time.monotonic()`` like
    ``loop.time()``): the core gets the arrival time beside it only to bound it.
    """
    try:
        while True:
            try:
                async for m in driver.measurements():
                    try:
                        core.on_measurement(m, loop.time())
                    except UnknownSensorError as exc:
                        log.warning("%s", exc)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # a device problem must not stop the app
                log.error("driver %s failed: %s; restarting in %.1f s", name, exc,
                          DRIVER_RETRY_S)
            await asyncio.sleep(DRIVER_RETRY_S)
    finally:
        await driver.aclose()


# ---------------------------------------------------------------------------- the app

class LoopTiming:
    """The guidance loop's tick period and step duration since the last ``window``.

    WHY in the health line: a loop that cannot hold ``guidance_rate_hz`` (a slow core,
    a driver flooding the event loop) shows as a period p99 above 1/rate and a step p99
    near it, long before ``loop_overruns`` counts a skipped tick. The step is timed on
    ``time.perf_counter`` (the core's ``step`` alone: fusion, guidance, supervisor), the
    period on the loop's clock between consecutive ticks.
    """

    def __init__(self) -> None:
        self._last_tick: float | None = None
        self._start: float | None = None
        self.periods: list[float] = []
        self.steps: list[float] = []

    def tick(self, now: float, step_s: float) -> None:
        """One tick at loop time ``now`` whose ``core.step`` took ``step_s`` seconds."""
        if self._last_tick is not None:
            self.periods.append(now - self._last_tick)
        if self._start is None:
            self._start = now
        self._last_tick = now
        self.steps.append(step_s)

    def window(self, now: float) -> dict[str, float | int | None]:
        """The figures over the window ending at ``now`` (ms; null without samples),
        then a new window starts."""
        out = {"window_s": None if self._start is None else now - self._start,
               "ticks": len(self.steps),
               **_percentiles("period_ms", self.periods),
               **_percentiles("step_ms", self.steps)}
        self.periods, self.steps, self._start = [], [], None
        return out


def _percentiles(name: str, samples: list[float]) -> dict[str, float | None]:
    if not samples:
        return {f"{name}_p50": None, f"{name}_p99": None}
    p50, p99 = np.percentile(np.asarray(samples) * 1e3, [50.0, 99.0])
    return {f"{name}_p50": round(float(p50), 3), f"{name}_p99": round(float(p99), 3)}


def strict_json(obj: Any) -> Any:
    """``obj`` with every non-finite float as None and tuples as lists: strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict_json(v) for v in obj]
    return obj


def health_line(health: dict[str, Any]) -> str:
    """The logged line: ``health`` and one strict JSON object."""
    return "health " + json.dumps(strict_json(health), default=str, allow_nan=False)


class CompanionApp:
    """Wires the link, the drivers and the core; ``run()`` until ``stop()``."""

    def __init__(self, cfg: Config, drivers: dict[str, SensorDriver] | None = None) -> None:
        check_supported(cfg)
        self.cfg = cfg
        self.core = CompanionCore(cfg)
        self.drivers = build_drivers(cfg) if drivers is None else drivers
        self.overruns = 0
        self.timing = LoopTiming()
        self.link: MavlinkLink | None = None
        self.recorder: Recorder | None = None  # --log-dir: told every message and step
        self.notifier = Notifier()  # systemd: READY, WATCHDOG from this loop (no-op outside)
        self._stopping = asyncio.Event()
        self._logged_loop: tuple[tuple[tuple[str, float], ...], bool] | None = None

    def stop(self) -> None:
        self._stopping.set()

    def _log_heading_loop(self) -> None:
        """Log, once each, the autopilot's heading-loop parameters or that defaults stand.

        The 43002 course lead is derived from GUIDED_P and the roll limit
        (docs/companion.md "Steering"), so an integrator must see which values it uses.
        """
        params, defaults = self.core.autopilot_params, self.core.counts["param_defaults"]
        state = (tuple(sorted(params.items())), defaults > 0)
        if state == self._logged_loop or (not params and not defaults):
            return
        self._logged_loop = state
        if defaults:
            log.warning("autopilot did not answer PARAM_REQUEST_READ; steering assumes "
                        "ArduPlane's defaults for what is missing (have %s)", params or "none")
        else:
            log.info("autopilot heading loop: %s", ", ".join(f"{k}={v:g}"
                                                             for k, v in sorted(params.items())))

    async def run(self, link: MavlinkLink | None = None) -> None:
        loop = asyncio.get_running_loop()
        mc = self.cfg.mavlink
        link = self.link = link or MavlinkLink.from_config(mc, self._is_autopilot)

        rec = self.recorder

        def deliver(msg: mav.MAVLink_message, t: float) -> None:
            if rec is not None:
                rec.received(msg, t)
            for reply in self.core.on_message(msg, t):
                link.send(reply)
                if rec is not None:
                    rec.sent(reply, t)

        link.start(loop, deliver)
        tasks = [asyncio.create_task(_run_driver(n, s, self.core, loop), name=n)
                 for n, s in self.drivers.items()]
        period = 1.0 / mc.guidance_rate_hz
        next_t = next_health = loop.time()
        # the ticks after this one just after the serial links' read instants
        # (serial_link.after_read_grid): the second comes 0-10 ms more than a period later
        next_t = after_read_grid(next_t + period) - period
        try:
            while not self._stopping.is_set():
                now = loop.time()
                started = time.perf_counter()
                msgs = self.core.step(now)
                self.timing.tick(now, time.perf_counter() - started)
                for msg in msgs:
                    link.send(msg)
                    if rec is not None:
                        rec.sent(msg, now)
                if rec is not None:
                    rec.step(now)
                self._log_heading_loop()
                self.notifier.tick(now, link.state == "open")
                if now >= next_health:
                    next_health = now + HEALTH_PERIOD_S
                    health = self.health(now)
                    log.info("%s", health_line(health))
                    self.notifier.status(f"{health['phase']}; link {link.state}; failsafe: "
                                         + (", ".join(health["failsafe"]) or "none"))
                next_t += period
                if next_t < loop.time():
                    self.overruns += 1
                    next_t = after_read_grid(loop.time() + period)
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(max(0.0, next_t - loop.time())):
                        await self._stopping.wait()
        finally:
            self.notifier.stopping()
            farewell = self.core.shutdown(loop.time())  # engaged: hand back to the mission
            for msg in farewell:
                link.send(msg)
                if rec is not None:
                    rec.sent(msg, loop.time())
            if rec is not None:
                rec.texts_at(loop.time())
            if farewell:
                await asyncio.sleep(SHUTDOWN_FLUSH_S)  # let the transport write them out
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
        """The health line's content; ``loop`` is the timing since the previous call."""
        # the loop's clock is time.monotonic, the drivers' clock too
        drivers = {name: snapshot(d, now) for name, d in self.drivers.items()}
        link = {} if self.link is None else {"link": self.link.health()}
        return {**self.core.health(now), "loop_overruns": self.overruns,
                "loop": self.timing.window(now), "drivers": drivers, **link}


def missing_serial_ports(cfg: Config) -> list[tuple[str, str]]:
    """(key, device) of each configured serial device that does not exist (yet): the
    sensors' ports, an slcan adapter's, the autopilot's (``mavlink.endpoint``)."""
    ports = [(f"sensors[{i}].transport.port", tr.port) if isinstance(tr, SerialTransport)
             else (f"sensors[{i}].transport.channel", tr.channel)
             for i, s in enumerate(cfg.sensors) if (tr := s.transport) is not None
             and (isinstance(tr, SerialTransport) or tr.interface == "slcan")]
    endpoint = parse_endpoint(cfg.mavlink.endpoint)
    if endpoint.kind == "serial":
        ports.append(("mavlink.endpoint", endpoint.address))
    return [(key, dev) for key, dev in ports if not os.path.exists(dev)]


def _run(args: argparse.Namespace) -> int:
    """``companion run``: a bad config raises ``ConfigError`` (one line, ``companion.cli``)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    if args.capture and args.log_dir is None:
        raise RecordingError("--capture records into the run's log directory: give --log-dir")
    cfg = load_config(args.config)
    check_supported(cfg)
    build_drivers(cfg)  # transport errors fail here, before anything is opened
    for key, dev in missing_serial_ports(cfg):  # the driver or link keeps trying to open it
        log.warning("serial port %s (%s) does not exist yet; retrying", dev, key)

    async def main() -> None:
        app = CompanionApp(cfg)
        if args.log_dir is not None:
            app.recorder = start_recorder(app, args.log_dir, args.config, args.capture)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, app.stop)
        try:
            await app.run()
        finally:
            if app.recorder is not None:
                app.recorder.close()

    asyncio.run(main())
    return 0


def start_recorder(app: CompanionApp, log_dir: str, config_path: str,
                   capture: bool) -> Recorder:
    """The run's ``Recorder`` in a new directory under ``log_dir``, each driver's raw
    capture attached when ``capture`` (docs/logs.md)."""
    text = Path(config_path).read_text(encoding="utf-8")
    rec = Recorder(run_directory(log_dir), app.core, text, capture=capture)
    for name, driver in app.drivers.items():
        writer = rec.capture_writer(name)
        if writer is not None and not attach_capture(driver, writer):
            log.warning("driver %s cannot record a raw capture", name)
    log.info("logging to %s", rec.dir)
    return rec


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``run`` to the ``companion`` command."""
    parser = subparsers.add_parser("run", help="run the companion on the aircraft")
    parser.add_argument("--config", required=True, help="the YAML config (docs/configuration.md)")
    parser.add_argument("--log-dir", help="write the flight's logs (tlog, steps, tracks, "
                        "decisions) into a new directory under this one (docs/logs.md)")
    parser.add_argument("--capture", action="store_true",
                        help="with --log-dir: also each driver's raw traffic (for replay)")
    parser.set_defaults(func=_run)
