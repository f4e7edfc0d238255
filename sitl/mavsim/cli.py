"""``sitl autopilot``: the emulated ArduPlane in real time, for ground stations and companions.

Runs until SIGINT/SIGTERM, then closes its sockets and the truth log. ``--gcs`` and
``--companion`` take ArduPilot SITL-style endpoints (``udp:HOST:PORT`` sends to a client
listening there, ``udpin:HOST:PORT`` listens); ``--speedup K`` runs the clock K times faster.
``--lw20-pty PATH --layout FILE`` also serves the layout's LW20/C on a pty behind PATH,
seeing this vehicle's world (``sitl.mavsim.lw20_truth``): the multi-process tier's laser.
``--boot S`` powers on as ArduPlane does (INITIALISING and no home for S seconds, then
INITIAL_MODE); ``--param NAME=VALUE`` sets an ArduPlane parameter (repeatable).
``--signing-key FILE`` signs every channel with the key in FILE (32 raw bytes, 64 hex
digits or a MAVProxy passphrase, as the companion's ``mavlink.signing.key_file``) and drops
unsigned frames as ArduPilot does (docs/mavlink_sitl.md "Signing").
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from companion.cli.args import positive_float
from companion.config import ConfigError, load_config
from companion.errors import ConfigFileError
from companion.link.signing import load_key
from sitl.fastsim.world import Circle
from sitl.flight.params import ParamError
from sitl.mavsim.harness import Sitl, SitlConfig
from sitl.mavsim.links import EndpointError
from sitl.mavsim.lw20_truth import LayoutSensorError, attach_lw20, lw20_sensor
from sitl.mavsim.missions import MissionFileError, load_mission
from sitl.mavsim.plane import EMULATED, MODE_NAMES

MODES_BY_NAME = {MODE_NAMES[num]: num for num in EMULATED}


def _param(text: str) -> tuple[str, float]:
    """``NAME=VALUE``: an ArduPlane parameter (checked against the table when the SITL starts)."""
    name, sep, value = text.partition("=")
    try:
        if not (sep and name.strip()):
            raise ValueError(text)
        return name.strip().upper(), float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"param {text!r}: expected NAME=NUMBER") from exc


def _circle(text: str) -> Circle:
    """``NORTH,EAST,RADIUS[,VN,VE]`` in metres and m/s (local frame about home)."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"obstacle {text!r}: numbers expected") from exc
    if len(vals) not in (3, 5) or vals[2] <= 0:
        raise argparse.ArgumentTypeError(
            f"obstacle {text!r}: expected NORTH,EAST,RADIUS[,VN,VE] with RADIUS > 0")
    vn, ve = (vals[3], vals[4]) if len(vals) == 5 else (0.0, 0.0)
    return Circle(x=vals[1], y=vals[0], radius=vals[2], vx=ve, vy=vn)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("autopilot", help="run the MAVLink SITL vehicle in real time",
                       description=__doc__)
    p.add_argument("--mission", type=Path, help="QGroundControl .plan or QGC WPL 110 file")
    p.add_argument("--gcs", default="udp:127.0.0.1:14550", help="ground-station endpoint")
    p.add_argument("--companion", default="udp:127.0.0.1:14560", help="companion endpoint")
    p.add_argument("--speedup", type=float, default=1.0, help="clock speed-up factor K")
    p.add_argument("--mode", choices=sorted(MODES_BY_NAME), help="initial flight mode")
    p.add_argument("--obstacle", type=_circle, action="append", default=[],
                   metavar="N,E,R[,VN,VE]", help="circular obstacle (repeatable)")
    p.add_argument("--truth-log", type=Path, default=Path("out/sitl/truth.jsonl"),
                   help="JSON-lines truth log of vehicle and obstacles")
    p.add_argument("--duration", type=positive_float, default=float("inf"),
                   help="stop after this many simulated seconds")
    p.add_argument("--lw20-pty", type=Path, metavar="PATH",
                   help="serve the layout's LW20/C on a pty, symlinked at PATH")
    p.add_argument("--layout", type=Path, metavar="FILE",
                   help="the companion's YAML config: the LW20's mount yaw, range and FOV")
    p.add_argument("--lw20-sensor", metavar="ID",
                   help="which laser/lidar of the layout (default: the first)")
    p.add_argument("--boot", type=float, default=0.0, metavar="S",
                   help="power on in INITIALISING for S seconds, then INITIAL_MODE")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="ArduPlane parameter, e.g. GUIDED_P=12000 (repeatable)")
    p.add_argument("--flavour", choices=("ardupilot", "px4"), default="ardupilot",
                   help="the autopilot on the wire: ArduPlane, or PX4 (sitl/mavsim/flavour.py)")
    p.add_argument("--px4-param", type=_param, action="append", default=[],
                   metavar="NAME=VALUE", help="with --flavour px4: COM_OF_LOSS_T=1.0, "
                   "COM_OBL_RC_ACT=5 (repeatable)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file (raw, hex or passphrase)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.speedup > 0:
        print(f"sitl autopilot: --speedup must be > 0, got {args.speedup}", file=sys.stderr)
        return 2
    try:
        mission = tuple(load_mission(args.mission)) if args.mission else ()
    except MissionFileError as exc:
        print(f"sitl autopilot: {exc}", file=sys.stderr)
        return 2
    if args.lw20_pty is not None and args.layout is None:
        print("sitl autopilot: --lw20-pty needs --layout FILE", file=sys.stderr)
        return 2
    try:
        lw20 = lw20_sensor(load_config(args.layout), args.lw20_sensor) if args.lw20_pty else None
    except ConfigFileError as exc:  # its message starts with the path
        print(f"sitl autopilot: --layout {exc}", file=sys.stderr)
        return 2
    except (ConfigError, LayoutSensorError) as exc:
        print(f"sitl autopilot: --layout {args.layout}: {exc}", file=sys.stderr)
        return 2
    try:
        key = load_key(args.signing_key, "--signing-key") if args.signing_key else None
    except ConfigError as exc:
        print(f"sitl autopilot: --signing-key {args.signing_key}: expected {exc.allowed}",
              file=sys.stderr)
        return 2
    try:
        config = SitlConfig(mission=mission, obstacles=tuple(args.obstacle),
                            initial_mode=MODES_BY_NAME[args.mode] if args.mode else None,
                            truth_log=args.truth_log, boot_s=args.boot, params=dict(args.param),
                            signing_key=key, flavour=args.flavour,
                            px4_params=dict(args.px4_param))
    except (ParamError, ValueError) as exc:
        print(f"sitl autopilot: {exc}", file=sys.stderr)
        return 2
    sitl = Sitl(config)
    try:
        sitl.add_udp("gcs", args.gcs)
        sitl.add_udp("companion", args.companion)
    except (EndpointError, OSError) as exc:
        sitl.close()
        print(f"sitl autopilot: {exc}", file=sys.stderr)
        return 2
    emulator = None if lw20 is None else attach_lw20(sitl, lw20, args.lw20_pty)
    stop = {"now": False}

    def _stop(signum: int, frame: object) -> None:
        stop["now"] = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    print(f"sitl autopilot: GCS {args.gcs}, companion {args.companion}, "
          f"speedup {args.speedup:g}, mode {MODE_NAMES[sitl.vehicle.mode]}, "
          f"{len(mission) - 1 if mission else 0} mission items"
          f"{', signed' if key is not None else ''}", flush=True)
    if lw20 is not None:  # the emulator is attached exactly when an LW20 is configured
        print(f"sitl autopilot: LW20 {lw20.id} on {args.lw20_pty}", flush=True)
    try:
        sitl.run_realtime(lambda: stop["now"], args.speedup, args.duration)
    finally:
        if emulator is not None:
            emulator.stop()
        sitl.close()
    chans = sitl.server.channels.values()
    rejected = (f", rejected {sum(c.unsigned_rejected for c in chans)} unsigned and "
                f"{sum(c.bad_signature for c in chans)} badly signed frames"
                if key is not None else "")
    print(f"sitl autopilot: stopped at t={sitl.t_s:.1f} s{rejected}", flush=True)
    return 0
