"""The metric landscape f(β) of a symmetric sensor set (docs/model.md §9, E5).

f(β) is Eq. 9 summed over one fixed, seeded set of n collision-leading scenarios, for β
on a grid over [0°, 70°]; every β is judged on the same scenarios and noise (one
lock-step batch of n x len(grid) lanes). It is multi-modal and noisy, which is why the
study optimises it with a GA. Figure ``landscape_<set>.png``.

The layout file is always passed in: the study sets live with the user's layouts
(``examples/layouts/set_<x>.yaml`` in the repository), not inside the package.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from companion.config import load_config
from sitl.fastsim.evaluate import evaluate, symmetric_yaws
from sitl.fastsim.plots import save_xy
from sitl.fastsim.scenarios import generate
from sitl.studies.progress import Progress, quiet


def run_landscape(out: Path, layout: Path, set_name: str = "a", n: int = 50, seed: int = 1,
                  step_deg: float = 2.0, progress: Progress = quiet) -> dict[str, Any]:
    """f(β) of the symmetric set in ``layout``; ``set_name`` labels the JSON and figure."""
    cfg = load_config(layout)
    betas = np.arange(0.0, 70.0 + 1e-9, step_deg)
    scenarios = generate(n, seed, cfg)
    yaws = symmetric_yaws(cfg, np.radians(betas))  # refuses a layout without a ±β pair
    progress(f"flying {betas.size} β × {n} scenarios = {betas.size * n} lanes in one batch")
    summaries, _ = evaluate(cfg, scenarios, yaws)
    progress("flown; drawing the figure")
    rows = [{"beta_deg": float(b), **s.as_dict()} for b, s in zip(betas, summaries, strict=True)]
    save_xy(out / f"landscape_{set_name}.png", betas,
            {"f(β)": np.array([r["metric"] for r in rows])}, "β [°]", "metric f (Eq. 9)",
            f"Metric landscape, set ({set_name}), {n} scenarios, seed {seed}")
    return {"set": set_name, "n": n, "seed": seed, "rows": rows}
