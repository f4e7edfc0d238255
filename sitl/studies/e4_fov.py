"""E4, sensor FOV (docs/model.md §9): 60° angled collision course, obstacle 12 m/s (radius 2 m,
R_s 4 m), UAV 8 m/s, one forward LIDAR (a range every 0.5°, 100 m, 50 Hz, diameter
filter G from p = 0.99, n = 20); FOV 0° is the fixed single-beam laser (388 Hz).

The sim step is 1/50 s so the LIDAR delivers every scan. The obstacle comes from the
UAV's front right, crossing to its left. Figure ``e4_fov.png``: the trajectories of
every FOV overlaid.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sitl.fastsim.plots import save_trajectories
from sitl.studies.encounter import encounter, fly, outcome, study_config

FOVS_DEG = (0.0, 20.0, 30.0, 40.0, 52.0, 60.0, 66.0, 70.0, 80.0)
DT = 0.02
RANGE_M = 100.0


def _sensor(fov: float) -> dict[str, Any]:
    if fov == 0.0:
        return {"id": "laser", "kind": "laser", "range_m": RANGE_M}
    return {"id": "lidar", "kind": "lidar", "range_m": RANGE_M, "fov_deg": fov,
            "angular_step_deg": 0.5, "rate_hz": 50.0}


def run_e4(out: Path, fovs: tuple[float, ...] = FOVS_DEG, seed: int = 4) -> dict[str, Any]:
    rows, drawn = [], []
    for fov in fovs:
        cfg = study_config(8.0, [_sensor(fov)], fusion={"diameter_p": 0.99, "diameter_n": 20})
        lane, t_max = encounter(8.0, 12.0, 60.0, RANGE_M)
        world, res = fly(cfg, lane, t_max, DT, seed)
        rows.append({"fov_deg": fov, **outcome(res)})
        drawn.append((world, res, 0, "fixed laser" if fov == 0.0 else f"FOV {fov:g}°"))
    save_trajectories(out / "e4_fov.png", drawn, DT,
                      "E4: forward LIDAR, 60° crossing obstacle 12 m/s, UAV 8 m/s")
    return {"rows": rows}
