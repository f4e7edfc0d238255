"""``sitl scenarios``: the fast-time simulator's command, and the JSON-or-table output
the ground side's commands share (``emit``).

Registered on the ``sitl`` parser by ``register``; the handler prints a table (or one
JSON object with ``--json``) and writes its figures only when asked (``--plot``).
Bad input (a missing or invalid layout file, a bad size) exits with code 2 and one line
(``companion.cli.args``: the ranges at parse time, a ``ConfigError`` in ``sitl.cli.main``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from companion.cli.args import non_negative_int, positive_int
from companion.config import ConfigError, load_config
from sitl.fastsim.loop import SimSettings, layout_yaws, run
from sitl.fastsim.metrics import collisions, summarise
from sitl.fastsim.plots import save_trajectories
from sitl.fastsim.scenarios import PLACEMENTS, generate

PLOT_TAIL_S = 15.0  # figures fly on this long after the encounter, to show the rejoin


def emit(result: dict[str, Any], as_json: bool, text: str) -> None:
    """Print the result as one JSON object, or the human-readable text."""
    print(json.dumps(result) if as_json else text)


def cmd_scenarios(args: argparse.Namespace) -> int:
    cfg = load_config(args.layout)
    if not cfg.sensors:
        raise ConfigError("sensors", [], "at least one sensor (the simulator has nothing to "
                          "see the obstacle with otherwise)")
    scen = generate(args.n, args.seed, cfg, placement=args.placement)
    res = run(scen.world, cfg, scen.noise_keys, layout_yaws(cfg, scen.n),
              SimSettings(record=args.plot is not None, tail_s=PLOT_TAIL_S))
    summary = summarise(res.d_min, res.zones, res.valid)
    if args.plot is not None:
        failed = collisions(res.d_min, res.zones, res.valid)
        for j in range(scen.n):
            verdict = "COLLISION" if failed[j] else "avoided"
            save_trajectories(Path(args.plot) / f"scenario_{j:03d}.png",
                              [(scen.world, res, j, None)], SimSettings().dt,
                              f"{Path(args.layout).name}, seed {args.seed}, scenario {j} "
                              f"({scen.shapes[j]}, V {scen.world.speed[j]:.1f} m/s): {verdict}")
    d = {"layout": str(args.layout), "seed": args.seed, "placement": args.placement,
         **summary.as_dict()}
    text = "\n".join([f"layout {args.layout}, {scen.n} scenarios, seed {args.seed}, "
                      f"placement {args.placement}",
                      f"metric (Eq. 9)  {d['metric']:.3f}",
                      f"failures        {d['failures']}/{d['n']}",
                      f"close calls     {d['close_calls']}/{d['n']}",
                      f"success rate    {d['success_rate']:.3f}"]
                     + ([f"figures in {args.plot}/"] if args.plot is not None else []))
    emit(d, args.json, text)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``scenarios`` to the ``sitl`` parser's subcommands."""
    p = sub.add_parser("scenarios", help="run a seeded set of random collision-leading scenarios")
    p.add_argument("--layout", required=True, type=Path, help="layout/config YAML")
    p.add_argument("--n", type=positive_int, default=50, help="number of scenarios")
    p.add_argument("--seed", type=non_negative_int, default=1, help="scenario and noise seed")
    p.add_argument("--placement", choices=PLACEMENTS, default="on_path",
                   help="where static obstacles are put (docs/simulation.md \"Placement\")")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--plot", metavar="DIR", help="write one trajectory PNG per scenario")
    p.set_defaults(func=cmd_scenarios)
