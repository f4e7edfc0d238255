"""L1 navigation (waypoint legs and loiter circles) and mission waypoint sequencing.

The guidance law is Park, Deyst & How's nonlinear L1 guidance ("A New Nonlinear Guidance
Logic for Trajectory Tracking", AIAA GNC 2004) in the form ArduPilot's AP_L1_Control flies
it, so the SITL turns, captures and circles the way ArduPlane does with the same
NAVL1_PERIOD / NAVL1_DAMPING. Output is a lateral acceleration demand (m/s², + = turn right),
which ``autopilot.roll_for_lateral_accel`` turns into a bank for ``LowLevelAutopilot.set_nav_roll``.

Positions are local (north, east) metres, as in ``AircraftState``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.flight.aircraft import AircraftState

_HALF_PI = 0.5 * math.pi


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    """z of a x b in the (north, east) plane: + when b is clockwise (right) of a."""
    return ax * by - ay * bx


@dataclass(frozen=True)
class L1Params:
    period_s: float = 17.0  # NAVL1_PERIOD
    damping: float = 0.75  # NAVL1_DAMPING

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and 1.0 <= self.period_s <= 60.0):
            raise ValueError(f"L1 period_s must be in [1, 60] s, got {self.period_s}")
        if not (math.isfinite(self.damping) and 0.6 <= self.damping <= 1.0):
            raise ValueError(f"L1 damping must be in [0.6, 1.0], got {self.damping}")


class L1Controller:
    """Lateral-acceleration demand to follow a leg or hold a circle.

    After each call, ``crosstrack_error_m`` is the signed distance from the leg (+ = right of
    it) or from the circle (+ = outside), and ``nav_bearing_rad`` the bearing the law steers to.
    """

    def __init__(self, params: L1Params | None = None) -> None:
        self.params = params or L1Params()
        self.crosstrack_error_m = 0.0
        self.nav_bearing_rad = 0.0
        self.on_circle = False

    def _l1(self, groundspeed: float) -> tuple[float, float]:
        p = self.params
        l1 = max(p.damping * p.period_s * groundspeed / math.pi, 1.0)
        return l1, 4.0 * p.damping * p.damping

    def waypoint(self, s: AircraftState, prev_ne: tuple[float, float],
                 next_ne: tuple[float, float]) -> float:
        """Follow the leg prev -> next; returns the lateral acceleration demand (m/s²)."""
        vn, ve = s.vn_mps, s.ve_mps
        gs = max(math.hypot(vn, ve), 0.1)
        l1, k = self._l1(gs)
        an, ae = prev_ne
        bn, be = next_ne
        abn, abe = bn - an, be - ae
        ab_len = math.hypot(abn, abe)
        # aircraft relative to A
        pn, pe = s.north_m - an, s.east_m - ae
        if ab_len < 1e-3:  # degenerate leg: fly to the point
            abn, abe, ab_len = bn - s.north_m, be - s.east_m, 1.0
        un, ue = abn / ab_len, abe / ab_len
        dist_a = math.hypot(pn, pe)
        along = pn * un + pe * ue
        self.crosstrack_error_m = _cross(un, ue, pn, pe)
        if dist_a > l1 and along / max(dist_a, 1.0) < -0.7071:
            # well behind A: fly to A first
            nu = math.atan2(_cross(vn, ve, -pn, -pe), vn * -pn + ve * -pe)
            self.nav_bearing_rad = math.atan2(-pe, -pn)
        else:
            xtrack_vel = _cross(un, ue, vn, ve)
            ltrack_vel = vn * un + ve * ue
            nu2 = math.atan2(xtrack_vel, ltrack_vel)
            sin_nu1 = max(-0.7071, min(0.7071, self.crosstrack_error_m / l1))
            nu1 = math.asin(sin_nu1)
            nu = -(nu1 + nu2)
            self.nav_bearing_rad = math.atan2(ue, un) - nu1
        nu = max(-_HALF_PI, min(_HALF_PI, nu))
        self.on_circle = False
        return k * gs * gs / l1 * math.sin(nu)

    def loiter(self, s: AircraftState, center_ne: tuple[float, float], radius_m: float,
               direction: int = 1) -> float:
        """Circle ``center_ne`` at ``radius_m``, clockwise for ``direction`` = 1, CCW for -1."""
        if not (math.isfinite(radius_m) and radius_m > 1.0):
            raise ValueError(f"loiter radius must be > 1 m, got {radius_m}")
        if direction not in (1, -1):
            raise ValueError(f"loiter direction must be 1 (CW) or -1 (CCW), got {direction}")
        p = self.params
        vn, ve = s.vn_mps, s.ve_mps
        gs = max(math.hypot(vn, ve), 0.1)
        l1, k = self._l1(gs)
        omega = 2.0 * math.pi / p.period_s
        kx = omega * omega
        kv = 2.0 * p.damping * omega
        rn, re = s.north_m - center_ne[0], s.east_m - center_ne[1]
        dist = max(math.hypot(rn, re), 1e-3)
        un, ue = rn / dist, re / dist
        # capture: L1 toward the centre
        xtrack_cap = _cross(vn, ve, -un, -ue)
        ltrack_cap = vn * -un + ve * -ue
        nu = max(-_HALF_PI, min(_HALF_PI, math.atan2(xtrack_cap, ltrack_cap)))
        acc_cap = k * gs * gs / l1 * math.sin(nu)
        # circle: PD on the radial error plus the centripetal term
        xtrack_err = dist - radius_m
        radial_vel = vn * un + ve * ue  # + outward
        vel_tangent = _cross(un, ue, vn, ve) * direction  # + when going the right way round
        acc_pd = xtrack_err * kx + radial_vel * kv
        if radial_vel > 0.0 and vel_tangent < 0.0:
            acc_pd = max(acc_pd, 0.0)
        acc_ctr = vel_tangent * vel_tangent / max(0.5 * radius_m, radius_m + xtrack_err)
        acc_circ = direction * (acc_pd + acc_ctr)
        self.crosstrack_error_m = xtrack_err
        if xtrack_err > 0.0 and direction * acc_cap < direction * acc_circ:
            self.on_circle = False
            self.nav_bearing_rad = math.atan2(-ue, -un)
            return acc_cap
        self.on_circle = True
        self.nav_bearing_rad = math.atan2(ue, un) + direction * _HALF_PI
        return acc_circ


@dataclass(frozen=True)
class Waypoint:
    north_m: float
    east_m: float
    alt_m: float


def waypoint_reached(north_m: float, east_m: float, prev_ne: tuple[float, float],
                     target_ne: tuple[float, float], radius_m: float) -> bool:
    """ArduPlane's ``reached_waypoint``: inside ``radius_m`` of the target, or past the line
    through it perpendicular to the leg from ``prev_ne`` (so an overshoot never makes the
    aircraft turn back). A leg under 1 m has no direction, so only the radius counts."""
    dn, de = target_ne[0] - north_m, target_ne[1] - east_m
    if math.hypot(dn, de) <= radius_m:
        return True
    ln, le = target_ne[0] - prev_ne[0], target_ne[1] - prev_ne[1]
    return ln * dn + le * de < 0.0 and math.hypot(ln, le) > 1.0


class WaypointSequencer:
    """Which leg of a mission is active; advances when a waypoint is reached.

    Reached = within ``radius_m`` (ArduPlane WP_RADIUS) or past the line through the
    waypoint perpendicular to the leg (so an overshoot never makes the aircraft turn back).
    The first leg starts at the position given to ``start``.
    """

    def __init__(self, waypoints: list[Waypoint], radius_m: float = 15.0,
                 loop: bool = False) -> None:
        if not waypoints:
            raise ValueError("a mission needs at least one waypoint")
        if not (math.isfinite(radius_m) and radius_m > 0.0):
            raise ValueError(f"waypoint radius must be > 0 m, got {radius_m}")
        self.waypoints = list(waypoints)
        self.radius_m = radius_m
        self.loop = loop
        self.index = 0
        self.prev_ne = (waypoints[0].north_m, waypoints[0].east_m)
        self.finished = False

    def start(self, north_m: float, east_m: float, index: int = 0) -> None:
        if not 0 <= index < len(self.waypoints):
            raise ValueError(f"waypoint index {index} out of range 0..{len(self.waypoints) - 1}")
        self.index = index
        self.prev_ne = (north_m, east_m)
        self.finished = False

    @property
    def target(self) -> Waypoint:
        return self.waypoints[self.index]

    def update(self, s: AircraftState) -> bool:
        """Advance past every reached waypoint; True if the active waypoint changed."""
        if self.finished:
            return False
        wp = self.target
        if not waypoint_reached(s.north_m, s.east_m, self.prev_ne, (wp.north_m, wp.east_m),
                                self.radius_m):
            return False
        self.prev_ne = (wp.north_m, wp.east_m)
        if self.index + 1 < len(self.waypoints):
            self.index += 1
        elif self.loop:
            self.index = 0
        else:
            self.finished = True
        return True
