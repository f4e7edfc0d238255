"""``sitl calibrate e1``: fit the guidance values the study leaves unstated, on E1 alone.

The study does not state the action margin R_a (``avoidance.r_a_m``), the swirl gain S_m
(``avoidance.swirl_gain``) or the cut-off θ_c (``avoidance.cutoff_deg``). Its E1 finding
does constrain them: the minimum yaw rate that keeps R_s grows linearly with speed,
through the origin, at about 11 °/s per m/s over 8 → 15 m/s. So we fly E1
(``e1_yaw_rate.min_yaw_rates``: every speed, ``seeds`` noise draws, one batch per
bisection halving) at each point of a grid of (R_a, S_m, θ_c) and keep the point that
minimises

    SSE = Σ_V (ω_min(V) − k V)²,  k = ``target_slope`` (11 °/s per m/s).

A point where some speed cannot keep R_s even at 360 °/s (the field's own path breaches)
has SSE = ∞: it cannot be the fit, which is what makes ω_min meaningful (issue 13 point
5: with R_a = 20 m, S_m = 2 the field clears R_s by 0.87 m and ω_min only measures how
fast the turn limit eats that margin). ``d_free_m`` (the clearance at 360 °/s) is
reported per speed so the margin the fit leaves is visible.

A grid, not an optimiser: ω_min comes from a bisection on a noisy closed loop, so the
SSE is piecewise constant in (R_a, S_m); a gradient or simplex method stalls on its
plateaus, and a grid also shows how flat the optimum is. The result is written as
``calibration.json`` and as ``profile.yaml`` (the profile with the fitted values) under
``--out``; the committed ``examples/study/profile.yaml`` is then edited by hand, once:
E2-E4 are predictions, not fits.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from companion.cli.args import non_negative_int, positive_float, positive_int
from companion.config import Config, dump_config
from sitl.fastsim.cli import emit
from sitl.studies import e1_yaw_rate as e1
from sitl.studies.encounter import DEFAULT_PROFILE, load_profile, study_config, table
from sitl.studies.figures import STUDY_E1_SLOPE, linear_fits, save_e1
from sitl.studies.progress import Progress, quiet, to_stderr

TARGET_SLOPE = STUDY_E1_SLOPE  # °/s per m/s: the study's E1 finding (docs/model.md §9)
R_A_GRID = (11.0, 12.0, 13.0, 14.0, 15.0, 16.0)
SWIRL_GRID = (4.0, 8.0, 12.0, 20.0)
CUTOFF_GRID = (90.0,)


@dataclass(frozen=True)
class Sizes:
    """The default speeds, seeds, tolerance and grid (``--quick``: a coarse one)."""

    speeds: tuple[float, ...]
    seeds: int
    tol: float
    r_a: tuple[float, ...]
    swirl: tuple[float, ...]


FULL = Sizes(e1.SPEEDS_MPS, 5, 1.0, R_A_GRID, SWIRL_GRID)
QUICK = Sizes((8.0, 11.0, 15.0), 3, 2.0, (12.0, 13.0, 14.0), (8.0, 20.0))


@dataclass(frozen=True)
class Point:
    """One grid point's E1: ω_min and the field's clearance per speed, and its SSE."""

    r_a_m: float
    swirl_gain: float
    cutoff_deg: float
    omega_min_dps: tuple[float, ...]
    d_free_m: tuple[float, ...]
    sse: float


Evaluate = Callable[[Config, tuple[float, ...], int, int, float], e1.YawRates]


def sse(speeds: np.ndarray, omega: np.ndarray, slope: float) -> float:
    """Σ (ω − k V)²; ∞ if any ω_min is missing (R_s not kept at any yaw rate)."""
    if not np.all(np.isfinite(omega)):
        return math.inf
    return float(np.sum((omega - slope * speeds) ** 2))


def fitted(profile: Config, r_a_m: float, swirl_gain: float, cutoff_deg: float) -> Config:
    """The profile with one grid point's guidance values."""
    return replace(profile, avoidance=replace(profile.avoidance, r_a_m=r_a_m,
                                              swirl_gain=swirl_gain,
                                              cutoff_rad=math.radians(cutoff_deg)))


def calibrate(profile: Config, speeds: tuple[float, ...], r_a: tuple[float, ...],
              swirl: tuple[float, ...], cutoffs: tuple[float, ...], seeds: int, seed: int = 1,
              tol_dps: float = 1.0, slope: float = TARGET_SLOPE,
              evaluate: Evaluate | None = None, progress: Progress = quiet) -> list[Point]:
    """Every grid point, best (smallest SSE) first; ties keep the grid order.

    ``evaluate`` (default ``e1.min_yaw_rates``) flies E1 for one grid point's config."""
    evaluate = evaluate or e1.min_yaw_rates
    v = np.asarray(speeds, dtype=float)
    points: list[Point] = []
    grid = list(itertools.product(r_a, swirl, cutoffs))
    for ra, sm, cut in grid:
        progress(f"grid point {len(points) + 1} of {len(grid)}: R_a {ra:g} m, S_m {sm:g}, "
                 f"θ_c {cut:g}°")
        cfg = study_config(fitted(profile, ra, sm, cut), e1.SENSOR)
        yr = evaluate(cfg, speeds, seeds, seed, tol_dps)
        points.append(Point(ra, sm, cut, tuple(float(w) for w in yr.omega_min_dps),
                            tuple(round(float(d), 3) for d in yr.d_free_m),
                            sse(v, yr.omega_min_dps, slope)))
    return sorted(points, key=lambda p: p.sse)  # stable: ties keep the grid order


def report(points: list[Point], speeds: tuple[float, ...], seeds: int, slope: float
           ) -> dict[str, Any]:
    """The JSON of a calibration: the best point, its fits and residuals, the whole grid."""
    best = points[0]
    v = np.asarray(speeds, dtype=float)
    w = np.asarray(best.omega_min_dps, dtype=float)
    fit = linear_fits(v, w)
    return {
        "target_slope_dps_per_mps": slope, "speeds_mps": list(speeds), "seeds": seeds,
        "fitted": {"r_a_m": best.r_a_m, "swirl_gain": best.swirl_gain,
                   "cutoff_deg": best.cutoff_deg},
        "sse": best.sse, "rms_residual_dps": math.sqrt(best.sse / v.size),
        "slope_dps_per_mps": round(fit["slope"], 3),
        "intercept_dps": round(fit["intercept"], 3),
        "slope_through_origin_dps_per_mps": round(fit["slope_origin"], 3),
        "rows": [{"speed_mps": float(s), "min_yaw_rate_dps": round(float(o), 2),
                  "target_dps": round(slope * float(s), 2),
                  "residual_dps": round(float(o) - slope * float(s), 2),
                  "residual_fit_dps": round(float(o) - fit["slope"] * float(s)
                                            - fit["intercept"], 2),
                  "d_free_m": d}
                 for s, o, d in zip(v, w, best.d_free_m, strict=True)],
        "grid": [{"r_a_m": p.r_a_m, "swirl_gain": p.swirl_gain, "cutoff_deg": p.cutoff_deg,
                  "sse": p.sse, "omega_min_dps": [round(o, 2) for o in p.omega_min_dps],
                  "min_d_free_m": min(p.d_free_m)} for p in points],
    }


def _floats(text: str) -> tuple[float, ...]:
    """argparse type: comma-separated positive numbers."""
    try:
        values = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        values = ()
    if not values or not all(math.isfinite(x) and x > 0 for x in values):
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers > 0, got {text!r}")
    return values


def cmd_calibrate(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile)
    q = QUICK if args.quick else FULL
    speeds, seeds, tol = args.speeds or q.speeds, args.seeds or q.seeds, args.tol or q.tol
    grid = (args.r_a or q.r_a, args.swirl or q.swirl, args.cutoffs or CUTOFF_GRID)
    points = calibrate(profile, speeds, *grid, seeds=seeds, seed=args.seed, tol_dps=tol,
                       slope=args.slope, progress=to_stderr("sitl calibrate e1"))
    result = {"profile": str(args.profile), "seed": args.seed,
              **report(points, speeds, seeds, args.slope)}
    out = Path(args.out) / "e1"
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.json").write_text(json.dumps(result, indent=1) + "\n")
    best = result["fitted"]
    if math.isfinite(points[0].sse):
        doc = dump_config(fitted(profile, best["r_a_m"], best["swirl_gain"], best["cutoff_deg"]))
        (out / "profile.yaml").write_text(
            "# written by `sitl calibrate e1`: the study profile with the fitted values\n"
            + yaml.safe_dump(doc, sort_keys=False))
        save_e1(out / "e1_calibrated.png", result["rows"])
    text = "\n".join([
        f"calibrate e1: {len(points)} grid points, speeds {','.join(f'{s:g}' for s in speeds)}"
        f" m/s, {seeds} seeds, target {args.slope:g} °/s per m/s",
        f"fitted  r_a_m {best['r_a_m']:g}  swirl_gain {best['swirl_gain']:g}  "
        f"cutoff_deg {best['cutoff_deg']:g}  (SSE {result['sse']:.1f}, RMS residual "
        f"{result['rms_residual_dps']:.2f} °/s)",
        f"fit     ω_min = {result['slope_dps_per_mps']:.3f}·V {result['intercept_dps']:+.2f} "
        f"°/s; through the origin {result['slope_through_origin_dps_per_mps']:.3f}·V",
        table(result["rows"]), f"written to {out}/"])
    emit(result, args.json, text)
    return 0 if math.isfinite(points[0].sse) else 1


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``calibrate`` to the ``sitl`` parser's subcommands."""
    p = sub.add_parser("calibrate", help="fit the study's unstated guidance values on E1")
    p.add_argument("name", choices=("e1",), help="what to calibrate on (E1 only)")
    p.add_argument("--profile", type=Path, default=DEFAULT_PROFILE, help="study profile YAML")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", default="out/calibrate", help="result folder")
    p.add_argument("--seeds", type=positive_int, help="noise draws per speed (default 5)")
    p.add_argument("--seed", type=non_negative_int, default=1, help="base noise seed")
    p.add_argument("--speeds", type=_floats, help="speeds in m/s (default 8,...,15)")
    p.add_argument("--tol", type=positive_float, help="ω bisection tolerance, °/s (default 1)")
    p.add_argument("--slope", type=positive_float, default=TARGET_SLOPE,
                   help="target slope of ω_min(V), °/s per m/s")
    p.add_argument("--r-a", dest="r_a", type=_floats, help="R_a grid, m (default "
                   + ",".join(f"{x:g}" for x in R_A_GRID) + ")")
    p.add_argument("--swirl", type=_floats, help="S_m grid (default "
                   + ",".join(f"{x:g}" for x in SWIRL_GRID) + ")")
    p.add_argument("--cutoffs", type=_floats, help="θ_c grid, ° (default 90)")
    p.add_argument("--quick", action="store_true",
                   help="coarse: 3 speeds, 3 seeds, tol 2 °/s, a 3 x 2 grid")
    p.set_defaults(func=cmd_calibrate)
