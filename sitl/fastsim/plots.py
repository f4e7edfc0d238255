"""Paper-style figures of simulated runs (matplotlib, Agg backend: files only, no display).

A trajectory figure shows, per lane: the global path (grey dashes), the flown track
(coloured line, thicker where avoidance was engaged), each obstacle's own track (thin
black line for a moving one) and, at the moment of closest approach, the obstacle with
its zones: R_c filled red (collision), R_s dashed orange (safety), R_a dotted green
(action). A cross marks the UAV's position at that moment.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle

from sitl.fastsim.loop import RunResult
from sitl.fastsim.world import World


def draw_lane(ax: Axes, world: World, result: RunResult, lane: int, dt: float,
              color: str = "C0", label: str | None = None) -> list[np.ndarray]:
    """Draw one lane's path, trajectory, obstacles and zones; returns the CPA centres."""
    if result.trajectory is None:
        raise ValueError("the run was not recorded: use SimSettings(record=True)")
    n = int(world.n_waypoints[lane])
    path = np.vstack([world.start_pos[lane], world.waypoints[lane, :n]])
    traj = result.trajectory[:, lane]
    keep = np.isfinite(traj[:, 0])
    traj = traj[keep]
    ax.plot(traj[:, 0], traj[:, 1], color=color, lw=1.2, label=label)
    if result.engaged is not None:
        eng = np.concatenate([[False], result.engaged[:, lane]])[keep]
        ax.plot(np.where(eng, traj[:, 0], np.nan), np.where(eng, traj[:, 1], np.nan),
                color=color, lw=3.0, alpha=0.6)
    times = np.arange(len(traj)) * dt
    obs = world.obstacles
    z = result.zones
    cpas = []
    for i in np.flatnonzero(obs.valid[lane]):
        centres = obs.p0[lane, i] + obs.vel[lane, i] * times[:, None]
        dist = np.hypot(*(centres - traj).T)
        k = int(np.argmin(dist))
        c = centres[k]
        cpas.append(c)
        if np.any(obs.vel[lane, i] != 0.0):
            ax.plot(centres[:, 0], centres[:, 1], color="k", lw=0.6)
        draw_zones(ax, c, obs.radius[lane, i], z.r_c[lane, i], z.r_s[lane, i],
                   z.r_a[lane, i])
        ax.plot(*traj[k], marker="x", color=color, ms=6)
    ax.plot(path[:, 0], path[:, 1], color="0.6", ls="--", lw=0.8)
    return cpas


def draw_zones(ax: Axes, centre: Sequence[float] | np.ndarray, radius: float, r_c: float,
               r_s: float, r_a: float) -> None:
    """One obstacle and its zones, each radius from the centre: R_c filled red, R_s
    dashed orange, R_a dotted green, the obstacle black (every figure draws them so)."""
    c = (float(centre[0]), float(centre[1]))
    ax.add_patch(Circle(c, r_c, color="tab:red", alpha=0.5, lw=0))
    ax.add_patch(Circle(c, r_s, fill=False, ls="--", color="tab:orange"))
    ax.add_patch(Circle(c, r_a, fill=False, ls=":", color="tab:green"))
    ax.add_patch(Circle(c, radius, color="k", alpha=0.8, lw=0))


Drawn = tuple[World, RunResult, int, str | None]  # (world, result, lane, legend label)


def plan_axes(ax: Axes, title: str) -> None:
    """The plan view's frame, shared by every trajectory figure: equal scale, east and
    north in metres, a light grid."""
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title(title)
    ax.grid(True, lw=0.3)


def save_trajectories(path: str | Path, items: Sequence[Drawn], dt: float, title: str,
                      focus: bool = True) -> Path:
    """One figure with the given lanes (possibly of different runs) overlaid.

    ``focus`` zooms on the obstacles' closest-approach positions.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 5))
    cpas: list[np.ndarray] = []
    for j, (world, result, lane, label) in enumerate(items):
        cpas += draw_lane(ax, world, result, lane, dt, color=f"C{j % 10}", label=label)
    if focus and cpas:
        lo = np.min(cpas, axis=0) - 30.0
        hi = np.max(cpas, axis=0) + 30.0
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    plan_axes(ax, title)
    if any(item[3] for item in items):
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def save_xy(path: str | Path, x: np.ndarray, ys: dict[str, np.ndarray], xlabel: str,
            ylabel: str, title: str) -> Path:
    """A line plot of one or more series (E1 yaw-rate curve, the landscape f(β))."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, y in ys.items():
        ax.plot(x, y, marker="o", ms=3, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, lw=0.3)
    if len(ys) > 1:
        ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
