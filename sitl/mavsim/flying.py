"""Maps the emulated ArduPlane's ``Demand`` onto the flight helper's control primitives.

The only place where mode logic meets ``LowLevelAutopilot`` and ``L1Controller``, so the
MAVLink emulation never re-implements a control loop: a forced roll becomes
``set_roll``, a heading target ``set_course`` with its bank limit (called once per 43002,
so the GUIDED_* loop keeps its state between commands and resets its I term on each), a
leg or a loiter circle the L1 lateral acceleration turned into a navigation bank (L1 with
the live NAVL1_PERIOD / NAVL1_DAMPING); altitude and airspeed go to TECS unless pitch or
throttle are forced.
"""

from __future__ import annotations

from sitl.flight.aircraft import AircraftState
from sitl.flight.autopilot import LowLevelAutopilot, roll_for_lateral_accel
from sitl.flight.navigation import L1Controller, L1Params
from sitl.mavsim.plane import Demand


class FlightControl:
    """Applies one ``Demand`` per autopilot tick; forced roll/pitch/throttle are re-asserted
    each tick while they last and cleared on the first tick without them."""

    def __init__(self, autopilot: LowLevelAutopilot, l1: L1Controller | None = None) -> None:
        self.autopilot = autopilot
        p = autopilot.p
        self.l1 = l1 or L1Controller(L1Params(p.l1_period_s, p.l1_damping))
        self._speed = self._alt = float("nan")  # last targets sent (setters only on change)
        self._forced = True
        self._heading_seq = -1  # the 43002 the course loop is flying (-1: none)

    def apply(self, d: Demand, s: AircraftState) -> None:
        ap = self.autopilot
        if d.airspeed_mps != self._speed:
            self._speed = d.airspeed_mps
            ap.set_airspeed(d.airspeed_mps)
        if d.alt_amsl_m != self._alt:
            self._alt = d.alt_amsl_m
            ap.set_altitude(d.alt_amsl_m)
        if self._forced or d.pitch_rad is not None or d.throttle is not None:
            ap.clear_attitude_override()  # overrides are re-asserted below while they last
        self._forced = d.roll_rad is not None or d.pitch_rad is not None or (
            d.throttle is not None)
        if d.roll_rad is not None:
            ap.set_roll(d.roll_rad)
        elif d.course_rad is not None:
            if d.heading_seq != self._heading_seq or not ap.in_course_hold:
                self._heading_seq = d.heading_seq
                ap.set_course(d.course_rad, d.bank_limit_rad, d.use_heading)
        else:
            self._heading_seq = -1
            p = ap.p
            if (self.l1.params.period_s, self.l1.params.damping) != (p.l1_period_s,
                                                                     p.l1_damping):
                self.l1.params = L1Params(p.l1_period_s, p.l1_damping)
            if d.loiter is not None:
                centre, radius, ccw = d.loiter
                a_lat = self.l1.loiter(s, centre, radius, -1 if ccw else 1)
            elif d.path is not None:
                a_lat = self.l1.waypoint(s, d.path[0], d.path[1])
            else:
                a_lat = 0.0
            ap.set_nav_roll(roll_for_lateral_accel(a_lat, ap.p.roll_limit_rad))
        if d.pitch_rad is not None:
            ap.set_pitch(d.pitch_rad)
        if d.throttle is not None:
            ap.set_throttle(d.throttle)
