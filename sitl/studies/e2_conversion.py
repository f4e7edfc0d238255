"""E2, radar conversion accuracy (docs/model.md §9), as the study ran it: head-on, UAV
8 m/s, obstacle 10 m/s; RADAR 100 m, 50° FOV, 0.22 m accuracy at 90 Hz (the profile's
``e2_radar``); 100 Monte-Carlo runs for each conversion: the unbiased (Mo 1998), the
standard, the debiased (Lerro & Bar-Shalom 1993) and the identity matrix as R.

The tracker's study settings (P₀ of the velocity, ``fusion.max_obstacle_speed_mps``, and
the gate, ``fusion.gate_chi2``) come from the profile. The bearing σ is the profile's
rule, ``companion.geometry.sigma_bearing``: the cross-range error at half range is the
accuracy A at 3σ, σ_α = atan(A / (R/2)) / 3 (0.084° for A = 0.22 m, R = 100 m); the
range σ is A/3. Both are in the JSON (``sigma_range_m``, ``sigma_bearing_deg``).

The sim step is 1/90 s so each step is one radar scan, and the error is taken over the
first 250 scans from the first detection. Each run's estimate is the active track
nearest the truth; the truth is the radar's reflection point (the obstacle surface
nearest the UAV along the line of sight, which is what the radar ranges). x is along the
head-on line (range), y across it. The batches use the same 100 noise keys.

"RMS" has two readings and the study does not say which; both are reported per axis:
``rms_x_m`` / ``rms_y_m`` over all runs × scans, √(mean_{k,r} e²), and
``rms_x_avg_m`` / ``rms_y_avg_m`` of the run-averaged error, √(mean_k ē(k)²) with
ē(k) = mean_r e(k, r) (what is left of the error after averaging the runs: its bias).
Figure ``e2_conversion.png``: RMS position error per scan for each conversion.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from companion.batch import EgoBatch, Guidance
from companion.config import Config
from companion.fusion.conversions import METHODS
from companion.fusion.tracker import TrackerState
from sitl.fastsim.loop import SimSettings, run
from sitl.fastsim.plots import save_xy
from sitl.fastsim.world import build_world
from sitl.studies.encounter import encounter, seed_keys, study_config

MATRICES = METHODS  # unbiased, standard, debiased, identity
SCANS = 250
DT = 1.0 / 90.0
SENSOR = "e2_radar"
UAV_MPS, OBSTACLE_MPS = 8.0, 10.0


def _errors(cfg: Config, runs: int, scans: int, seed: int) -> np.ndarray:
    """(scans, runs, 2) track-minus-truth errors (NaN while a lane has no track)."""
    rng_m = cfg.sensors[0].range_m
    lane, _ = encounter(UAV_MPS, OBSTACLE_MPS, 0.0, rng_m)
    world = build_world([lane] * runs)
    # Start when the surface enters radar range: scans count from the first detection.
    obs = world.obstacles
    t0 = (float(np.hypot(*obs.p0[0, 0])) - obs.radius[0, 0] - rng_m) / (UAV_MPS + OBSTACLE_MPS)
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

    run(world, cfg, seed_keys(seed, runs),
        settings=SimSettings(dt=DT, t_max=(first + scans) * DT + DT), on_step=hook)
    return err


def readings(e: np.ndarray) -> dict[str, float]:
    """Both readings of RMS of (scans, runs, 2) errors (see the module doc), NaN-aware."""
    with warnings.catch_warnings():  # scans before any lane has a track are all-NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        all_rs = np.sqrt(np.nanmean(e**2, axis=(0, 1)))
        avg = np.sqrt(np.nanmean(np.nanmean(e, axis=1) ** 2, axis=0))
    return {"rms_x_m": round(float(all_rs[0]), 4), "rms_y_m": round(float(all_rs[1]), 4),
            "rms_x_avg_m": round(float(avg[0]), 4), "rms_y_avg_m": round(float(avg[1]), 4)}


def run_e2(out: Path, profile: Config, runs: int = 100, scans: int = SCANS,
           seed: int = 2) -> dict[str, Any]:
    rows, curves = [], {}
    sensor = study_config(profile, SENSOR).sensors[0]
    for m in MATRICES:
        cfg = study_config(profile, SENSOR, speed=UAV_MPS, fusion={"radar_conversion": m})
        e = _errors(cfg, runs, scans, seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            curves[m] = np.sqrt(np.nanmean((e**2).sum(-1), axis=1))
        rows.append({"matrix": m, **readings(e)})
    save_xy(out / "e2_conversion.png", np.arange(1, scans + 1), curves, "scan",
            "RMS position error [m]", "E2: radar CMKF conversions, head-on 8 vs 10 m/s")
    return {"seed": seed, "runs": runs, "scans": scans,
            "sigma_range_m": round(sensor.sigma_range_m, 5),
            "sigma_bearing_deg": round(math.degrees(sensor.sigma_bearing_rad), 5),
            "bearing_sigma_rule": "atan(A / (R/2)) / 3 (companion.geometry.sigma_bearing)",
            "p0_velocity_sigma_mps": profile.fusion.max_obstacle_speed_mps,
            "gate_chi2": profile.fusion.gate_chi2, "rows": rows}
