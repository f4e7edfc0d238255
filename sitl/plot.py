"""``sitl plot SOURCE``: one flight in plan view, from a truth log or a companion log.

SOURCE is either the SITL's truth log (``truth.jsonl``, sitl/mavsim/truth.py: the
vehicle's true path and mode, the true obstacles) or a companion log directory
(``companion run --log-dir`` or ``companion replay --out``, docs/logs.md: the path the
companion believed, the autopilot mode it confirmed, the obstacles as it tracked them).
The figure, in the plan-view frame every trajectory figure shares
(``sitl.fastsim.plots.plan_axes``), shows the path coloured by the autopilot's mode
(AUTO, GUIDED, ...), each obstacle with its zones R_c, R_s, R_a (margins from the
surface, ``avoidance.*``; ``sitl.fastsim.plots.draw_zones``) and, as arrows along the
path, the course the companion commanded while it steered (ENGAGED). With a truth log,
``--log DIR`` adds that DIR's commanded courses (at the positions the companion believed
it was; both are in the local frame about HOME).

Zones come from ``--config``, else the log's ``config.yaml``, else the defaults.
The figure goes to ``out/plot/<source>.png`` unless ``--out FILE``.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from pymavlink import mavutil

from companion.config import AvoidanceConfig, load_config, parse_config
from companion.errors import CompanionError
from companion.logs.recorder import CONFIG, STEPS, TRACKS
from companion.logs.tables import number, read_table
from companion.replay import find_run
from sitl.fastsim.plots import draw_zones, plan_axes

DEFAULT_OUT = Path("out") / "plot"
MODE_COLOURS = {"AUTO": "C0", "GUIDED": "C3"}
ARROW_EVERY_S = 1.0
ARROW_M = 30.0  # arrow length on the plan (m)


class PlotInputError(CompanionError):
    """SOURCE is neither a truth log nor a companion log (one line, exit 2)."""


@dataclass
class Flight:
    """What the figure draws, in the local ENU plane (m) and compass degrees."""

    title: str
    t: np.ndarray  # (N,) s
    east: np.ndarray
    north: np.ndarray
    modes: list[str]  # (N,) the autopilot mode's name at each sample
    obstacles: list[tuple[float, float, float, str]]  # (east, north, radius, label)
    # the commanded course while engaged: (M,) east, north, course (deg true)
    cmd: tuple[np.ndarray, np.ndarray, np.ndarray] = field(
        default_factory=lambda: (np.zeros(0), np.zeros(0), np.zeros(0)))


def mode_name(mode: int | None) -> str:
    """ArduPlane's name of a mode number (pymavlink's table), ``unknown`` for none."""
    if mode is None:
        return "unknown"
    return str(mavutil.mode_mapping_apm.get(int(mode), mode))


def load_truth(path: Path) -> Flight:
    """A truth log: the vehicle's samples, the obstacles at the closest approach."""
    try:
        records = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()
                   if line.strip()]
        v = [r["vehicle"] for r in records]
        t = np.array([float(r["t"]) for r in records])
        east, north = (np.array([float(x[k]) for x in v]) for k in ("east_m", "north_m"))
        modes = [mode_name(x["mode"]) for x in v]
    except (ValueError, KeyError, TypeError) as exc:
        raise PlotInputError(f"{path}: not a truth log (sitl/mavsim/truth.py): {exc}") from None
    if not records:
        raise PlotInputError(f"{path}: empty truth log")
    clear = [math.inf if r.get("clearance_m") is None else r["clearance_m"] for r in records]
    closest = records[int(np.argmin(clear))]
    obstacles = [(float(o["east_m"]), float(o["north_m"]), float(o["radius_m"]),
                  f"obstacle {o['id']}") for o in closest.get("obstacles", [])]
    return Flight(path.name, t, east, north, modes, obstacles)


def _commanded(steps: list[dict[str, str]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The commanded course while ENGAGED, one arrow per ``ARROW_EVERY_S``."""
    rows, last = [], -math.inf
    for r in steps:
        t = number(r["t_s"])
        if r["phase"] == "engaged" and r["course_cmd_deg"] and t - last >= ARROW_EVERY_S - 1e-6:
            rows.append((number(r["x_m"]), number(r["y_m"]), number(r["course_cmd_deg"])))
            last = t
    a = np.array(rows, dtype=float).reshape(-1, 3)
    return a[:, 0], a[:, 1], a[:, 2]


def load_log(path: Path) -> Flight:
    """A companion log: its steps (believed path, confirmed mode), its tracks' last state."""
    try:
        run = find_run(path)
        steps = read_table(run / STEPS)
        tracks = read_table(run / TRACKS)
    except OSError as exc:
        raise PlotInputError(f"{path}: not a companion log ({exc.strerror}: "
                             f"{Path(exc.filename).name})") from None
    steps = [r for r in steps if r["x_m"]]
    if not steps:
        raise PlotInputError(f"{run}: no step with a position in {STEPS}")
    t = np.array([number(r["t_s"]) for r in steps])
    last: dict[str, dict[str, str]] = {r["track_id"]: r for r in tracks}
    obstacles = [(number(r["x_m"]), number(r["y_m"]), number(r["radius_m"]), f"track {tid}")
                 for tid, r in last.items()]
    return Flight(run.name, t - t[0], np.array([number(r["x_m"]) for r in steps]),
                  np.array([number(r["y_m"]) for r in steps]),
                  [mode_name(int(r["autopilot_mode"])) if r["autopilot_mode"] else "unknown"
                   for r in steps], obstacles, _commanded(steps))


def draw(flight: Flight, av: AvoidanceConfig, out: Path) -> Path:
    """The figure (module docstring) into ``out``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 7))
    seen: set[str] = set()
    start = 0
    for i in range(1, len(flight.modes) + 1):
        if i < len(flight.modes) and flight.modes[i] == flight.modes[start]:
            continue
        name = flight.modes[start]
        end = min(i + 1, len(flight.modes))  # overlap one sample: no gap between runs
        ax.plot(flight.east[start:end], flight.north[start:end], lw=1.6,
                color=MODE_COLOURS.get(name, "C2"), label=None if name in seen else name)
        seen.add(name)
        start = i
    for east, north, r, _label in flight.obstacles:
        draw_zones(ax, (east, north), r, r + av.r_c_m, r + av.r_s_m, r + av.r_a_m)
    ce, cn, course = flight.cmd
    if course.size:
        c = np.radians(course)
        ax.quiver(ce, cn, ARROW_M * np.sin(c), ARROW_M * np.cos(c), color="C1",
                  angles="xy", scale_units="xy", scale=1.0, width=0.005,
                  label="commanded course")
    plan_axes(ax, f"{flight.title}: path by mode, zones R_c/R_s/R_a, commanded course")
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _avoidance(args: argparse.Namespace, log_dir: Path | None) -> AvoidanceConfig:
    if args.config:
        return load_config(args.config).avoidance
    if log_dir is not None and (find_run(log_dir) / CONFIG).is_file():
        return load_config(find_run(log_dir) / CONFIG).avoidance
    return parse_config({}).avoidance


def _run(args: argparse.Namespace) -> int:
    source = Path(args.source)
    if not source.exists():
        raise PlotInputError(f"{source}: no such file or directory")
    log_dir = Path(args.log) if args.log else (source if source.is_dir() else None)
    flight = load_log(source) if source.is_dir() else load_truth(source)
    if args.log and not source.is_dir():
        flight.cmd = load_log(Path(args.log)).cmd
    out = Path(args.out) if args.out else DEFAULT_OUT / f"{source.stem or source.name}.png"
    print(draw(flight, _avoidance(args, log_dir), out))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``plot`` to the ``sitl`` command."""
    p = subparsers.add_parser("plot", help="draw a flight (truth log or companion log dir)")
    p.add_argument("source", help="truth.jsonl (sitl autopilot/fly --truth-log) or a "
                   "companion log directory (companion run --log-dir, companion replay --out)")
    p.add_argument("--log", help="with a truth log: a companion log directory whose "
                   "commanded courses to draw")
    p.add_argument("--config", help="the companion config whose avoidance zones to draw")
    p.add_argument("--out", help=f"the figure (default {DEFAULT_OUT}/<source>.png)")
    p.set_defaults(func=_run)
