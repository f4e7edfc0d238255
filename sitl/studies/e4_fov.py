"""E4, sensor FOV (docs/model.md §9): 60° angled collision course, obstacle 12 m/s (radius
2 m, R_s 4 m), UAV 8 m/s, one forward LIDAR (the profile's ``e4_lidar``: a range every
0.5°, 100 m, 50 Hz, diameter filter G from p = 0.99, n = 20); FOV 0° is the fixed
single-beam laser (``e4_laser``, 388 Hz).

The sim step is 1/50 s so the LIDAR delivers every scan. The obstacle comes from the
UAV's front right, crossing to its left. Each FOV is flown over ``seeds`` noise draws
(the lanes of one batch; row as in E3). Figure ``e4_fov.png``: every FOV's median run on
one plot with the obstacle's zones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from companion.config import Config
from sitl.studies.encounter import (
    DEFAULT_SEEDS,
    encounter,
    fly,
    lane_outcome,
    median_lane,
    study_config,
)
from sitl.studies.figures import save_overlay

FOVS_DEG = (0.0, 20.0, 30.0, 40.0, 52.0, 60.0, 66.0, 70.0, 80.0)
DT = 0.02
UAV_MPS, OBSTACLE_MPS, ANGLE_DEG = 8.0, 12.0, 60.0


def e4_config(profile: Config, fov: float) -> Config:
    """FOV 0: the fixed laser; otherwise the LIDAR at that FOV."""
    if fov == 0.0:
        return study_config(profile, "e4_laser", speed=UAV_MPS)
    return study_config(profile, "e4_lidar", speed=UAV_MPS, fov_deg=fov)


def run_e4(out: Path, profile: Config, fovs: tuple[float, ...] = FOVS_DEG, seed: int = 4,
           seeds: int = DEFAULT_SEEDS) -> dict[str, Any]:
    rows, drawn = [], []
    for fov in fovs:
        cfg = e4_config(profile, fov)
        lane, t_max = encounter(UAV_MPS, OBSTACLE_MPS, ANGLE_DEG, cfg.sensors[0].range_m)
        world, res = fly(cfg, lane, t_max, DT, seed, seeds)
        rows.append({"fov_deg": fov, **lane_outcome(res)})
        drawn.append((world, res, median_lane(res.d_min[:, 0]),
                      "fixed laser" if fov == 0.0 else f"FOV {fov:g}°"))
    save_overlay(out / "e4_fov.png", drawn, DT,
                 f"E4: forward LIDAR, 60° crossing obstacle {OBSTACLE_MPS:g} m/s, "
                 f"UAV {UAV_MPS:g} m/s (median of {seeds} seeds)")
    return {"seed": seed, "seeds": seeds, "rows": rows}
