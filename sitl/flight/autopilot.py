"""The SITL's low-level fixed-wing autopilot: attitude, TECS-lite energy, and course loops.

It plays the part of ArduPlane's inner loops (AP_RollController / AP_PitchController /
AP_TECS) closely enough for the companion's setpoints to have the same effect: a bank
demand is flown at once, altitude and airspeed are traded through total energy (throttle)
and energy balance (pitch); those inner loops are NOT a port of ArduPilot's code. The one
loop the companion closes its steering on IS ArduPlane's: the ``GUIDED_CHANGE_HEADING``
course/heading hold is ``GuidedHeadingPid`` (ArduPlane/mode_guided.cpp, AC_PID) with the
GUIDED_* parameters, its bank capped by param3's lateral acceleration and ROLL_LIMIT_DEG.

Layers (each runs at the autopilot rate, see ``FlightSim``):

- lateral: roll override (SET_ATTITUDE_TARGET) > navigation roll (L1) > course/heading hold;
- longitudinal: pitch override > TECS-lite pitch; throttle override > TECS-lite throttle;
- inner: roll-rate and pitch-attitude loops with gain scheduling on airspeed and
  conditional-integration anti-windup (an integrator stops when its output saturates in the
  direction it is pushing).

All setters validate: a non-finite target raises ``ValueError`` and in-range clamping keeps
every demand inside the envelope of the shared ``ArduPlaneParams`` (ROLL_LIMIT_DEG,
PTCH_LIM_*_DEG, AIRSPEED_MIN/MAX, TECS_CLMB_MAX/SINK_MAX), read live every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.geometry import G, wrap_angle
from sitl.flight.aircraft import AircraftState, Controls
from sitl.flight.params import ArduPlaneParams

_PI = math.pi
_MIN_ROLL_LIMIT = math.radians(25.0)  # ArduPlane keeps at least this much bank authority


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _finite(name: str, v: float) -> float:
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class AutopilotGains:
    """The emulator's own inner-loop gains (NOT ArduPlane parameters; names in comments are
    the nearest ArduPlane ones). The envelope (roll/pitch limits, airspeed range, climb and
    sink rates) and the GUIDED heading PID are ArduPlane parameters and live in the shared
    ``ArduPlaneParams`` instead.

    Gains are for the project's smalluav model at the reference speed ``v_ref_mps`` and are
    scheduled with airspeed; see docs/jsbsim_sitl.md for how they were chosen.
    """

    v_ref_mps: float = 12.0
    # roll: angle -> rate demand -> aileron
    roll_tau_s: float = 0.35  # RLL2SRV_TCONST
    roll_rate_max: float = math.radians(90.0)  # RLL_RATE_MAX
    roll_ff: float = 0.8  # aileron per rad/s of rate demand at v_ref (RLL_RATE_FF)
    roll_kp: float = 0.15  # aileron per rad/s rate error (RLL_RATE_P)
    roll_ki: float = 0.7  # aileron per rad of integrated roll-rate error (RLL_RATE_I)
    yaw_damp: float = 0.15  # rudder per rad/s of uncoordinated yaw rate (YAW2SRV_DAMP)
    # pitch: attitude -> elevator
    pitch_kp: float = 1.6  # elevator per rad (PTCH_RATE_P-ish, attitude form)
    pitch_kq: float = 0.25  # elevator per rad/s of pitch-rate error
    pitch_ki: float = 1.0  # elevator per rad*s
    # TECS-lite (TECS_*): errors in flight-path units (energy rate / (g V))
    alt_tau_s: float = 4.0  # TECS_TIME_CONST
    speed_tau_s: float = 2.5
    accel_max_mps2: float = 1.5
    thr_ff: float = 1.8  # throttle per rad of demanded energy rate (climb angle)
    thr_kp: float = 1.2  # TECS_THR_DAMP-ish
    thr_ki: float = 0.8  # TECS_INTEG_GAIN (throttle)
    thr_bank: float = 0.25  # TECS_RLL2THR: throttle per (1/cos(phi) - 1)
    bal_kp: float = 0.6  # TECS_PTCH_DAMP-ish
    bal_ki: float = 0.8  # TECS_INTEG_GAIN (pitch)
    vdot_tau_s: float = 0.3  # low-pass on the airspeed derivative


def lowpass_alpha(dt: float, cutoff_hz: float) -> float:
    """AP_Math ``calc_lowpass_alpha_dt``: 1 with no cutoff, 0 with no time step."""
    if cutoff_hz <= 0.0:
        return 1.0
    if dt <= 0.0:
        return 0.0
    return dt / (dt + 1.0 / (2.0 * _PI * cutoff_hz))


class GuidedHeadingPid:
    """ArduPlane's ``g2.guidedHeading``: ``AC_PID::update_error`` with the GUIDED_* gains.

    The MAV_CMD_GUIDED_CHANGE_HEADING (43002) loop of ``ModeGuided::update``
    (ArduPlane/mode_guided.cpp): the course (or heading) error in radians is low-passed at
    GUIDED_FLTE, its derivative at GUIDED_FLTD, the I term integrates at GUIDED_I within
    ±GUIDED_IMAX and only shrinks while the output was saturated (``limit``); the output
    ``P·e + I + D·ė`` is a bank demand in centidegrees. The filters start from the first
    error they see (``reset_filter``) and keep their state for the vehicle's life; each new
    43002 resets only the I term (``reset_I`` in the command handler).
    """

    def __init__(self) -> None:
        self._reset_filter = True
        self._error = 0.0
        self._derivative = 0.0
        self.integrator = 0.0

    def reset_i(self) -> None:
        self.integrator = 0.0

    def update_error(self, error: float, dt: float, limit: bool, p: ArduPlaneParams) -> float:
        """Bank demand [centidegrees] for a heading error [rad] after ``dt`` seconds."""
        if not math.isfinite(error):
            return 0.0
        if self._reset_filter:
            self._reset_filter = False
            self._error = error
            self._derivative = 0.0
        else:
            last = self._error
            self._error += lowpass_alpha(dt, p.guided_flte_hz) * (error - self._error)
            if dt > 0.0:
                d = (self._error - last) / dt
                self._derivative += lowpass_alpha(dt, p.guided_fltd_hz) * (d - self._derivative)
        e = self._error
        if p.guided_i != 0.0 and dt > 0.0:
            i = self.integrator
            if not limit or (i > 0.0 > e) or (i < 0.0 < e):
                self.integrator = _clip(i + e * p.guided_i * dt, -p.guided_imax, p.guided_imax)
        else:
            self.integrator = 0.0
        return e * p.guided_p + self.integrator + self._derivative * p.guided_d


class LowLevelAutopilot:
    """Turns targets into ``Controls``. One instance per aircraft; ``update`` every tick.

    ``update`` returns the same ``Controls`` object every call (no per-tick allocation):
    copy it if you keep it.
    """

    def __init__(self, params: ArduPlaneParams | None = None,
                 gains: AutopilotGains | None = None) -> None:
        self.p = params or ArduPlaneParams()  # shared, live: PARAM_SET acts at once
        self.k = gains or AutopilotGains()
        self._out = Controls()
        self._heading_pid = GuidedHeadingPid()
        self._heading_limit = False
        self._airspeed = self.k.v_ref_mps
        self._altitude = 100.0
        self._course: float | None = None
        self._course_is_heading = False
        self._bank_limit = self.p.roll_limit_rad
        self._nav_roll = 0.0
        self._roll_override: float | None = None
        self._pitch_override: float | None = None
        self._throttle_override: float | None = None
        self.reset(None, None)

    # ---- targets ----------------------------------------------------------------------------

    def reset(self, state: AircraftState | None, trim: Controls | None) -> None:
        """Start bumplessly from a trimmed state: hold its altitude, airspeed and course."""
        self._i_roll = trim.aileron if trim else 0.0
        self._i_pitch = trim.elevator if trim else 0.0
        self._i_thr = trim.throttle if trim else 0.4
        self._i_bal = state.pitch_rad if state else 0.0
        self._rudder_trim = trim.rudder if trim else 0.0
        self._v_prev: float | None = None
        self._v_lp = state.airspeed_mps if state else self.k.v_ref_mps
        self._vdot = 0.0
        self._roll_override = self._pitch_override = self._throttle_override = None
        if state is not None:
            self._altitude = state.alt_m
            self._airspeed = _clip(state.airspeed_mps, self.p.airspeed_min_mps,
                                   self.p.airspeed_max_mps)
            self.set_course(state.course_rad, self.p.roll_limit_rad)
        self.demand_roll = 0.0
        self.demand_pitch = 0.0

    def set_airspeed(self, v_mps: float) -> None:
        """Airspeed target, clamped to [airspeed_min, airspeed_max]."""
        self._airspeed = _clip(_finite("airspeed", v_mps), self.p.airspeed_min_mps,
                               self.p.airspeed_max_mps)

    def set_altitude(self, alt_m: float) -> None:
        """Altitude target, metres above mean sea level (same datum as ``AircraftState``)."""
        self._altitude = _finite("altitude", alt_m)

    def set_course(self, course_rad: float, bank_limit_rad: float | None = None,
                   use_heading: bool = False) -> None:
        """Hold a ground course (or the heading, ``use_heading``) turning at most ``bank_limit``.

        One call is one ``MAV_CMD_GUIDED_CHANGE_HEADING`` (43002) as ArduPlane handles it:
        the loop is ``GuidedHeadingPid`` (bank = GUIDED_P · error + I + D, clamped to the
        bank limit) and a new command resets its I term. Use
        ``bank_limit_for_lateral_accel`` for param3. Replaces any navigation roll.
        """
        self._course = _finite("course", course_rad) % (2.0 * _PI)
        lim = self.p.roll_limit_rad if bank_limit_rad is None else _finite("bank", bank_limit_rad)
        self._bank_limit = _clip(abs(lim), 0.0, self.p.roll_limit_rad)
        self._course_is_heading = use_heading
        self._heading_pid.reset_i()

    def set_nav_roll(self, roll_rad: float) -> None:
        """Lateral base mode driven by navigation (L1): fly this bank until told otherwise."""
        self._course = None
        self._nav_roll = _clip(_finite("nav roll", roll_rad), -self.p.roll_limit_rad,
                               self.p.roll_limit_rad)

    def set_roll(self, roll_rad: float) -> None:
        """Roll override (SET_ATTITUDE_TARGET), clamped to the roll limit; wins over the base
        lateral mode until ``clear_attitude_override``."""
        self._roll_override = _clip(_finite("roll", roll_rad), -self.p.roll_limit_rad,
                                    self.p.roll_limit_rad)

    def set_pitch(self, pitch_rad: float) -> None:
        """Pitch override (SET_ATTITUDE_TARGET), clamped to the pitch limits; replaces TECS
        pitch (TECS keeps the throttle) until ``clear_attitude_override``."""
        self._pitch_override = _clip(_finite("pitch", pitch_rad), self.p.pitch_min_rad,
                                     self.p.pitch_max_rad)

    def set_throttle(self, throttle: float) -> None:
        """Throttle override in [0, 1] (SET_ATTITUDE_TARGET thrust)."""
        self._throttle_override = _clip(_finite("throttle", throttle), 0.0, 1.0)

    def clear_attitude_override(self) -> None:
        """Drop roll/pitch/throttle overrides; the base modes and TECS take over again."""
        self._roll_override = self._pitch_override = self._throttle_override = None

    @property
    def in_course_hold(self) -> bool:
        """True while the lateral base mode is the course/heading hold (``set_course``)."""
        return self._course is not None

    @property
    def controls(self) -> Controls:
        """The controls of the last ``update`` (for SERVO_OUTPUT_RAW-style telemetry)."""
        return self._out

    @property
    def targets(self) -> dict[str, float | None]:
        """Current targets, for telemetry (NAV_CONTROLLER_OUTPUT) and tests."""
        return {
            "airspeed_mps": self._airspeed,
            "altitude_m": self._altitude,
            "course_rad": self._course,
            "bank_limit_rad": self._bank_limit,
            "roll_override_rad": self._roll_override,
            "pitch_override_rad": self._pitch_override,
            "throttle_override": self._throttle_override,
        }

    # ---- the loops --------------------------------------------------------------------------

    def _course_roll(self, s: AircraftState, dt: float, course: float) -> float:
        """``ModeGuided::update``'s heading branch: the PID's bank, clamped to the limit
        (the limit flag it feeds back is "the output reached the limit")."""
        cur = s.yaw_rad if self._course_is_heading else s.course_rad
        err = wrap_angle(course - cur)
        bank_cd = math.degrees(self._bank_limit) * 100.0
        desired = self._heading_pid.update_error(err, dt, self._heading_limit, self.p)
        self._heading_limit = abs(desired) >= bank_cd
        return math.radians(_clip(desired, -bank_cd, bank_cd) / 100.0)

    def update(self, s: AircraftState, dt: float) -> Controls:
        """One autopilot tick of ``dt`` seconds: read the state, return the controls."""
        p = self.p
        k = self.k
        v = s.airspeed_mps if s.airspeed_mps > 3.0 else 3.0
        # airspeed derivative, low-passed (the TECS kinetic-energy rate)
        if self._v_prev is not None and dt > 0.0:
            a = dt / (k.vdot_tau_s + dt)
            self._vdot += a * ((s.airspeed_mps - self._v_prev) / dt - self._vdot)
        self._v_prev = s.airspeed_mps
        phi = s.roll_rad
        cphi = math.cos(phi)
        if cphi < 0.2:
            cphi = 0.2

        # ---- lateral demand
        if self._roll_override is not None:
            roll_dem = self._roll_override
        elif self._course is not None:
            roll_dem = self._course_roll(s, dt, self._course)
        else:
            roll_dem = self._nav_roll
        # ArduPlane's load-factor roll limit (Plane::update_load_factor): never demand more
        # bank than (V / V_min)^2 g of lift allows, and always allow 25 degrees
        self._v_lp += (dt / (k.vdot_tau_s + dt)) * (s.airspeed_mps - self._v_lp)
        n_max = (self._v_lp / p.airspeed_min_mps) ** 2
        lim = max(math.acos(1.0 / n_max) if n_max > 1.0 else 0.0, _MIN_ROLL_LIMIT)
        roll_dem = _clip(roll_dem, -lim, lim)
        self.demand_roll = roll_dem

        # ---- TECS-lite
        h_err = self._altitude - s.alt_m
        hdot_dem = _clip(h_err / k.alt_tau_s, -p.sink_max_mps, p.climb_max_mps)
        v_dem = self._airspeed
        vdot_dem = _clip((v_dem - s.airspeed_mps) / k.speed_tau_s, -k.accel_max_mps2,
                         k.accel_max_mps2)
        gam_dem = hdot_dem / v
        acc_dem = vdot_dem / G
        gam_err = gam_dem - s.climb_mps / v
        acc_err = acc_dem - self._vdot / G
        e_tot = gam_err + acc_err
        e_bal = gam_err - acc_err

        if self._throttle_override is not None:
            thr = self._throttle_override
        else:
            thr_raw = (self._i_thr + k.thr_ff * (gam_dem + acc_dem) + k.thr_kp * e_tot
                       + k.thr_bank * (1.0 / cphi - 1.0))
            thr = _clip(thr_raw, 0.0, 1.0)
            if (thr_raw < 1.0 or e_tot < 0.0) and (thr_raw > 0.0 or e_tot > 0.0):
                self._i_thr = _clip(self._i_thr + k.thr_ki * e_tot * dt, 0.0, 1.0)

        if self._pitch_override is not None:
            pitch_dem = self._pitch_override
        else:
            raw = self._i_bal + (gam_dem - acc_dem) + k.bal_kp * e_bal
            pitch_dem = _clip(raw, p.pitch_min_rad, p.pitch_max_rad)
            if (raw < p.pitch_max_rad or e_bal < 0.0) and (raw > p.pitch_min_rad or e_bal > 0.0):
                self._i_bal = _clip(self._i_bal + k.bal_ki * e_bal * dt, p.pitch_min_rad,
                                    p.pitch_max_rad)
        self.demand_pitch = pitch_dem

        # ---- roll: angle -> rate -> aileron, scheduled by V_ref / V (rate per aileron ~ V)
        sched_r = k.v_ref_mps / v
        roll_err = roll_dem - phi
        p_dem = _clip(roll_err / k.roll_tau_s, -k.roll_rate_max, k.roll_rate_max)
        ail_raw = self._i_roll + sched_r * (k.roll_ff * p_dem + k.roll_kp * (p_dem - s.p_rad_s))
        ail = _clip(ail_raw, -1.0, 1.0)
        # integrate the RATE error (as AP_RollController does): it trims out the steady aileron
        # a banked turn needs without winding up while the rate loop is still rolling in
        rate_err = p_dem - s.p_rad_s
        if (ail_raw < 1.0 or rate_err < 0.0) and (ail_raw > -1.0 or rate_err > 0.0):
            self._i_roll = _clip(self._i_roll + sched_r * k.roll_ki * rate_err * dt, -0.5, 0.5)

        # ---- pitch: attitude -> elevator (+elevator = nose down), scheduled by (V_ref / V)^2
        sched_p = sched_r * sched_r
        # coordinated-turn pitch rate, so the q damping does not fight a level turn
        q_ff = G / v * math.sin(phi) * math.tan(phi) if abs(phi) < 1.4 else 0.0
        pitch_err = pitch_dem - s.pitch_rad
        ele_raw = self._i_pitch - sched_p * (k.pitch_kp * pitch_err
                                            - k.pitch_kq * (s.q_rad_s - q_ff))
        ele = _clip(ele_raw, -1.0, 1.0)
        if (ele_raw < 1.0 or pitch_err > 0.0) and (ele_raw > -1.0 or pitch_err < 0.0):
            self._i_pitch = _clip(self._i_pitch - sched_p * k.pitch_ki * pitch_err * dt,
                                  -1.0, 1.0)

        # ---- yaw damper toward the coordinated yaw rate (+rudder = nose left)
        r_coord = G / v * math.sin(phi)
        rud = _clip(self._rudder_trim + k.yaw_damp * (s.r_rad_s - r_coord), -1.0, 1.0)

        out = self._out
        out.aileron = ail
        out.elevator = ele
        out.rudder = rud
        out.throttle = thr
        return out


def roll_for_lateral_accel(a_lat_mps2: float, roll_limit_rad: float) -> float:
    """Bank angle of a level coordinated turn with this lateral acceleration, limited.

    The one place the autopilot turns an acceleration into a bank (φ = atan(a/g)): the
    course loop, L1 navigation and ArduPlane's 43002 bank cap all go through it.
    """
    roll = math.atan(a_lat_mps2 / G)
    return max(-roll_limit_rad, min(roll_limit_rad, roll))


def bank_limit_for_lateral_accel(a_lat_mps2: float, roll_limit_rad: float) -> float:
    """ArduPlane's reading of GUIDED_CHANGE_HEADING param3: a lateral-acceleration cap.

    ``atan(a/g)`` with ``a = MAX(param3, 0.05)`` (the command handler,
    ``GCS_MAVLINK_Plane::handle_command_int_guided_slew_commands``), at most the roll limit
    (``ModeGuided::update``).
    """
    a = _finite("lateral acceleration", a_lat_mps2)
    return roll_for_lateral_accel(max(a, 0.05), roll_limit_rad)
