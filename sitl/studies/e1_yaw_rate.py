"""E1, yaw-rate capability vs speed (docs/model.md §9): head-on, an obstacle of radius 2 m
(safety margin 2 m: R_s = 4 m) flying at the UAV's own speed towards it; forward RADAR,
50° FOV, 120 m.

For each V the study lowers ω_max until the UAV can no longer avoid without breaching
R_s. We bisect ω_max on [``LOW_DPS``, ``HIGH_DPS``] to ``tol_dps`` (assuming, as the
study's procedure does, that a faster-turning UAV avoids whenever a slower one does).
A probe flies ``repeats`` runs with different radar noise (one batch, the same keys for
every probe) and passes when the median run keeps R_s: a single noise draw can make an
otherwise safe head-on pass graze R_s. The row gives the smallest ω_max that still
avoided and the roll of that coordinated turn, φ = atan(ω V / g)
(``companion.avoid.limits.coordinated_roll``). NaN if even ``HIGH_DPS`` breaches.
Figures: ``e1_yaw_rate.png`` (ω_min and roll vs V) and ``e1_trajectories.png`` (the run
at ω_min for every V).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.avoid.limits import coordinated_roll
from sitl.fastsim.loop import RunResult, SimSettings, run
from sitl.fastsim.plots import save_trajectories, save_xy
from sitl.fastsim.world import World, build_world
from sitl.studies.encounter import encounter, study_config

SPEEDS_MPS = tuple(float(v) for v in range(8, 16))
LOW_DPS = 5.0
HIGH_DPS = 360.0
DT = 0.05
RANGE_M = 120.0
MAX_HALVINGS = 52  # (HIGH - LOW) / 2**52 is below one ulp at HIGH: no finer bisection exists
RADAR = {"id": "radar", "kind": "radar", "range_m": RANGE_M, "fov_deg": 50.0, "accuracy_m": 0.22}


def _probe(speed: float, omega_dps: float, seed: int,
           repeats: int) -> tuple[bool, tuple[World, RunResult, int]]:
    """Whether the median run of ``repeats`` noise draws keeps R_s; the median lane drawn."""
    cfg = study_config(speed, [RADAR], omega_dps=omega_dps)
    lane, t_max = encounter(speed, speed, 0.0, RANGE_M)
    world = build_world([lane] * repeats)
    res = run(world, cfg, np.random.SeedSequence(seed).spawn(repeats),
              settings=SimSettings(dt=DT, t_max=t_max, record=True))
    d = res.d_min[:, 0]
    median = int(np.argsort(d)[repeats // 2])
    return bool(d[median] >= res.zones.r_s[0, 0]), (world, res, median)


def run_e1(out: Path, speeds: tuple[float, ...] = SPEEDS_MPS, tol_dps: float = 1.0,
           seed: int = 1, repeats: int = 5) -> dict[str, Any]:
    rows, drawn = [], []
    for v in speeds:
        ok, best = _probe(v, HIGH_DPS, seed, repeats)
        if not ok:
            rows.append({"speed_mps": v, "min_yaw_rate_dps": math.nan, "roll_deg": math.nan})
            continue
        lo, hi = LOW_DPS, HIGH_DPS
        for _ in range(MAX_HALVINGS):  # a tolerance ≤ 0 or below an ulp is never reached
            if hi - lo <= tol_dps:
                break
            mid = 0.5 * (lo + hi)
            ok, probe = _probe(v, mid, seed, repeats)
            if ok:
                hi, best = mid, probe
            else:
                lo = mid
        roll = math.degrees(float(coordinated_roll(np.radians(hi), np.asarray(v))))
        rows.append({"speed_mps": v, "min_yaw_rate_dps": round(hi, 2), "roll_deg": round(roll, 2)})
        drawn.append((*best, f"V {v:g} m/s, ω {hi:.0f}°/s"))
    v_axis = np.array([r["speed_mps"] for r in rows])
    save_xy(out / "e1_yaw_rate.png", v_axis,
            {"min yaw rate [°/s]": np.array([r["min_yaw_rate_dps"] for r in rows]),
             "roll [°]": np.array([r["roll_deg"] for r in rows])},
            "UAV speed [m/s]", "degrees (per second)", "E1: minimum yaw rate to keep R_s")
    if drawn:
        save_trajectories(out / "e1_trajectories.png", drawn, DT,
                          "E1: head-on at equal speed, radar 50°/120 m, at ω_min")
    return {"rows": rows}
