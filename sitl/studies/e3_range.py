"""E3, sensor range (docs/model.md §9): head-on, obstacle 10 m/s, radius 2 m, R_s 4 m,
UAV 8 m/s, one forward RADAR with a 50° FOV (the profile's ``e3_radar``), its range
swept from 8 m to 120 m.

Each range is flown over ``seeds`` noise draws, the lanes of one batch; the row gives
the median d_min (centre distance), the counts of breaches (d_min < R_s) and collisions
(d_min < R_c = the obstacle's circle) and their majority (``encounter.outcome``).
Figure ``e3_range.png``: every range's median run on one plot with the obstacle's zones.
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

RANGES_M = (8.0, 10.0, 15.0, 20.0, 50.0, 120.0)
DT = 0.05
SENSOR = "e3_radar"
UAV_MPS, OBSTACLE_MPS = 8.0, 10.0


def run_e3(out: Path, profile: Config, ranges: tuple[float, ...] = RANGES_M, seed: int = 3,
           seeds: int = DEFAULT_SEEDS) -> dict[str, Any]:
    rows, drawn = [], []
    lane, t_max = encounter(UAV_MPS, OBSTACLE_MPS, 0.0, max(ranges))
    for rng in ranges:
        cfg = study_config(profile, SENSOR, speed=UAV_MPS, range_m=rng)
        world, res = fly(cfg, lane, t_max, DT, seed, seeds)
        rows.append({"range_m": rng, **lane_outcome(res)})
        drawn.append((world, res, median_lane(res.d_min[:, 0]), f"range {rng:g} m"))
    save_overlay(out / "e3_range.png", drawn, DT,
                 f"E3: forward radar (50° FOV), head-on obstacle {OBSTACLE_MPS:g} m/s, "
                 f"UAV {UAV_MPS:g} m/s (median of {seeds} seeds)")
    return {"seed": seed, "seeds": seeds, "rows": rows}
