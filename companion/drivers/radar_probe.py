"""``companion probe radar --kind usharp|t79 --can INTERFACE:CHANNEL [--bitrate N]``.

Bench check of a real µSharp Patch hub or T-79 with the flight driver: prints each scan
(throttled to ``--print-hz``) and the health once a second, then a final health summary.
``--capture FILE`` records the raw frames for replay. Bring a SocketCAN interface up
first (``ip link set can0 up type can bitrate 500000``); see docs/radars.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable

from companion.config import CanTransport, SensorConfig
from companion.drivers.can_link import CanTransportError, parse_can_spec
from companion.drivers.capture import CaptureWriter
from companion.drivers.t79.driver import T79Driver
from companion.drivers.usharp.driver import UsharpDriver, UsharpTiming
from companion.measurement import Scan


def register(devices: argparse._SubParsersAction) -> None:
    p = devices.add_parser("radar", help="µSharp Patch hub or Ainstein T-79 on CAN")
    p.add_argument("--kind", choices=("usharp", "t79"), required=True)
    p.add_argument("--can", required=True, metavar="INTERFACE:CHANNEL",
                   help="socketcan:can0, slcan:/dev/ttyACM0, virtual:NAME")
    p.add_argument("--bitrate", type=int, default=500000,
                   help="slcan adapter bitrate (SocketCAN: set it with ip link)")
    p.add_argument("--seconds", type=float, default=10.0, help="how long to listen")
    p.add_argument("--radar-id", type=int, action="append",
                   help="T-79 CAN id offset 0..9 / µSharp sector 0..7 (repeat; default 0)")
    p.add_argument("--rate-hz", type=float, default=20.0, help="µSharp REQ_DATA poll rate")
    p.add_argument("--led-wait", type=float, default=1.5,
                   help="µSharp: seconds to wait for the hub's LED self-test")
    p.add_argument("--azimuth-sign", type=int, choices=(-1, 1), default=-1,
                   help="T-79: sign applied to the wire azimuth ([inferred] -1)")
    p.add_argument("--stream", choices=("raw", "tracked"), default="raw",
                   help="T-79 target stream to request")
    p.add_argument("--max-range-m", type=float, default=120.0)
    p.add_argument("--print-hz", type=float, default=5.0)
    p.add_argument("--slcan-settle", type=float, default=2.0,
                   help="slcan: seconds to wait after opening the serial port")
    p.add_argument("--capture", help="record raw frames to this JSON-lines file")
    p.add_argument("--json", action="store_true", help="print the final health as JSON")
    p.set_defaults(func=run)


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
        transport=CanTransport(interface=interface, channel=channel,
                               bitrate=args.bitrate, protocol=args.kind, radar_id=n,
                               azimuth_sign=args.azimuth_sign))
        for n in (args.radar_id or [0])]


def run(args: argparse.Namespace) -> int:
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
                show(hub.poll().scan, hub.health.snapshot)
            hub.close()
            final: dict[str, object] = {"state_codes": hub.state_codes,
                                        **hub.health.snapshot(time.monotonic())}
        else:
            radars = T79Driver(sensors, stream=args.stream, capture=capture,
                               bus_kwargs=bus_kwargs)

            def all_health(now: float) -> dict[str, object]:
                return {n: h.snapshot(now) for n, h in radars.health.items()}

            radars.run(lambda scan: show(scan, all_health), stop)
            final = {"acks": radars.acks, "link": radars.link_health.snapshot(time.monotonic()),
                     **{str(n): h.snapshot(time.monotonic()) for n, h in radars.health.items()}}
    except CanTransportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        if capture is not None:
            capture.close()
    print(json.dumps(final) if args.json else f"final health {final}", flush=True)
    return 0
