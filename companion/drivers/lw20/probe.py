"""``companion probe lw20 --port DEV [--protocol mmi|lwnx] [--seconds N]``.

Connects to a real LW20/C with the flight driver, prints each reading (throttled to
``--print-hz``) and the driver health once a second, and a final health summary, so a
bench check exercises exactly the code that flies. ``--capture FILE`` records the raw
traffic for replay.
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

from companion.drivers.capture import CaptureWriter
from companion.drivers.lw20.driver import LW20Driver, LW20Settings
from companion.measurement import Return, Scan


def register(devices: argparse._SubParsersAction) -> None:
    p = devices.add_parser("lw20", help="LightWare LW20/C laser over serial")
    p.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyUSB0")
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--protocol", choices=("mmi", "lwnx"), default="mmi")
    p.add_argument("--mode", choices=("legacy", "poll", "stream", "scan"), default="stream",
                   help="MMI only: d polling, ?LDF polling, $ streaming, servo scan")
    p.add_argument("--rate-hz", type=float, default=48.0, help="measurement rate to set")
    p.add_argument("--max-range-m", type=float, default=100.0)
    p.add_argument("--seconds", type=float, default=10.0, help="how long to listen")
    p.add_argument("--print-hz", type=float, default=5.0, help="readings printed per second")
    p.add_argument("--capture", help="record raw traffic to this JSON-lines file")
    p.add_argument("--json", action="store_true", help="print the final health as JSON")
    p.set_defaults(func=run)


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
        async for m in driver.measurements():
            now = time.monotonic()
            if now >= next_print:
                print(_describe(m), flush=True)
                next_print = now + 1.0 / args.print_hz
            if now >= next_health:
                print(f"health {driver.health.snapshot(now)} product={driver.product} "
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
            **driver.health.snapshot(time.monotonic())}


def run(args: argparse.Namespace) -> int:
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
