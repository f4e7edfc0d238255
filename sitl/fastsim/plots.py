"""Paper-style figures of simulated runs (matplotlib, Agg backend: files only, no display).

A trajectory figure shows, per lane: the global path (grey dashes), the flown track
(coloured line, thicker where avoidance was engaged), each obstacle's own track (thin
black line for a moving one) and, at the moment of closest approach, the obstacle with
its zones: R_c filled red (collision), R_s dashed orange (safety), R_a dotted green
(action). A cross marks the UAV's position at that moment, and a diamond where the UAV
is back on the global path after its last engagement (the rejoin). The legend names each
of these; the view is zoomed on the encounter: the closest approaches, the engaged stretch
and the rejoin.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from sitl.fastsim.loop import RunResult
from sitl.fastsim.world import World

REJOIN_M = 1.0  # back on the global path: within this of it after the last engagement


def path_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Each point's (N, 2) distance to the polyline ``path`` (M, 2)."""
    a, b = path[:-1], path[1:]
    ab = b - a
    t = np.einsum("nmk,mk->nm", points[:, None] - a, ab) / np.maximum(
        np.einsum("mk,mk->m", ab, ab), 1e-12)
    foot = a + np.clip(t, 0.0, 1.0)[..., None] * ab
    return np.min(np.hypot(*(points[:, None] - foot).transpose(2, 0, 1)), axis=1)


def rejoin_index(traj: np.ndarray, engaged: np.ndarray, path: np.ndarray) -> int | None:
    """The first sample after the last engaged one that is back within ``REJOIN_M`` of the
    global path, or None (never engaged, or not back by the end of the run)."""
    if not engaged.any():
        return None
    last = int(np.flatnonzero(engaged)[-1])
    back = np.flatnonzero(path_distance(traj[last:], path) <= REJOIN_M)
    return None if back.size == 0 else last + int(back[0])


def draw_lane(ax: Axes, world: World, result: RunResult, lane: int, dt: float,
              color: str = "C0", label: str | None = None) -> list[np.ndarray]:
    """Draw one lane's path, trajectory, obstacles and zones; returns the points the view
    should hold: the closest approaches, the engaged stretch and the rejoin."""
    if result.trajectory is None:
        raise ValueError("the run was not recorded: use SimSettings(record=True)")
    n = int(world.n_waypoints[lane])
    path = np.vstack([world.start_pos[lane], world.waypoints[lane, :n]])
    traj = result.trajectory[:, lane]
    keep = np.isfinite(traj[:, 0])
    traj = traj[keep]
    ax.plot(traj[:, 0], traj[:, 1], color=color, lw=1.2, label=label)
    focus: list[np.ndarray] = []
    if result.engaged is not None:
        eng = np.concatenate([[False], result.engaged[:, lane]])[keep]
        ax.plot(np.where(eng, traj[:, 0], np.nan), np.where(eng, traj[:, 1], np.nan),
                color=color, lw=3.0, alpha=0.6)
        focus += list(traj[eng])
        rejoin = rejoin_index(traj, eng, path)
        if rejoin is not None:
            ax.plot(*traj[rejoin], marker="D", color=color, ms=5)
            focus.append(traj[rejoin])
    times = np.arange(len(traj)) * dt
    obs = world.obstacles
    z = result.zones
    for i in np.flatnonzero(obs.valid[lane]):
        centres = obs.p0[lane, i] + obs.vel[lane, i] * times[:, None]
        dist = np.hypot(*(centres - traj).T)
        k = int(np.argmin(dist))
        c = centres[k]
        focus.append(c)
        if np.any(obs.vel[lane, i] != 0.0):
            ax.plot(centres[:, 0], centres[:, 1], color="k", lw=0.6)
        draw_zones(ax, c, obs.radius[lane, i], z.r_c[lane, i], z.r_s[lane, i],
                   z.r_a[lane, i])
        ax.plot(*traj[k], marker="x", color=color, ms=6)
    ax.plot(path[:, 0], path[:, 1], color="0.6", ls="--", lw=0.8)
    return focus


def legend_key() -> list[Line2D | Patch]:
    """What the marks of ``draw_lane`` mean, for the figure's legend."""
    return [Line2D([], [], color="0.6", ls="--", lw=0.8, label="global path"),
            Line2D([], [], color="0.3", lw=1.2, label="UAV path"),
            Line2D([], [], color="0.3", lw=3.0, alpha=0.6, label="avoidance engaged"),
            Line2D([], [], color="0.3", ls="", marker="x", label="UAV at closest approach"),
            Line2D([], [], color="0.3", ls="", marker="D", ms=5, label="rejoin"),
            Patch(color="k", alpha=0.8, label="obstacle"),
            Line2D([], [], color="k", lw=0.6, label="moving obstacle's track"),
            Patch(color="tab:red", alpha=0.5, label="R_c (collision)"),
            Patch(fill=False, ls="--", color="tab:orange", label="R_s (safety)"),
            Patch(fill=False, ls=":", color="tab:green", label="R_a (action)")]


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
    fig, ax = plt.subplots(figsize=(9.5, 5))
    held: list[np.ndarray] = []
    for j, (world, result, lane, label) in enumerate(items):
        held += draw_lane(ax, world, result, lane, dt, color=f"C{j % 10}", label=label)
    if focus and held:
        lo = np.min(held, axis=0) - 30.0
        hi = np.max(held, axis=0) + 30.0
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    plan_axes(ax, title)
    lanes = [h for h in ax.get_legend_handles_labels()[0] if h.get_label()]
    ax.legend(handles=lanes + legend_key(), fontsize=7, loc="upper left",
              bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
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
