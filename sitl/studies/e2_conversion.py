"""E2, radar conversion accuracy (docs/model.md §9): head-on, UAV 8 m/s, obstacle 10 m/s;
RADAR 100 m, 50° FOV, 0.22 m accuracy at 90 Hz; 100 Monte-Carlo runs for each of the
unbiased conversion (Mo 1998), the standard conversion and the identity matrix as R.

The sim step is 1/90 s so each step is one radar scan, and the error is taken over the
first 250 scans from the first detection. Each run's estimate is the active track
nearest the truth (NaN-free lanes only); the truth is the radar's reflection point (the
obstacle surface nearest the UAV along the line of sight, which is what the radar
ranges). RMS over runs and scans, in the world frame: x is along the head-on line
(range), y across it. The three batches use the same 100 noise keys.
Figure ``e2_conversion.png``: RMS error per scan for each matrix.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from companion.batch import EgoBatch, Guidance
from companion.fusion.tracker import TrackerState
from sitl.fastsim.loop import SimSettings, run
from sitl.fastsim.plots import save_xy
from sitl.fastsim.world import build_world
from sitl.studies.encounter import encounter, study_config

MATRICES = ("unbiased", "standard", "identity")
SCANS = 250
DT = 1.0 / 90.0
RANGE_M = 100.0
RADAR = {"id": "radar", "kind": "radar", "range_m": RANGE_M, "fov_deg": 50.0,
         "accuracy_m": 0.22, "rate_hz": 90.0}


def _errors(matrix: str, runs: int, scans: int, seed: int) -> np.ndarray:
    """(scans, runs, 2) track-minus-truth errors (NaN while a lane has no track)."""
    cfg = study_config(8.0, [RADAR], fusion={"radar_conversion": matrix})
    lane, _ = encounter(8.0, 10.0, 0.0, RANGE_M)
    world = build_world([lane] * runs)
    # Start when the surface enters radar range: scans count from the first detection.
    obs = world.obstacles
    closing = 18.0
    t0 = (float(np.hypot(*obs.p0[0, 0])) - obs.radius[0, 0] - RANGE_M) / closing
    err = np.full((scans, runs, 2), np.nan)
    first = int(np.ceil(t0 / DT))

    def hook(step: int, t: float, ego: EgoBatch, tracker: TrackerState | None,
             _g: Guidance) -> None:
        k = step - first
        if tracker is None or not 0 <= k < scans:
            return
        rel = obs.at(t)[:, 0] - ego.pos
        dist = np.hypot(rel[:, 0], rel[:, 1])
        truth = ego.pos + rel * ((dist - obs.radius[:, 0]) / dist)[:, None]
        tr = tracker.tracks
        dx = tr.x[..., 0] - truth[:, None, 0]
        dy = tr.x[..., 2] - truth[:, None, 1]
        d2 = np.where(tr.active, dx * dx + dy * dy, np.inf)
        j = np.argmin(d2, axis=1)
        lanes = np.arange(runs)
        has = np.isfinite(d2[lanes, j])
        err[k, :, 0] = np.where(has, dx[lanes, j], np.nan)
        err[k, :, 1] = np.where(has, dy[lanes, j], np.nan)

    keys = np.random.SeedSequence(seed).spawn(runs)
    run(world, cfg, keys, settings=SimSettings(dt=DT, t_max=(first + scans) * DT + DT),
        on_step=hook)
    return err


def run_e2(out: Path, runs: int = 100, scans: int = SCANS, seed: int = 2) -> dict[str, Any]:
    rows, curves = [], {}
    for m in MATRICES:
        e = _errors(m, runs, scans, seed)
        with warnings.catch_warnings():  # scans before any lane has a track are all-NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            rms = np.sqrt(np.nanmean(e**2, axis=(0, 1)))
            curves[m] = np.sqrt(np.nanmean((e**2).sum(-1), axis=1))
        rows.append({"matrix": m, "rms_x_m": round(float(rms[0]), 4),
                     "rms_y_m": round(float(rms[1]), 4)})
    save_xy(out / "e2_conversion.png", np.arange(1, scans + 1), curves, "scan",
            "RMS position error [m]", "E2: radar CMKF conversions, head-on 8 vs 10 m/s")
    return {"rows": rows}
