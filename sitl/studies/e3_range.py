"""E3, sensor range (docs/model.md §9): head-on, obstacle 10 m/s, radius 2 m, R_s 4 m, UAV 8 m/s,
one forward RADAR with a 50° FOV, its range swept from 8 m to 120 m.

Each range is one closed-loop run with the same noise seed; the row says how close the
UAV came to the obstacle centre and whether it breached R_s or collided (R_c = 2 m).
Figure ``e3_range.png``: every range's trajectory overlaid, each obstacle and its
zones drawn at that run's closest approach.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sitl.fastsim.plots import save_trajectories
from sitl.studies.encounter import encounter, fly, outcome, study_config

RANGES_M = (8.0, 10.0, 15.0, 20.0, 50.0, 120.0)
DT = 0.05


def run_e3(out: Path, ranges: tuple[float, ...] = RANGES_M, seed: int = 3) -> dict[str, Any]:
    rows, drawn = [], []
    for rng in ranges:
        cfg = study_config(8.0, [{"id": "radar", "kind": "radar", "range_m": rng,
                                  "fov_deg": 50.0, "accuracy_m": 0.22}])
        lane, t_max = encounter(8.0, 10.0, 0.0, max(ranges))
        world, res = fly(cfg, lane, t_max, DT, seed)
        rows.append({"range_m": rng, **outcome(res)})
        drawn.append((world, res, 0, f"range {rng:g} m"))
    save_trajectories(out / "e3_range.png", drawn, DT,
                      "E3: forward radar (50° FOV), head-on obstacle 10 m/s, UAV 8 m/s")
    return {"rows": rows}
