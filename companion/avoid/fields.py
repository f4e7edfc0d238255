"""Potential fields of Alves (2017) as docs/maths.md (e) writes them: Eq. 7 and Eq. 8.

All fields are dimensionless direction vectors: ‖f_at‖ ≤ 1 and a repulsive term has
magnitude ≤ S_m (``swirl_gain`` > 1, so the swirl dominates the attraction inside R_s).
The sum only sets the commanded *direction*; speed is constant.

Per-track functions take x/y components as separate (B, K) arrays: the guidance step
runs ~400 times per optimiser generation at B = 1500, and stacking/slicing (…, 2)
arrays would cost more than the arithmetic. Every normalisation is guarded, so
coincident points, zero-length legs and a zero field give finite results, never NaN.

Conventions (docs/avoidance.md):
- d0 points from the obstacle to the UAV; the zones are on the distance to the obstacle
  *surface*, d = ‖d0‖ − D/2, so R_c, R_s, R_a are margins and scale with nothing else.
- The swirl goes round the obstacle the shorter way relative to a direction â: the
  desired direction ĝ (``swirl_side: goal``, the paper) or, by default (``cpa``
  [PROP]), the UAV's desired velocity relative to the obstacle, which keeps the UAV
  away from where a moving obstacle will be at the CPA (behind it, not across its
  path). Within ``HEAD_ON_BAND_RAD`` of dead ahead it takes ``head_on_side`` ("right":
  the UAV turns clockwise and leaves the obstacle on its left, rules-of-the-air style).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from companion.config import Airframe, AvoidanceConfig

_TINY = 1e-9
# An obstacle within this angle of dead ahead (or behind) of ĝ is "head-on": the side is
# taken from the config, not from the sign of a cross product dominated by track noise.
HEAD_ON_BAND_RAD = math.radians(2.0)
_HEAD_ON_C = math.sin(HEAD_ON_BAND_RAD)
# χ² (2 dof, 99 %): a track's velocity must differ from zero at this level before the
# ``swirl_side: cpa`` rule uses it [PROP] (significant_velocity).
MOVING_CHI2 = 9.21


def unit_xy(x: np.ndarray, y: np.ndarray, fallback_x: np.ndarray | float,
            fallback_y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ux, uy, norm): (x, y) normalised, or the fallback where the norm is below 1e-9."""
    n = np.sqrt(x * x + y * y)
    ok = n > _TINY
    inv = 1.0 / np.where(ok, n, 1.0)
    return np.where(ok, x * inv, fallback_x), np.where(ok, y * inv, fallback_y), n


def attractive(px: np.ndarray, py: np.ndarray, pcx: np.ndarray, pcy: np.ndarray,
               lx: np.ndarray, ly: np.ndarray, has_next: np.ndarray,
               alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 7: f_at = α (P_c − P)/‖·‖ + (1 − α)(P_n − P_c)/‖·‖, α = 1 at the last waypoint.

    (B,) components: P the UAV, P_c the current waypoint, (lx, ly) the unit leg P_c → P_n
    (path.legs, precomputed per path). A zero-length vector (UAV on the waypoint,
    zero-length leg) contributes 0 instead of NaN.
    """
    ax, ay, _ = unit_xy(pcx - px, pcy - py, 0.0, 0.0)
    a = np.where(has_next, alpha, 1.0)
    b = 1.0 - a
    return a * ax + b * lx, a * ay + b * ly


def obstacle_geometry(dpx: np.ndarray, dpy: np.ndarray, dist: np.ndarray, radius: np.ndarray,
                      gx: np.ndarray, gy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(d̂x, d̂y, d): unit d0 and the distance d = ‖d0‖ − D/2 to the obstacle surface.

    Takes the CPA's Δp = P_obs − P (so d0 = −Δp) and its norm, (B, K), to share them
    with the conflict test; ĝ is (B, 1). At coincident centres d̂ is taken as −ĝ: the
    obstacle is treated as dead ahead (the worst case).
    """
    ok = dist > _TINY
    inv = -1.0 / np.where(ok, dist, 1.0)
    return np.where(ok, dpx * inv, -gx), np.where(ok, dpy * inv, -gy), dist - radius


def swirl_side(ax: np.ndarray, ay: np.ndarray, dx: np.ndarray, dy: np.ndarray,
               head_on_side: str) -> np.ndarray:
    """Instantaneous swirl side σ ∈ {−1, +1}: +1 passes to the right (clockwise).

    â is the unit direction the side is taken against: ĝ (``swirl_side: goal``, the
    paper's rule) or the relative approach û (``cpa``, ``approach_direction``).
    c = â × d̂ (z component); σ = −sign(c), the perpendicular to d0 with positive
    projection on â (the shorter way round); |c| ≤ sin(HEAD_ON_BAND_RAD) is head-on
    (with â = û: d_cpa ≤ ‖Δp‖ sin 2°, a dead-centre approach).
    """
    c = ax * dy - ay * dx
    if head_on_side == "right":  # +1 unless clearly c > 0
        return 1.0 - 2.0 * (c > _HEAD_ON_C)
    return 2.0 * (c < -_HEAD_ON_C) - 1.0


def significant_velocity(vx: np.ndarray, vy: np.ndarray, pxx: np.ndarray, pxy: np.ndarray,
                         pyy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vx, vy) where the track's velocity differs from zero at 99 % (v'P_v⁻¹v > χ²₂), else 0.

    A new track starts with a velocity variance of max_obstacle_speed², and one fixed
    laser beam hardly observes cross-range motion, so an unconfirmed-looking velocity
    would pick the side at random; a static obstacle's track keeps the goal rule until
    its motion is established. P_v = [[pxx, pxy], [pxy, pyy]]; tested without a division
    as v'adj(P_v)v > χ² det P_v (a singular P_v counts as not significant).
    """
    q = vx * vx * pyy - 2.0 * vx * vy * pxy + vy * vy * pxx
    moving = q > MOVING_CHI2 * (pxx * pyy - pxy * pxy)
    return np.where(moving, vx, 0.0), np.where(moving, vy, 0.0)


def cpa_swirl_side(gx: np.ndarray, gy: np.ndarray, speed: np.ndarray, vox: np.ndarray,
                   voy: np.ndarray, dx: np.ndarray, dy: np.ndarray, dist: np.ndarray,
                   r_conf: np.ndarray, head_on_side: str) -> np.ndarray:
    """The ``swirl_side: cpa`` side [PROP]: away from where the obstacle will be at the CPA,
    and behind a crossing obstacle when the CPA offset is too small to keep.

    û = (V ĝ − v_o)/‖·‖ is the UAV's desired velocity relative to the obstacle. With
    m = Δp + Δv t_cpa (the obstacle relative to the UAV at the CPA, Δv = −‖·‖ û) and
    s ⊥ d0, s·(−m) = t_cpa ‖V ĝ − v_o‖ (s·û), so ``swirl_side(û, …)`` is the side with
    s·(−m̂) > 0: the shorter way round in the obstacle's frame, ‖m‖ = ‖Δp‖ |û × d̂|.
    For a static obstacle û = ĝ: the goal rule exactly. Where V ĝ = v_o, û = ĝ.

    Passing behind. On a collision course m ≈ 0 and its side is track noise. At full
    swirl the UAV flies ⊥ d0, so its lateral speed relative to the obstacle is V − b on
    the side the obstacle moves towards (b = its speed along s) and V + b on the other;
    clearing R_conf the m side takes (R_conf − ‖m‖)/(V − b), the far side
    (R_conf + ‖m‖)/(V + b). The far side (behind the obstacle) is sooner when
    ‖m‖ V < R_conf b. b must exceed ‖V ĝ − v_o‖ sin(HEAD_ON_BAND_RAD), the band inside
    which a head-on approach counts as dead-centre, so a static or head-on obstacle's
    velocity noise does not override ``head_on_side``.
    """
    ux, uy, un = unit_xy(speed * gx - vox, speed * gy - voy, gx, gy)
    side = swirl_side(ux, uy, dx, dy, head_on_side)
    b = side * (dx * voy - dy * vox)  # v_o·s on that side
    miss = np.abs(ux * dy - uy * dx) * dist
    behind = (b > un * _HEAD_ON_C) & (miss * speed < r_conf * b)
    return np.where(behind, -side, side)


class Repulsive(NamedTuple):
    """Eq. 8 per obstacle: the force (``fx``, ``fy``), whether it is ``acting`` and whether
    the obstacle is in the ``inner`` ("infinite", d ≤ R_c) zone."""

    fx: np.ndarray
    fy: np.ndarray
    acting: np.ndarray
    inner: np.ndarray


def repulsive(dx: np.ndarray, dy: np.ndarray, d: np.ndarray, side: np.ndarray,
              gx: np.ndarray, gy: np.ndarray, eligible: np.ndarray | np.bool_,
              av: AvoidanceConfig) -> Repulsive:
    """Eq. 8 zones for every eligible obstacle (``Repulsive``).

    Zero when d ≥ R_a or θ = ∠(ĝ, d0) ≤ θ_c (cut-off: obstacle abeam or behind); S_m s
    for d ≤ R_s, decaying linearly to 0 at R_a; s = σ (−d̂y, d̂x). ``inner`` marks
    d ≤ R_c, the "infinite" zone that guidance turns into a course override along d0.
    """
    # θ > θ_c; the 1e-12 keeps an exactly abeam obstacle at θ_c = 90° cut off despite
    # cos(π/2) evaluating to 6e-17 rather than 0.
    acting = eligible & (gx * dx + gy * dy < math.cos(av.cutoff_rad) - 1e-12) & (d < av.r_a_m)
    ramp = np.minimum((av.r_a_m - d) * (1.0 / (av.r_a_m - av.r_s_m)), 1.0)
    gain = ramp * side * acting
    gain *= av.swirl_gain
    return Repulsive(-gain * dy, gain * dx, acting, acting & (d <= av.r_c_m))


def scaled_radii(airframe: Airframe, margin_m: float,
                 t_react_s: float = 1.0) -> tuple[float, float, float]:
    """(R_c, R_s, R_a) margins for a real airframe, after docs/maths.md (e) "[PROP] scaling".

    R_c = margin + b/2 (b the wingspan, margin ≥ 3σ_pos); R_s = max(1.5 R_c, R_c + R_min);
    R_a = max(2 R_s, R_s + R_min + V t_react), R_min = V/ω_max. Never below the paper's
    2:3:6 proportions. R_a carries one turn radius more than docs/maths.md's bound because the
    swirl ramps up from zero at R_a, so the first part of the turn is not at full rate
    (docs/avoidance.md; checked by the closed-loop test).
    """
    a = airframe
    r_min = a.speed_mps / a.max_yaw_rate_rad_s
    r_c = margin_m + 0.5 * a.wingspan_m
    r_s = max(1.5 * r_c, r_c + r_min)
    return r_c, r_s, max(2.0 * r_s, r_s + r_min + a.speed_mps * t_react_s)
