"""What the studies share: one UAV meeting one obstacle, study configs, tables.

Geometry: the UAV starts at the origin heading east along a straight global path at V;
the obstacle (radius 2 m unless a study says otherwise) reaches the path point the UAV
reaches at t_c, flying at ``angle`` off head-on (0 = straight at the UAV, 60 = the
E4 angled course, from the front right). t_c is chosen so the obstacle starts 30 m beyond
the longest sensor range, so every run begins with nothing in view.

Study zones (docs/model.md §9, E1 and E3: radius 2 m, safety radius 4 m): margins from the
surface r_c = 0 (R_c is the obstacle circle), r_s = 2 m (R_s = 4 m) and an action
margin r_a = ``ACTION_MARGIN_M`` (the study gives none; it must exceed the distance
flown while turning away at closing speed, or no sensor range could matter).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.config import Config, parse_config
from sitl.fastsim.loop import RunResult, SimSettings, run
from sitl.fastsim.world import Circle, Lane, World, build_world

OBSTACLE_RADIUS_M = 2.0
ACTION_MARGIN_M = 20.0
STUDY_AVOIDANCE = {"r_c_m": 0.0, "r_s_m": 2.0, "r_a_m": ACTION_MARGIN_M}


def study_config(speed: float, sensors: list[dict[str, Any]], omega_dps: float = 168.0,
                 fusion: dict[str, Any] | None = None) -> Config:
    """A validated config for one study run (the YAML schema, so the ranges are checked)."""
    return parse_config({"airframe": {"speed_mps": speed, "max_yaw_rate_dps": omega_dps},
                         "sensors": sensors, "avoidance": dict(STUDY_AVOIDANCE),
                         "fusion": fusion or {}})


def encounter(speed: float, obstacle_speed: float, angle_deg: float, sensor_range: float,
              radius: float = OBSTACLE_RADIUS_M) -> tuple[Lane, float]:
    """(lane, t_max) of one collision-course encounter; see the module doc."""
    a = math.pi - math.radians(angle_deg)  # heading of the obstacle (east = 0)
    v_o = obstacle_speed * np.array((math.cos(a), math.sin(a)))
    closing = float(np.hypot(*(v_o - np.array((speed, 0.0)))))
    t_c = (sensor_range + 30.0 + radius) / max(closing, 1e-6)
    p_c = np.array((speed * t_c, 0.0))
    p0 = p_c - v_o * t_c
    far = speed * (t_c + 60.0)
    lane = Lane((Circle(float(p0[0]), float(p0[1]), radius, float(v_o[0]), float(v_o[1])),),
                ((far, 0.0),), speed)
    return lane, t_c + 10.0


def table(rows: list[dict[str, Any]]) -> str:
    """A plain fixed-width table of the rows (the first row's keys are the columns)."""
    cols = list(rows[0])

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.3f}"
        return str(v)

    cells = [[cell(r[c]) for c in cols] for r in rows]
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(cols)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(cols, widths, strict=True))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(r, widths, strict=True)) for r in cells]
    return "\n".join(lines)


def fly(cfg: Config, lane: Lane, t_max: float, dt: float, seed: int) -> tuple[World, RunResult]:
    """Run one recorded encounter closed loop (seeded sensor noise)."""
    world = build_world([lane])
    res = run(world, cfg, [np.random.SeedSequence(seed)],
              settings=SimSettings(dt=dt, t_max=t_max, record=True))
    return world, res


def outcome(res: RunResult) -> dict[str, Any]:
    """d_min, breach (d_min < R_s) and collision (d_min < R_c) of lane 0, obstacle 0."""
    d = float(res.d_min[0, 0])
    return {"d_min_m": round(d, 3), "breach": bool(d < res.zones.r_s[0, 0]),
            "collision": bool(d < res.zones.r_c[0, 0])}
