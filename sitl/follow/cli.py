"""``sitl sensors --follow URL``: a layout's emulated sensors following any MAVLink vehicle.

Follows the vehicle at URL (ArduPilot's SITL, PX4's, ``sitl autopilot``, a real aircraft's
telemetry: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT`` or a serial
device, as ``mavlink.endpoint``) from its GLOBAL_POSITION_INT and ATTITUDE, and serves the
sensors of ``--layout FILE`` (the companion's YAML config) on their real transports, each
seeing the obstacles of ``--world FILE`` and/or ``--obstacle E,N,R[,VE,VN]`` (metres east
and north of the vehicle's home) from the followed pose: LW20/C lasers on ptys, radars
behind slcan adapters on ptys. It prints where each sensor is (``--write-config FILE``:
the layout with those paths, for ``companion run --config FILE``), writes a JSON-lines
truth log (``--truth-log``), and runs until SIGINT/SIGTERM or ``--duration``; ``--json``
ends with one JSON object of what was achieved (docs/follow.md).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from companion.cli.args import positive_float
from companion.config import Config, ConfigError, load_config
from companion.errors import ConfigFileError
from companion.link.transport import parse_endpoint
from sitl.fastsim.world import Circle
from sitl.fly import InputError, parse_obstacle
from sitl.follow.devices import ServedLayout
from sitl.follow.follower import Follower, FollowError
from sitl.follow.pose import PoseTrack
from sitl.follow.world import WorldFileError, load_world
from sitl.inprocess import LayoutError, check_layout
from sitl.mavsim.truth import TruthLog, obstacles_of

PROG = "sitl sensors"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sensors", help="serve a layout's sensors following a MAVLink vehicle",
                       description=__doc__)
    p.add_argument("--follow", required=True, metavar="URL",
                   help="the vehicle's MAVLink endpoint, e.g. tcp:127.0.0.1:5762")
    p.add_argument("--layout", required=True, type=Path, metavar="FILE",
                   help="the companion's YAML config: the sensors to serve")
    p.add_argument("--world", type=Path, metavar="FILE", help="YAML obstacles (docs/follow.md)")
    p.add_argument("--obstacle", action="append", default=[], metavar="E,N,R[,VE,VN]",
                   help="circular obstacle about home, metres (and m/s); repeatable")
    p.add_argument("--device-dir", type=Path, metavar="DIR",
                   help="where the device links go (default: a fresh temporary directory)")
    p.add_argument("--write-config", type=Path, metavar="FILE",
                   help="write the layout with the served device paths to FILE")
    p.add_argument("--companion-endpoint", metavar="URL",
                   help="mavlink.endpoint of the written config (default: the layout's)")
    p.add_argument("--truth-log", type=Path, default=Path("out/follow/truth.jsonl"),
                   help="JSON-lines truth log: pose, clearance to each obstacle, mode")
    p.add_argument("--rate-hz", type=positive_float, default=50.0,
                   help="GLOBAL_POSITION_INT and ATTITUDE rate to ask for")
    p.add_argument("--truth-rate-hz", type=positive_float, default=100.0,
                   help="at most this many truth records per second (one per fix)")
    p.add_argument("--max-extrapolation-s", type=positive_float, default=0.5,
                   help="carry a pose forward at most this long")
    p.add_argument("--wait-s", type=positive_float, default=30.0,
                   help="give up (exit 2) if no vehicle is heard this long")
    p.add_argument("--home-wait-s", type=positive_float, default=5.0,
                   help="wait this long for HOME_POSITION, then take the first fix as origin")
    p.add_argument("--duration", type=positive_float, default=math.inf,
                   help="stop after this many seconds")
    p.add_argument("--seed", type=int, default=1, help="radar noise seed")
    p.add_argument("--json", action="store_true", help="end with one JSON summary line")
    p.set_defaults(func=run)


def _inputs(args: argparse.Namespace) -> tuple[Config, dict[str, Any], tuple[Circle, ...]]:
    try:
        cfg = load_config(args.layout)
        check_layout(cfg)
        doc = yaml.safe_load(args.layout.read_text(encoding="utf-8"))
    except ConfigFileError as exc:  # its message starts with the path
        raise InputError(f"--layout {exc}") from None
    except (ConfigError, LayoutError) as exc:
        raise InputError(f"--layout {args.layout}: {exc}") from None
    if args.companion_endpoint:
        try:
            parse_endpoint(args.companion_endpoint, "--companion-endpoint")
        except ConfigError as exc:
            raise InputError(f"--companion-endpoint {exc.value!r}: expected {exc.allowed}"
                             ) from None
    circles = tuple(parse_obstacle(o) for o in args.obstacle)
    if args.world is not None:
        try:
            circles = load_world(args.world) + circles
        except WorldFileError as exc:
            raise InputError(f"--world {exc}") from None
    return cfg, doc, circles


def run(args: argparse.Namespace) -> int:
    try:
        cfg, doc, circles = _inputs(args)
        follower = Follower(args.follow, PoseTrack(max_extrapolation_s=args.max_extrapolation_s),
                            home_wait_s=args.home_wait_s,
                            say=lambda text: print(f"{PROG}: {text}", flush=True),
                            rate_hz=args.rate_hz)
    except InputError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    except ConfigError as exc:  # the endpoint string
        print(f"{PROG}: --follow {args.follow!r}: expected {exc.allowed}", file=sys.stderr)
        return 2
    obstacles = obstacles_of(circles)
    temp = args.device_dir is None
    device_dir = Path(tempfile.mkdtemp(prefix="sitl-sensors-")) if temp else args.device_dir
    truth = follower.truth = TruthLog(args.truth_log, obstacles, args.truth_rate_hz)
    served: ServedLayout | None = None
    wall0, cpu0 = time.monotonic(), time.process_time()
    try:
        served = ServedLayout(cfg, obstacles, follower.track, device_dir,
                              np.random.default_rng(args.seed))
        for s in served.served:
            how = "slcan (interface: slcan, channel: this path)" if s.interface == "slcan" \
                else f"serial, {s.sensor.transport.protocol}"  # type: ignore[union-attr]
            print(f"{PROG}: {s.sensor.id} ({s.sensor.kind}) on {s.path} [{how}]", flush=True)
        if args.write_config is not None:
            args.write_config.parent.mkdir(parents=True, exist_ok=True)
            out = served.companion_doc(doc)
            if args.companion_endpoint:
                out["mavlink"] = {**(out.get("mavlink") or {}),
                                  "endpoint": args.companion_endpoint}
            args.write_config.write_text(yaml.safe_dump(out, sort_keys=False))
            print(f"{PROG}: companion config {args.write_config}", flush=True)
        print(f"{PROG}: {len(circles)} obstacles, truth log {args.truth_log}; "
              f"waiting for a vehicle on {args.follow}", flush=True)
        asyncio.run(_follow(follower, served, args.wait_s, args.duration))
    except FollowError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    finally:
        if served is not None:
            served.close()
        truth.close()
        if temp:
            shutil.rmtree(device_dir, ignore_errors=True)
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    summary = follower.summary() | {
        "wall_s": round(wall, 2), "cpu_pct": round(100.0 * cpu / wall, 1) if wall > 0 else None,
        "truth_records": truth.records,
        "sensors": {s.sensor.id: {"path": str(s.path), "samples": s.truth.calls,
                                  "rate_hz": round(s.truth.arrivals.rate_hz, 2)}
                    for s in served.served},
    }
    print(f"{PROG}: stopped after {wall:.1f} s; pose at "
          + ", ".join(f"{k} {v:g} Hz" for k, v in summary["rates_hz"].items()
                      if k in ("GLOBAL_POSITION_INT", "ATTITUDE"))
          + f"; CPU {summary['cpu_pct']}% of a core", flush=True)
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0


async def _follow(follower: Follower, served: ServedLayout, wait_s: float,
                  duration_s: float) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    if math.isfinite(duration_s):
        loop.call_later(duration_s, stop.set)
    with contextlib.suppress(asyncio.CancelledError):
        await follower.run(stop, wait_s, every_second=served.trim)
