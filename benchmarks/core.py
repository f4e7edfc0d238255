"""Cost of one full core step (fusion_step + guidance_step) per lane, at B = 1 and B = 1500.

The scene is the budget case of docs/core_api: 3 sensors (2 fixed lasers at ±15° and a
forward radar, 50° FOV), 4 static obstacles that all become confirmed tracks (the lasers
each see one, the radar all four), the UAV flying its path at 12 m/s towards them with
the airframe-scaled radii, so after a second the nearest obstacle is inside R_a and the
guidance works with a latched, repelling track: the expensive branch. Detections are
drawn before timing (per-lane Gaussian noise from the sensors' σ), so only the core
functions are timed.

Both batch sizes are measured in the same run, interleaved, each step timed alone; the
figure is the median over steps and repeats (the machine is shared and noisy).

Usage: ``python benchmarks/core.py [--json]``. ``--json`` prints one object
``{"us_per_lane_b1", "us_per_lane_b1500", "ratio", "cpu_ms_b1", "cpu_ms_p99_b1",
"step_ms_b1"}`` with ratio = b1 / b1500 (wall time). ``cpu_ms_*`` is the step's CPU time
(``time.thread_time``): less sensitive to what else runs on a shared machine than the
wall time, and what a slower core scales (docs/companion.md "Onboard cost").
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass

import numpy as np

from companion.avoid.fields import scaled_radii
from companion.avoid.guidance import AvoidState, guidance_step, init_avoid_state
from companion.avoid.path import PathBatch
from companion.batch import EgoBatch, SensorFrameBatch
from companion.config import Airframe, AvoidanceConfig, Config, SensorConfig
from companion.fusion.pipeline import TrackerState, fusion_step, init_tracker

DT = 0.02
WARM_STEPS = 50  # 1 s: tracks confirmed, nearest obstacle inside R_a
TIMED_STEPS = 60
REPEATS = 5
BIG = 1500
# Obstacles in the body frame at t = 0: (bearing deg, range m, diameter m)
OBSTACLES = ((15.0, 50.0, 2.0), (-15.0, 45.0, 1.5), (0.0, 36.0, 2.0), (-8.0, 80.0, 1.0))
SPEED = 12.0


def make_config() -> Config:
    af = Airframe(speed_mps=SPEED, max_yaw_rate_rad_s=math.radians(168.0))
    r_c, r_s, r_a = scaled_radii(af, 0.5)
    lasers = tuple(SensorConfig(id=f"laser{i}", kind="laser", mount_yaw_rad=math.radians(y),
                                range_m=100.0, fov_rad=math.radians(0.3), accuracy_m=0.2,
                                rate_hz=388.0) for i, y in enumerate((15.0, -15.0)))
    radar = SensorConfig(id="radar", kind="radar", range_m=120.0, fov_rad=math.radians(50.0),
                         accuracy_m=0.22, rate_hz=90.0)
    return Config(airframe=af, sensors=(*lasers, radar),
                  avoidance=AvoidanceConfig(r_c_m=r_c, r_s_m=r_s, r_a_m=r_a))


def _frames(cfg: Config, b: int, t: float, rng: np.random.Generator
            ) -> tuple[EgoBatch, list[SensorFrameBatch]]:
    """Ego at time t (straight east) and each sensor's noisy look at the static obstacles."""
    pos = np.zeros((b, 2))
    pos[:, 0] = SPEED * t
    ego = EgoBatch(pos=pos, heading=np.zeros(b), speed=np.full(b, SPEED))
    centres = np.array([[r * math.cos(math.radians(a)), r * math.sin(math.radians(a))]
                        for a, r, _ in OBSTACLES])
    radii = np.array([d / 2 for _, _, d in OBSTACLES])
    rel = centres[None, :, :] - pos[:, None, :]  # (B, 4, 2)
    dist = np.hypot(rel[..., 0], rel[..., 1])
    bearing = np.arctan2(rel[..., 1], rel[..., 0])
    frames = []
    for i, s in enumerate(cfg.sensors):
        sig_r, sig_a = s.sigma_range_m, s.sigma_bearing_rad
        yaw = np.full(b, s.mount_yaw_rad)
        off = bearing - s.mount_yaw_rad
        if s.kind == "laser":
            # the beam hits the obstacle whose disc it crosses (nearest surface)
            lateral = dist * np.abs(np.sin(off))
            hit = (np.cos(off) > 0) & (lateral < radii)
            surf = np.where(hit, dist * np.cos(off) - np.sqrt(np.maximum(radii**2 - lateral**2,
                                                                         0.0)), np.inf)
            r = surf.min(axis=1, keepdims=True)
            r = np.where(np.isfinite(r) & (r < s.range_m), r + rng.normal(0, sig_r, (b, 1)),
                         np.nan)
            frames.append(SensorFrameBatch("laser", i, r, np.zeros(1), yaw, sig_r, sig_a,
                                           np.ones(b, dtype=bool)))
        else:
            seen = (np.abs(off) <= s.fov_rad / 2) & (dist - radii < s.range_m)
            r = np.where(seen, dist - radii + rng.normal(0, sig_r, dist.shape), np.nan)
            a = off + rng.normal(0, sig_a, off.shape)
            frames.append(SensorFrameBatch("radar", i, r, a, yaw, sig_r, sig_a,
                                           np.ones(b, dtype=bool)))
    return ego, frames


@dataclass
class Lane:
    """One batch size's running state and its per-step timings."""

    b: int
    scenes: list[tuple[EgoBatch, list[SensorFrameBatch]]]
    path: PathBatch
    tracker: TrackerState
    avoid: AvoidState
    times: list[float]
    fusion_times: list[float]
    cpu_times: list[float]
    engaged: float = 0.0
    tracks: float = 0.0


def _new_lane(cfg: Config, b: int, seed: int) -> Lane:
    rng = np.random.default_rng(seed)
    n = WARM_STEPS + TIMED_STEPS
    scenes = [_frames(cfg, b, k * DT, rng) for k in range(n)]
    path = PathBatch(np.tile(np.array([[0.0, 0.0], [400.0, 0.0]]), (b, 1, 1)),
                     np.full(b, 2, dtype=np.int64))
    return Lane(b, scenes, path, init_tracker(b, cfg, len(cfg.sensors)),
                init_avoid_state(path, cfg), [], [], [])


def _step(cfg: Config, lane: Lane, k: int, timed: bool) -> None:
    ego, frames = lane.scenes[k]
    c0 = time.thread_time()
    t0 = time.perf_counter()
    lane.tracker = fusion_step(lane.tracker, frames, ego, k * DT, cfg)
    t1 = time.perf_counter()
    g, lane.avoid = guidance_step(lane.avoid, ego, lane.tracker.tracks, lane.path, DT, cfg,
                                  120.0)
    t2 = time.perf_counter()
    c2 = time.thread_time()
    if timed:
        lane.cpu_times.append(c2 - c0)
        lane.times.append(t2 - t0)
        lane.fusion_times.append(t1 - t0)
        lane.engaged = float(g.engaged.mean())
        tr = lane.tracker.tracks
        lane.tracks = float((tr.active & tr.confirmed).sum(axis=1).mean())


def measure() -> dict[str, float]:
    cfg = make_config()
    runs: dict[int, list[Lane]] = {1: [], BIG: []}
    for rep in range(REPEATS):
        lanes = [_new_lane(cfg, 1, rep), _new_lane(cfg, BIG, rep)]
        for k in range(WARM_STEPS + TIMED_STEPS):
            for lane in lanes:  # interleaved: both sizes see the same machine load
                _step(cfg, lane, k, k >= WARM_STEPS)
        for lane in lanes:
            runs[lane.b].append(lane)
    out: dict[str, float] = {}
    for b, lanes in runs.items():
        total = np.median([t for lane in lanes for t in lane.times])
        fus = np.median([t for lane in lanes for t in lane.fusion_times])
        out[f"step_ms_b{b}"] = total * 1e3
        cpu = [t for lane in lanes for t in lane.cpu_times]
        out[f"cpu_ms_b{b}"] = float(np.median(cpu)) * 1e3
        out[f"cpu_ms_p99_b{b}"] = float(np.percentile(cpu, 99)) * 1e3
        out[f"fusion_ms_b{b}"] = fus * 1e3
        out[f"guidance_ms_b{b}"] = np.median(
            [a - f for lane in lanes for a, f in zip(lane.times, lane.fusion_times, strict=True)]
        ) * 1e3
        out[f"us_per_lane_b{b}"] = total * 1e6 / b
        out[f"engaged_b{b}"] = np.mean([lane.engaged for lane in lanes])
        out[f"tracks_b{b}"] = np.mean([lane.tracks for lane in lanes])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    m = measure()
    ratio = m["us_per_lane_b1"] / m[f"us_per_lane_b{BIG}"]
    if args.json:
        print(json.dumps({"us_per_lane_b1": round(m["us_per_lane_b1"], 3),
                          "us_per_lane_b1500": round(m[f"us_per_lane_b{BIG}"], 3),
                          "ratio": round(ratio, 1),
                          "cpu_ms_b1": round(m["cpu_ms_b1"], 3),
                          "cpu_ms_p99_b1": round(m["cpu_ms_p99_b1"], 3),
                          "step_ms_b1": round(m["step_ms_b1"], 3)}))
        return
    print(f"core step (fusion_step + guidance_step), 3 sensors, K = 4, dt = {DT} s, "
          f"median of {REPEATS} x {TIMED_STEPS} steps")
    print(f"{'B':>6} {'step ms':>9} {'CPU ms':>8} {'fusion ms':>10} {'guidance ms':>12} "
          f"{'us/lane':>9} {'tracks/lane':>12} {'engaged':>8}")
    for b in (1, BIG):
        print(f"{b:>6} {m[f'step_ms_b{b}']:>9.3f} {m[f'cpu_ms_b{b}']:>8.3f} "
              f"{m[f'fusion_ms_b{b}']:>10.3f} "
              f"{m[f'guidance_ms_b{b}']:>12.3f} {m[f'us_per_lane_b{b}']:>9.3f} "
              f"{m[f'tracks_b{b}']:>12.2f} {m[f'engaged_b{b}']:>8.2f}")
    print(f"ratio (per-lane b1 / b{BIG}): {ratio:.1f}  (target >= 25); "
          f"guidance budget at B={BIG}: <= ~0.7 ms")


if __name__ == "__main__":
    main()
