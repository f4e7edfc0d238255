"""``companion probe <device>``: talk to a real device, print live readings and health.

WHY one ``probe`` command with a sub-command per device: an integrator bench-tests each
sensor before flight with the very driver that will fly, and ``--capture FILE`` records
the raw traffic for replay through that same driver.

- ``companion probe lw20 --port DEV [--protocol mmi|lwnx] [--seconds N]``: a LightWare
  LW20/C; prints each reading (throttled to ``--print-hz``), the driver health once a
  second and a final summary (docs/lw20.md).
- ``companion probe radar --kind usharp|t79 --can INTERFACE:CHANNEL [--bitrate N]``: a
  µSharp Patch hub or T-79; prints each scan and the health. Bring a SocketCAN interface
  up first (``ip link set can0 up type can bitrate 500000``); see docs/radars.md.

Each sub-command sets ``func`` (``args -> exit code``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable

from companion.cli.args import non_negative_float, non_negative_int, positive_float, positive_int
from companion.config import CanTransport, SensorConfig
from companion.drivers.can_link import CanTransportError, parse_can_spec
from companion.drivers.capture import CaptureWriter
from companion.drivers.lw20.driver import LW20Driver, LW20Settings
from companion.drivers.t79.driver import T79Driver
from companion.drivers.usharp.driver import UsharpDriver, UsharpTiming
from companion.measurement import Return, Scan


def register(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Add ``probe`` to the ``companion`` parser; returns the per-device subparsers."""
    parser = subparsers.add_parser("probe", help="talk to a real device and print readings")
    devices = parser.add_subparsers(dest="device", required=True)
    _register_lw20(devices)
    _register_radar(devices)
    return devices


# ---------------------------------------------------------------------------- LW20/C

def _register_lw20(devices: argparse._SubParsersAction) -> None:
    p = devices.add_parser("lw20", help="LightWare LW20/C laser over serial")
    p.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyUSB0")
    p.add_argument("--baud", type=positive_int, default=115200, help="serial baud rate")
    p.add_argument("--protocol", choices=("mmi", "lwnx"), default="mmi",
                   help="MMI text commands or the binary LWNX protocol")
    p.add_argument("--mode", choices=("legacy", "poll", "stream", "scan"), default="stream",
                   help="MMI only: d polling, ?LDF polling, $ streaming, servo scan")
    p.add_argument("--rate-hz", type=positive_float, default=48.0,
                   help="measurement rate to set")
    p.add_argument("--max-range-m", type=positive_float, default=100.0,
                   help="readings beyond this are no return")
    p.add_argument("--seconds", type=non_negative_float, default=10.0, help="how long to listen")
    p.add_argument("--print-hz", type=positive_float, default=5.0,
                   help="readings printed per second")
    p.add_argument("--capture", help="record raw traffic to this JSON-lines file")
    p.add_argument("--json", action="store_true", help="print the final health as JSON")
    p.set_defaults(func=run_lw20)


def _describe(m: Return | Scan) -> str:
    if isinstance(m, Scan):
        ok = int(sum(1 for r in m.ranges_m if math.isfinite(r)))
        return (f"t={m.t:.3f} scan {m.meta.get('start_deg', 0):+.0f}..."
                f"{m.meta.get('end_deg', 0):+.0f} deg, {len(m.ranges_m)} samples, {ok} returns")
    return f"t={m.t:.3f} range={'no return' if m.range_m is None else f'{m.range_m:.2f} m'}"


async def _probe(args: argparse.Namespace) -> dict[str, object]:
    settings = LW20Settings(
        sensor_id="lw20", sigma_range_m=0.2 / 3, sigma_bearing_rad=0.0, port=args.port,
        baud=args.baud, protocol=args.protocol, mmi_mode=args.mode, rate_hz=args.rate_hz,
        max_range_m=args.max_range_m)
    capture = CaptureWriter(args.capture) if args.capture else None
    driver = LW20Driver(settings, clock=time.monotonic, capture=capture)
    end = time.monotonic() + args.seconds
    next_print = next_health = 0.0

    async def listen() -> None:
        nonlocal next_print, next_health
        async with driver:
            async for m in driver.measurements():
                now = time.monotonic()
                if now >= next_print:
                    print(_describe(m), flush=True)
                    next_print = now + 1.0 / args.print_hz
                if now >= next_health:
                    print(f"health {driver.counters.snapshot(now)} product={driver.product} "
                          f"rate_code={driver.rate_code}", flush=True)
                    next_health = now + 1.0

    try:
        async with asyncio.timeout(max(end - time.monotonic(), 0.0)):
            await listen()
    except TimeoutError:
        pass
    finally:
        if capture is not None:
            capture.close()
    return {"product": driver.product, "rate_code": driver.rate_code,
            **driver.counters.snapshot(time.monotonic())}


def run_lw20(args: argparse.Namespace) -> int:
    """Exit 0 if any reading arrived, 1 otherwise (nothing heard: check wiring/baud)."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    summary = asyncio.run(_probe(args))
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"summary {summary}")
    if not summary["frames"]:
        hint = ("the port does not exist" if not os.path.exists(args.port) else
                f"check TX/RX crossover, 3.3 V logic, baud {args.baud}, --protocol")
        print(f"no readings from {args.port}: {hint}", file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------------------- radars

def _register_radar(devices: argparse._SubParsersAction) -> None:
    p = devices.add_parser("radar", help="µSharp Patch hub or Ainstein T-79 on CAN")
    p.add_argument("--kind", choices=("usharp", "t79"), required=True,
                   help="µSharp Patch hub or Ainstein T-79")
    p.add_argument("--can", required=True, metavar="INTERFACE:CHANNEL",
                   help="socketcan:can0, slcan:/dev/ttyACM0, virtual:NAME")
    p.add_argument("--bitrate", type=positive_int, default=500000,
                   help="slcan adapter bitrate (SocketCAN: set it with ip link)")
    p.add_argument("--seconds", type=non_negative_float, default=10.0, help="how long to listen")
    p.add_argument("--radar-id", type=non_negative_int, action="append",
                   help="T-79 CAN id offset 0..9 / µSharp sector 0..7 (repeat; default 0)")
    p.add_argument("--rate-hz", type=positive_float, default=20.0,
                   help="µSharp REQ_DATA poll rate")
    p.add_argument("--led-wait", type=non_negative_float, default=1.5,
                   help="µSharp: seconds to wait for the hub's LED self-test")
    p.add_argument("--azimuth-sign", type=int, choices=(-1, 1), default=-1,
                   help="T-79: sign applied to the wire azimuth ([inferred])")
    p.add_argument("--stream", choices=("raw", "tracked"), default="raw",
                   help="T-79 target stream to request")
    p.add_argument("--max-range-m", type=positive_float, default=120.0,
                   help="the sensor range the scans are built with")
    p.add_argument("--print-hz", type=positive_float, default=5.0,
                   help="scans printed per second")
    p.add_argument("--slcan-settle", type=non_negative_float, default=2.0,
                   help="slcan: seconds to wait after opening the serial port")
    p.add_argument("--capture", help="record raw frames to this JSON-lines file")
    p.add_argument("--json", action="store_true", help="print the final health as JSON")
    p.set_defaults(func=run_radar)


def describe(scan: Scan) -> str:
    """One line per scan: range@bearing(deg CCW) for each return."""
    items = []
    for i, (r, b) in enumerate(zip(scan.ranges_m, scan.bearings_rad, strict=True)):
        rng = "none" if math.isnan(r) else f"{r:.2f}m"
        extra = ""
        if scan.radial_speed_mps is not None and scan.radial_speed_mps.size:
            extra += f" v={scan.radial_speed_mps[i]:+.2f}"
        if scan.snr is not None and scan.snr.size and not math.isnan(scan.snr[i]):
            extra += f" snr={scan.snr[i]:.0f}"
        items.append(f"{rng}@{math.degrees(b):+.1f}{extra}")
    return f"t={scan.t:.3f} {scan.sensor_id}: " + (", ".join(items) or "no targets")


def _sensors(args: argparse.Namespace, interface: str, channel: str) -> list[SensorConfig]:
    return [SensorConfig(
        id=f"{args.kind}{n}", kind="radar", range_m=args.max_range_m, rate_hz=args.rate_hz,
        transport=CanTransport(protocol=args.kind, interface=interface, channel=channel,
                               bitrate=args.bitrate, radar_id=n,
                               azimuth_sign=args.azimuth_sign))
        for n in (args.radar_id or [0])]


def run_radar(args: argparse.Namespace) -> int:
    """Exit 0 after listening, 1 if the bus cannot be opened, 2 for a bad ``--can``."""
    try:
        interface, channel = parse_can_spec(args.can)
    except CanTransportError as exc:
        print(f"error: --can: {exc}", file=sys.stderr)
        return 2
    sensors = _sensors(args, interface, channel)
    bus_kwargs = {"sleep_after_open": args.slcan_settle} if interface == "slcan" else {}
    capture = CaptureWriter(args.capture) if args.capture else None
    end = time.monotonic() + args.seconds

    def stop() -> bool:
        return time.monotonic() >= end

    next_print = next_health = 0.0

    def show(scan: Scan, health: Callable[[float], object]) -> None:
        nonlocal next_print, next_health
        now = time.monotonic()
        if now >= next_print:
            print(describe(scan), flush=True)
            next_print = now + 1.0 / args.print_hz
        if now >= next_health:
            print(f"health {health(now)}", flush=True)
            next_health = now + 1.0

    try:
        if args.kind == "usharp":
            hub = UsharpDriver(sensors[0], sectors=args.radar_id or [0], capture=capture,
                               timing=UsharpTiming(led_wait_s=args.led_wait),
                               bus_kwargs=bus_kwargs)

            hub.open()
            print(f"state frame: {'received' if hub.initialise() else 'none'} "
                  f"codes={hub.state_codes}", flush=True)
            while not stop():
                show(hub.poll().scan, hub.counters.snapshot)
            hub.close()
            final: dict[str, object] = {"state_codes": hub.state_codes,
                                        **hub.counters.snapshot(time.monotonic())}
        else:
            radars = T79Driver(sensors, stream=args.stream, capture=capture,
                               bus_kwargs=bus_kwargs)

            def by_radar(now: float) -> dict[str, object]:
                """The bus as ``link``, each radar under its CAN id offset (the probe's flag)."""
                return {"link": radars.link_health.snapshot(now),
                        **{str(n): h.snapshot(now) for n, h in radars.radar_health.items()}}

            radars.run(lambda scan: show(scan, by_radar), stop)
            final = {"acks": radars.acks, **by_radar(time.monotonic())}
    except CanTransportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        if capture is not None:
            capture.close()
    print(json.dumps(final) if args.json else f"final health {final}", flush=True)
    return 0
