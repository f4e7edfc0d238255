"""E1, yaw-rate capability vs speed (docs/model.md §9): head-on, an obstacle of radius 2 m
(safety margin 2 m: R_s = 4 m) flying at the UAV's own speed towards it; forward RADAR,
50° FOV, 120 m (the profile's ``e1_radar``).

For each V the study lowers ω_max until the UAV can no longer avoid without breaching
R_s. We bisect ω_max on [``LOW_DPS``, ``HIGH_DPS``] to ``tol_dps`` (assuming, as the
study's procedure does, that a faster-turning UAV avoids whenever a slower one does).
A probe flies every speed over ``seeds`` noise draws, all as lanes of one batch, each
speed at its own ω (``omega_lanes``), and a speed passes when the majority of its seeds
keep R_s. The row gives the smallest ω_max that still avoided, the roll of that
coordinated turn φ = atan(ω V / g) (``companion.avoid.limits.coordinated_roll``) and the
outcome over the seeds at that ω (``encounter.outcome``). NaN if even ``HIGH_DPS``
breaches. ``d_free_m`` (``min_yaw_rates``) is the median d_min at ``HIGH_DPS``: the
field's own clearance, which the turn limit then erodes; with too small a margin
ω_min measures nothing but that margin (issue 13, point 5).

Figures: ``e1_yaw_rate.png`` (ω_min with its linear fit, and the roll, vs V) and
``e1_trajectories.png`` (the median run at ω_min for every V).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from companion.avoid.limits import coordinated_roll
from companion.config import Config
from sitl.fastsim.loop import RunResult, SimSettings, run
from sitl.fastsim.world import World, build_world
from sitl.studies.encounter import (
    DEFAULT_SEEDS,
    encounter,
    median_lane,
    outcome,
    seed_keys,
    study_config,
)
from sitl.studies.figures import save_e1, save_overlay
from sitl.studies.progress import Progress, quiet

SPEEDS_MPS = tuple(float(v) for v in range(8, 16))
LOW_DPS = 5.0
HIGH_DPS = 360.0
DT = 0.05
SENSOR = "e1_radar"
MAX_HALVINGS = 52  # (HIGH - LOW) / 2**52 is below one ulp at HIGH: no finer bisection exists


def omega_lanes(cfg: Config, omega_dps: np.ndarray) -> Config:
    """``cfg`` with one ω_max per lane, (B,) in °/s.

    The core takes ω_max as ``float | ndarray`` where it applies it (``limit_turn``, the
    waypoint radius V/ω_max), so per-lane values broadcast like per-lane speeds. The loop
    keeps the array whole, so such a run must not retire lanes: ``_fly`` passes a hook.
    """
    omega = cast(float, np.radians(np.asarray(omega_dps, dtype=float)))
    return replace(cfg, airframe=replace(cfg.airframe, max_yaw_rate_rad_s=omega))


@dataclass(frozen=True)
class Probe:
    """One batch: every speed of ``speeds`` at its ω, over the seeds (lane = i * seeds + k)."""

    world: World
    result: RunResult
    d_min: np.ndarray  # (speeds, seeds)


def _fly(cfg: Config, speeds: np.ndarray, omega_dps: np.ndarray, seed: int, seeds: int,
         record: bool = False) -> Probe:
    lanes, t_max = [], 0.0
    for v in speeds:
        lane, t = encounter(float(v), float(v), 0.0, cfg.sensors[0].range_m)
        lanes += [lane] * seeds
        t_max = max(t_max, t)
    world = build_world(lanes)
    res = run(world, omega_lanes(cfg, np.repeat(omega_dps, seeds)),
              seed_keys(seed, seeds) * len(speeds),
              settings=SimSettings(dt=DT, t_max=t_max, record=record),
              on_step=lambda *_: None)  # a hook: no lane is retired (ω_max is per lane)
    return Probe(world, res, res.d_min[:, 0].reshape(len(speeds), seeds))


def _passes(d: np.ndarray, r_s: float) -> np.ndarray:
    """(speeds,) the majority of seeds kept R_s (no majority breach)."""
    return ~(2 * np.sum(d < r_s, axis=1) > d.shape[1])


@dataclass(frozen=True)
class YawRates:
    """ω_min per speed (NaN: not even HIGH_DPS avoids) and the field's clearance."""

    speeds: np.ndarray
    omega_min_dps: np.ndarray
    d_free_m: np.ndarray  # median d_min at HIGH_DPS
    probes: int


def min_yaw_rates(cfg: Config, speeds: tuple[float, ...], seeds: int, seed: int = 1,
                  tol_dps: float = 1.0, progress: Progress = quiet) -> YawRates:
    """Bisect ω_min for every speed at once (one batch per halving); see the module doc."""
    v = np.asarray(speeds, dtype=float)
    first = _fly(cfg, v, np.full(v.size, HIGH_DPS), seed, seeds)
    r_s = float(first.result.zones.r_s[0, 0])
    ok = _passes(first.d_min, r_s)
    lo, hi = np.full(v.size, LOW_DPS), np.full(v.size, HIGH_DPS)
    probes = 1
    for _ in range(MAX_HALVINGS):  # a tolerance ≤ 0 or below an ulp is never reached
        todo = ok & (hi - lo > tol_dps)
        if not todo.any():
            break
        mid = 0.5 * (lo + hi)
        progress(f"probe {probes + 1}: {int(todo.sum())} of {v.size} speeds, ω band "
                 f"{float(np.max((hi - lo)[todo])):.1f} °/s (to {tol_dps:g})")
        passed = _passes(_fly(cfg, v[todo], mid[todo], seed, seeds).d_min, r_s)
        probes += 1
        idx = np.flatnonzero(todo)
        hi[idx[passed]] = mid[idx[passed]]
        lo[idx[~passed]] = mid[idx[~passed]]
    return YawRates(v, np.where(ok, hi, np.nan), np.median(first.d_min, axis=1), probes)


def run_e1(out: Path, profile: Config, speeds: tuple[float, ...] = SPEEDS_MPS,
           tol_dps: float = 1.0, seed: int = 1, seeds: int = DEFAULT_SEEDS,
           progress: Progress = quiet) -> dict[str, Any]:
    cfg = study_config(profile, SENSOR)
    yr = min_yaw_rates(cfg, speeds, seeds, seed, tol_dps, progress)
    progress(f"bisection done after {yr.probes} probes; flying ω_min for the figures")
    found = np.isfinite(yr.omega_min_dps)
    final = _fly(cfg, yr.speeds[found], yr.omega_min_dps[found], seed, seeds, record=True) \
        if found.any() else None
    rows, drawn = [], []
    r_s, r_c = (float(final.result.zones.r_s[0, 0]), float(final.result.zones.r_c[0, 0])) \
        if final else (math.nan, math.nan)
    j = 0
    for v, w in zip(yr.speeds, yr.omega_min_dps, strict=True):
        row: dict[str, Any] = {"speed_mps": float(v)}
        if not np.isfinite(w) or final is None:
            rows.append({**row, "min_yaw_rate_dps": math.nan, "roll_deg": math.nan,
                         **outcome(np.full(seeds, math.nan), r_s, r_c)})
            continue
        roll = math.degrees(float(coordinated_roll(np.radians(w), np.asarray(v))))
        d = final.d_min[j]
        rows.append({**row, "min_yaw_rate_dps": round(float(w), 2), "roll_deg": round(roll, 2),
                     **outcome(d, r_s, r_c)})
        drawn.append((final.world, final.result, j * seeds + median_lane(d),
                      f"V {v:g} m/s, ω {w:.0f}°/s"))
        j += 1
    save_e1(out / "e1_yaw_rate.png", rows)
    if drawn:
        save_overlay(out / "e1_trajectories.png", drawn, DT,
                     "E1: head-on at equal speed, radar 50°/120 m, at ω_min (median seed)")
    return {"seed": seed, "seeds": seeds, "rows": rows}
