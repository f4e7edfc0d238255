"""The 2-D simulated world: circular obstacles, a global path, and the start state of the UAV.

Everything is batched over lanes (leading axis B) so the fast-time simulator can step
thousands of scenarios in lock-step, and the SITL tiers reuse the same world with B = 1.
Obstacles move at constant velocity, ``p(t) = p0 + v t`` (a static obstacle has v = 0),
with a fixed capacity O per lane and a ``valid`` mask, so array shapes never depend on
the scenario. Frames follow ``companion/batch.py``: local ENU-style metres, x east,
y north, angles CCW from +x in radians.

Geometry that *observes* the world (ray casting for lasers and LIDARs, distances to the
obstacle surfaces) lives here too, because every simulated device, fast-time or SITL,
must see the same world in the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.rowwise import min_k

# A finite stand-in for "no obstacle" in invalid slots: far away and never hit.
_FAR = 1.0e9


@dataclass(frozen=True)
class Obstacles:
    """Circular obstacles per lane: centre ``p0 + vel * t``, radius ``radius``.

    Invalid slots (``valid`` False) hold finite don't-care values and are ignored by
    every query in this module.
    """

    p0: np.ndarray  # (B, O, 2) m, centre at t = 0
    vel: np.ndarray  # (B, O, 2) m/s
    radius: np.ndarray  # (B, O) m
    valid: np.ndarray  # (B, O) bool

    def __post_init__(self) -> None:
        b, o = self.radius.shape
        if self.p0.shape != (b, o, 2) or self.vel.shape != (b, o, 2) or self.valid.shape != (b, o):
            raise ValueError(
                f"obstacle arrays disagree: p0 {self.p0.shape}, vel {self.vel.shape}, "
                f"radius {self.radius.shape}, valid {self.valid.shape}")

    @property
    def size(self) -> int:
        """Number of lanes B."""
        return self.radius.shape[0]

    @property
    def capacity(self) -> int:
        """Obstacle slots per lane O."""
        return self.radius.shape[1]

    def at(self, t: float) -> np.ndarray:
        """(B, O, 2) centres at time ``t`` (invalid slots are parked far away)."""
        pos = self.p0 + self.vel * t
        return np.where(self.valid[..., None], pos, _FAR)

    def take(self, lanes: np.ndarray) -> Obstacles:
        """The obstacles of the given lanes (indices may repeat: tiling layouts)."""
        return Obstacles(self.p0[lanes], self.vel[lanes], self.radius[lanes], self.valid[lanes])


@dataclass(frozen=True)
class World:
    """A batch of worlds: obstacles, the global path and the UAV's start state per lane.

    ``waypoints`` (B, W, 2) holds the global path; only the first ``n_waypoints[k]`` of
    lane k are meaningful (the rest repeat the last one, so the arrays stay finite).
    """

    obstacles: Obstacles
    waypoints: np.ndarray  # (B, W, 2) m
    n_waypoints: np.ndarray  # (B,) int
    start_pos: np.ndarray  # (B, 2) m
    start_heading: np.ndarray  # (B,) rad
    speed: np.ndarray  # (B,) m/s, constant airspeed (no wind: ground speed)

    def __post_init__(self) -> None:
        b = self.obstacles.size
        if (self.waypoints.ndim != 3 or self.waypoints.shape[0] != b
                or self.n_waypoints.shape != (b,) or self.start_pos.shape != (b, 2)
                or self.start_heading.shape != (b,) or self.speed.shape != (b,)):
            raise ValueError("world arrays must all have the same lane count B = "
                             f"{b}: waypoints {self.waypoints.shape}, start {self.start_pos.shape}")
        if np.any(self.n_waypoints < 1) or np.any(self.n_waypoints > self.waypoints.shape[1]):
            raise ValueError("n_waypoints must lie in [1, W]")

    @property
    def size(self) -> int:
        return self.obstacles.size

    def take(self, lanes: np.ndarray | list[int]) -> World:
        """The worlds of the given lanes; e.g. ``np.tile(arange(n), layouts)`` repeats a
        scenario set once per candidate layout (the optimiser's batch)."""
        idx = np.asarray(lanes, dtype=np.int64)
        return World(self.obstacles.take(idx), self.waypoints[idx], self.n_waypoints[idx],
                     self.start_pos[idx], self.start_heading[idx], self.speed[idx])


@dataclass(frozen=True)
class Circle:
    """One obstacle, for building worlds by hand (tests, studies, the SITL)."""

    x: float
    y: float
    radius: float
    vx: float = 0.0
    vy: float = 0.0


@dataclass(frozen=True)
class Lane:
    """One scenario, for building worlds by hand."""

    obstacles: tuple[Circle, ...]
    waypoints: tuple[tuple[float, float], ...]
    speed: float
    start: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0


def build_world(lanes: list[Lane] | tuple[Lane, ...], capacity: int | None = None) -> World:
    """Stack hand-written lanes into a padded batch ``World``.

    ``capacity`` fixes O (obstacle slots); by default the largest lane's count (at least 1).
    """
    if not lanes:
        raise ValueError("a world needs at least one lane")
    n_obs = max(len(ln.obstacles) for ln in lanes)
    cap = max(n_obs, 1) if capacity is None else capacity
    if cap < n_obs:
        raise ValueError(f"capacity {cap} < {n_obs} obstacles in a lane")
    w = max(len(ln.waypoints) for ln in lanes)
    b = len(lanes)
    p0 = np.zeros((b, cap, 2))
    vel = np.zeros((b, cap, 2))
    radius = np.ones((b, cap))
    valid = np.zeros((b, cap), dtype=bool)
    wps = np.zeros((b, w, 2))
    n_wp = np.zeros(b, dtype=np.int64)
    for k, ln in enumerate(lanes):
        if not ln.waypoints:
            raise ValueError(f"lane {k} has no waypoints")
        for i, c in enumerate(ln.obstacles):
            if not c.radius > 0:
                raise ValueError(f"lane {k} obstacle {i}: radius must be > 0, got {c.radius}")
            p0[k, i] = (c.x, c.y)
            vel[k, i] = (c.vx, c.vy)
            radius[k, i] = c.radius
            valid[k, i] = True
        pts = np.asarray(ln.waypoints, dtype=float)
        wps[k, : len(pts)] = pts
        wps[k, len(pts):] = pts[-1]
        n_wp[k] = len(pts)
    return World(
        obstacles=Obstacles(p0, vel, radius, valid),
        waypoints=wps,
        n_waypoints=n_wp,
        start_pos=np.array([ln.start for ln in lanes], dtype=float),
        start_heading=np.array([ln.heading for ln in lanes], dtype=float),
        speed=np.array([ln.speed for ln in lanes], dtype=float),
    )


def centre_distance(pos: np.ndarray, centres: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(B, O) distance from the UAV at ``pos`` (B, 2) to each centre (B, O, 2), inf if invalid.

    ``centres`` is ``Obstacles.at(t)``, computed once per step by the caller. The metric
    compares this distance with R_c and R_s, which include the obstacle radius.
    """
    d = np.hypot(centres[..., 0] - pos[:, None, 0], centres[..., 1] - pos[:, None, 1])
    return np.where(valid, d, np.inf)


def cast_rays(origin: np.ndarray, angles: np.ndarray, obstacles: Obstacles, centres: np.ndarray,
              max_range: float, half_divergence: float = 0.0) -> np.ndarray:
    """True range along each ray to the nearest obstacle surface, NaN if nothing in range.

    ``origin`` (B, 2); ``angles`` (B, N) world-frame ray directions; ``centres`` the
    obstacles' centres now (``obstacles.at(t)``, shared by every sensor of the step). A
    beam of half divergence ``half_divergence`` hits a circle when the circle grown by the
    beam's half-width there (``t_ca * tan(half_divergence)``) meets the centre ray: a cheap
    cone test, so a thin laser beam does not slip past a circle's edge between samples.
    A sensor inside a circle reads 0 (it has collided).
    """
    cx = (centres[..., 0] - origin[:, None, 0])[:, None, :]  # (B, 1, O)
    cy = (centres[..., 1] - origin[:, None, 1])[:, None, :]
    ux = np.cos(angles)[..., None]  # (B, N, 1)
    uy = np.sin(angles)[..., None]
    t_ca = cx * ux + cy * uy  # along-ray distance of closest approach (B, N, O)
    perp2 = cx * cx + cy * cy - t_ca * t_ca
    r = obstacles.radius[:, None, :]
    r_eff = r + np.maximum(t_ca, 0.0) * np.tan(half_divergence) if half_divergence > 0.0 else r
    # Hit: the beam meets the circle, and the circle is not wholly behind the sensor.
    hit = (perp2 <= r_eff * r_eff) & (t_ca + r_eff >= 0.0) & obstacles.valid[:, None, :]
    # Range along the centre ray to the true circle; a beam that grazes it with its edge
    # only reads the along-ray distance of closest approach (its nearest lit point).
    rng = np.maximum(t_ca - np.sqrt(np.maximum(r * r - perp2, 0.0)), 0.0)
    rng = min_k(np.where(hit, rng, np.inf).reshape(-1, rng.shape[-1])).reshape(rng.shape[:2])
    return np.where(rng <= max_range, rng, np.nan)
