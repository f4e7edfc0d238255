"""Fast-time simulator throughput: closed-loop lane-steps per second and one GA generation.

- ``steps_per_s_b1``: one scenario lane of set (a), closed loop (sensors, fusion_step,
  guidance_step, kinematics), steps per wall second (best of 3).
- ``steps_per_s_b1500``: 30 layouts x 50 scenarios of set (a) in one lock-step batch,
  lane-steps per wall second, counting each lane's steps until it finished (a finished
  lane is retired from the batch, so its idle lock-step iterations are not counted).
- ``ratio``: the batching gain, b1500 / b1.
- ``generation_s``: wall time of that 1500-lane batch run to completion, i.e. one
  optimiser generation (30 candidate β, each judged on the same 50 scenarios); the
  scenario set itself is drawn once per optimisation and not timed.

The machine is shared and noisy, so the generation is run ``--repeats`` times (default
3): ``generation_s`` is the median and ``steps_per_s_b1500`` is taken from it;
``generation_runs`` lists every run's time.

Usage: ``python benchmarks/fast_sim.py [--repeats 3] [--json] [--profile]``.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time
from pathlib import Path

import numpy as np
from report import emit

from companion.config import load_config
from sitl.fastsim.evaluate import evaluate, symmetric_yaws
from sitl.fastsim.loop import DEFAULT_SETTINGS
from sitl.fastsim.scenarios import generate

LAYOUT = Path(__file__).resolve().parents[1] / "examples" / "layouts" / "set_a.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeats", type=int, default=3, help="generations; the median is reported")
    ap.add_argument("--profile", action="store_true", help="print where the generations' time goes")
    args = ap.parse_args()
    cfg = load_config(LAYOUT)
    scenarios = generate(50, 1, cfg)
    betas = np.radians(np.linspace(0.0, 70.0, 30))
    yaws = symmetric_yaws(cfg, betas)

    one = generate(1, 7, cfg)
    best_b1 = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        _, res = evaluate(cfg, one, yaws[:1])
        best_b1 = max(best_b1, res.steps / (time.perf_counter() - t0))

    evaluate(cfg, scenarios, yaws[:2])  # warm caches
    prof = cProfile.Profile() if args.profile else None
    runs = []
    for _ in range(max(args.repeats, 1)):
        t0 = time.perf_counter()
        if prof:
            prof.enable()
        _, res = evaluate(cfg, scenarios, yaws)
        if prof:
            prof.disable()
        runs.append(time.perf_counter() - t0)
    gen = statistics.median(runs)
    lane_steps = float(np.ceil(res.t_end / DEFAULT_SETTINGS.dt - 1e-9).sum())
    b1500 = lane_steps / gen
    out = {"steps_per_s_b1": round(best_b1, 1), "steps_per_s_b1500": round(b1500, 1),
           "ratio": round(b1500 / best_b1, 1), "generation_s": round(gen, 3),
           "generation_runs": [round(r, 3) for r in runs],
           "lanes": int(res.d_min.shape[0]), "lockstep_steps": int(res.steps)}
    if prof:
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)
    emit(out, args.json)


if __name__ == "__main__":
    main()
