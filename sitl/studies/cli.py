"""``sitl study``, ``sitl calibrate`` and ``sitl landscape``: the study's experiments as
commands.

Every study flies the study profile (``--profile``, default ``examples/study/profile.yaml``
from the working directory; docs/simulation.md "The experiments"). Registered on the
``sitl`` parser by ``register``; each handler prints a table (or one
JSON object with ``--json``) and writes its figures under ``--out``. Bad input exits
with code 2 and a one-line message (``companion.cli.args``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.cli.args import non_negative_int, positive_float, positive_int
from sitl.fastsim.cli import emit
from sitl.studies import calibrate
from sitl.studies.e1_yaw_rate import SPEEDS_MPS, run_e1
from sitl.studies.e2_conversion import run_e2
from sitl.studies.e3_range import RANGES_M, run_e3
from sitl.studies.e4_fov import FOVS_DEG, run_e4
from sitl.studies.encounter import DEFAULT_PROFILE, DEFAULT_SEEDS, load_profile, table
from sitl.studies.landscape import run_landscape
from sitl.studies.progress import to_stderr


def _floats(text: str) -> tuple[float, ...]:
    """argparse type: one or more comma-separated numbers (each range-checked by the config)."""
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        values = ()
    if not values:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    return values


def cmd_study(args: argparse.Namespace) -> int:
    out = Path(args.out) / args.name
    profile = load_profile(args.profile)
    if args.name == "e1":
        result = run_e1(out, profile, speeds=args.speeds or SPEEDS_MPS, tol_dps=args.tol,
                        seeds=args.seeds, progress=to_stderr("sitl study e1"))
    elif args.name == "e2":
        result = run_e2(out, profile, runs=args.runs, scans=args.scans)
    elif args.name == "e3":
        result = run_e3(out, profile, ranges=args.ranges or RANGES_M, seeds=args.seeds)
    else:
        result = run_e4(out, profile, fovs=args.fovs or FOVS_DEG, seeds=args.seeds)
    result = {"profile": str(args.profile), **result}
    emit(result, args.json, f"study {args.name} (profile {args.profile})\n"
         f"{table(result['rows'])}\nfigures in {out}/")
    return 0


def cmd_landscape(args: argparse.Namespace) -> int:
    layout = args.layout or args.layouts / f"set_{args.set}.yaml"
    result = {"layout": str(layout), **run_landscape(Path(args.out), layout, args.set, n=args.n,
                                                     seed=args.seed, step_deg=args.step,
                                                     progress=to_stderr("sitl landscape"))}
    emit(result, args.json, f"landscape of set ({args.set}), {args.n} scenarios\n"
         f"{table(result['rows'])}\nfigure in {args.out}/")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``study`` and ``landscape`` to the ``sitl`` parser's subcommands."""
    p = sub.add_parser("study", help="run one of the study's experiments E1-E4")
    p.add_argument("name", choices=("e1", "e2", "e3", "e4"), help="which experiment")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", default="out/study", help="figure folder")
    p.add_argument("--profile", type=Path, default=DEFAULT_PROFILE,
                   help="study profile YAML (docs/simulation.md \"The experiments\")")
    p.add_argument("--seeds", type=positive_int, default=DEFAULT_SEEDS,
                   help="e1, e3, e4: noise draws per setting (lanes of one batch)")
    p.add_argument("--speeds", type=_floats, help="e1: speeds in m/s (default 8,...,15)")
    p.add_argument("--tol", type=positive_float, default=1.0,
                   help="e1: ω bisection tolerance, °/s")
    p.add_argument("--runs", type=positive_int, default=100, help="e2: Monte-Carlo runs")
    p.add_argument("--scans", type=positive_int, default=250, help="e2: scans per run")
    p.add_argument("--ranges", type=_floats, help="e3: sensor ranges in m (default "
                   + ",".join(f"{r:g}" for r in RANGES_M) + ")")
    p.add_argument("--fovs", type=_floats, help="e4: FOVs in degrees, 0 = fixed laser "
                   "(default " + ",".join(f"{f:g}" for f in FOVS_DEG) + ")")
    p.set_defaults(func=cmd_study)

    calibrate.register(sub)

    p = sub.add_parser("landscape", help="metric f(β) of a symmetric set over β = 0...70°")
    p.add_argument("--set", default="a", choices=("a", "b", "c", "d"), help="study set")
    p.add_argument("--layout", type=Path, help="override the set's layout file")
    p.add_argument("--layouts", type=Path, default=Path("examples/layouts"),
                   help="folder holding set_<x>.yaml, from the working directory")
    p.add_argument("--n", type=positive_int, default=50, help="number of scenarios")
    p.add_argument("--seed", type=non_negative_int, default=1, help="scenario and noise seed")
    p.add_argument("--step", type=positive_float, default=2.0, help="β grid step in degrees")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", default="out/landscape", help="figure folder")
    p.set_defaults(func=cmd_landscape)
