"""Guidance -> MAVLink: mode changes, steering setpoints, and their guard.

ArduPlane below; PX4's OFFBOARD steering is ``OffboardSteering`` (the rest of what
differs for PX4 is companion/link/flavour.py).

What ArduPlane does with each input is in docs/companion.md ("Fields read", "Steering");
the choices here follow from it:

- Engage: ``MAV_CMD_DO_SET_MODE`` (COMMAND_LONG, param1 = CUSTOM_MODE_ENABLED, param2 =
  15 GUIDED). Hand back: the same with 10 AUTO, which flies from where the aircraft is to
  the *current* mission item; if the guidance moved on to a later waypoint while
  avoiding, ``MAV_CMD_DO_SET_MISSION_CURRENT`` goes first so the autopilot does not turn
  back for a waypoint the aircraft has already passed.
- ``steering: heading`` (default): ``MAV_CMD_GUIDED_CHANGE_HEADING`` (43002) as
  COMMAND_INT (older Plane executes it only as COMMAND_INT), param1 = 0 course over
  ground, param2 = course in [0, 360) degrees, param3 = the lateral-acceleration cap
  V·|ψ̇| (at least ``lateral_accel_min_mps2``: 0 is clamped to 0.05 m/s² and hardly
  turns), at most g·tan(max_roll). Plane resets the heading PID's integrator on every
  43002, so it is re-sent only when the course moves by more than ``course_resend_deg``
  or ``course_refresh_s`` after the last one. ArduPlane's 43002 loop commands bank =
  GUIDED_P · course error, clipped to atan(param3/g) and ROLL_LIMIT_DEG
  (``ModeGuided::update``). The guidance's own course is one step ahead of the heading,
  far too little error for that loop, so the sent course leads the heading by the error
  whose bank is the coordinated-turn roll of the commanded rate, plus the re-send
  threshold (``HeadingLoop.lead``, docs/companion.md "Steering"); param3 = V·|ψ̇| then
  clips the bank to exactly that roll.
- ``steering: attitude``: SET_ATTITUDE_TARGET with ``type_mask`` 198 (roll from ``q``
  only; pitch and throttle stay with TECS), the coordinated-turn roll, streamed every
  step (Plane drops it 3 s after the last one, which makes it self-expiring).

- PX4 (``OffboardSteering``): SET_ATTITUDE_TARGET with ``type_mask`` 7 (body rates
  ignored; ``q`` and ``thrust`` used), every step. PX4 takes the whole attitude and the
  thrust: ``MavlinkReceiver::handle_message_set_attitude_target``
  (src/modules/mavlink/mavlink_receiver.cpp) puts ``thrust`` in ``thrust_body[0]`` for a
  fixed wing only when THROTTLE_IGNORE is clear (set, the setpoint's thrust stays 0), and
  in OFFBOARD attitude control no position controller (TECS) runs. So roll is the
  coordinated-turn roll, pitch holds the altitude the engagement started at
  (trim + k_h·(h_ref - h) - k_v·climb, clamped), thrust is ``offboard_thrust``.

The guard: a guidance record with a NaN/inf or a turn rate beyond ω_max is counted in
``bad_records`` and replaced by a safe hold (the last good course, else the current
heading; wings level in attitude mode), never sent. Every value that goes out is inside
its envelope: the course wrapped to [0, 360), the roll clamped to ``Airframe.max_roll_rad``,
the lateral acceleration to [floor, g·tan(max_roll)]. The app re-checks every outgoing
message for non-finite fields as a last line (``all_finite``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.quaternion import Quaternion

from companion.batch import EgoBatch, Guidance
from companion.config import Config
from companion.geometry import G, wrap_angle
from companion.link.frames import enu_rad_to_ned_deg, enu_roll_to_ned

# ArduPlane's Mode::Number, as pymavlink's PLANE_MODE enum gives them.
AUTO, LOITER, GUIDED = mav.PLANE_MODE_AUTO, mav.PLANE_MODE_LOITER, mav.PLANE_MODE_GUIDED
HEADING_TYPE_COURSE = 0
ROLL_ONLY_MASK = 198  # 0b1100_0110: ignore attitude, pitch/yaw rate, throttle; roll from q
PX4_ATTITUDE_MASK = 0b0000_0111  # ignore the body rates: attitude from q, thrust used
ALT_GAIN = 0.02  # [PROP] PX4 offboard: rad of pitch per metre below the reference altitude
CLIMB_GAIN = 0.05  # [PROP] ... and per m/s of climb (damping)
SET_MODE = mav.MAV_CMD_DO_SET_MODE
CHANGE_HEADING = mav.MAV_CMD_GUIDED_CHANGE_HEADING
SET_MISSION_CURRENT = mav.MAV_CMD_DO_SET_MISSION_CURRENT
Target = tuple[int, int]  # (sysid, compid) of the autopilot


def set_mode_message(target: Target, mode: int) -> mav.MAVLink_command_long_message:
    return mav.MAVLink_command_long_message(
        *target, SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, 0, 0, 0, 0, 0)


def set_mission_current_message(target: Target, seq: int) -> mav.MAVLink_command_long_message:
    return mav.MAVLink_command_long_message(*target, SET_MISSION_CURRENT, 0, seq,
                                            0, 0, 0, 0, 0, 0)


def all_finite(msg: mav.MAVLink_message) -> bool:
    """No float field (or array element) of ``msg`` is NaN or infinite."""
    for name in msg.get_fieldnames():
        value = getattr(msg, name)
        values = value if isinstance(value, list | tuple) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            return False
    return True


@dataclass(frozen=True)
class Setpoint:
    """One lane's guidance made safe: ENU course (rad), turn rate (rad/s), ENU roll (rad)."""

    course: float
    turn_rate: float
    roll: float
    speed: float
    heading: float
    held: bool  # True: the record was bad and this is the safe hold


class Guard:
    """Validates guidance records and replaces a bad one by a safe hold (counted)."""

    def __init__(self, cfg: Config) -> None:
        self.omega_max = cfg.airframe.max_yaw_rate_rad_s
        self.max_roll = cfg.airframe.max_roll_rad
        self.bad_records = 0
        self._last_course: float | None = None

    def setpoint(self, guidance: Guidance, ego: EgoBatch) -> Setpoint | None:
        """The safe setpoint of lane 0; None only if even the ego state is unusable."""
        heading, speed = float(ego.heading[0]), float(ego.speed[0])
        course, rate, roll = (float(guidance.course[0]), float(guidance.turn_rate[0]),
                              float(guidance.roll[0]))
        ok = (all(math.isfinite(v) for v in (course, rate, roll, heading, speed))
              and abs(rate) <= self.omega_max * (1.0 + 1e-9) and speed >= 0.0)
        if ok:
            self._last_course = course
            roll = min(max(roll, -self.max_roll), self.max_roll)
            return Setpoint(course, rate, roll, speed, heading, held=False)
        self.bad_records += 1
        hold = self._last_course
        if hold is None or not math.isfinite(hold):
            hold = heading if math.isfinite(heading) else None
        if hold is None:
            return None
        speed = speed if math.isfinite(speed) and speed >= 0.0 else 0.0
        return Setpoint(hold, 0.0, 0.0, speed, hold if not math.isfinite(heading) else heading,
                        held=True)


@dataclass(frozen=True)
class HeadingLoop:
    """ArduPlane's 43002 heading loop as the companion models it (docs/companion.md).

    ``guided_p`` is GUIDED_P in centidegrees of bank per radian of course error (AC_PID
    ``guidedHeading{5000, 0, 0, ...}`` in ArduPlane/Parameters.h; GUIDED_I and _D default
    0); ``roll_limit`` ROLL_LIMIT_DEG (LIM_ROLL_CD on older firmware) in radians.
    """

    guided_p: float = 5000.0
    roll_limit: float = math.radians(45.0)

    def bank(self, turn_rate: float, speed: float, max_roll: float) -> float:
        """Coordinated-turn roll φ = atan(|ω|·V/g) of a turn rate, within both roll limits."""
        return min(math.atan(abs(turn_rate) * speed / G), max_roll, self.roll_limit)

    def lead(self, turn_rate: float, speed: float, max_roll: float, margin: float) -> float:
        """Course error (rad) whose GUIDED_P bank is that roll, plus ``margin`` (rad)."""
        if turn_rate == 0.0:
            return 0.0
        bank_cdeg = math.degrees(self.bank(turn_rate, speed, max_roll)) * 100.0
        return bank_cdeg / max(self.guided_p, 1e-6) + margin


def aim_course(sp: Setpoint, lead: float) -> float:
    """The course to send: ``lead`` ahead of the heading in the turn's direction.

    Never short of the guidance's own course, and at most a quarter turn ahead, so the
    autopilot never takes the long way round. A held setpoint sends its course.
    """
    if sp.held or lead <= 0.0:
        return sp.course
    lead = min(lead, 0.5 * math.pi)
    ahead = sp.heading + math.copysign(lead, sp.turn_rate)
    # never aim short of the guidance's own (limited) course
    if abs(float(wrap_angle(ahead - sp.heading))) < abs(float(wrap_angle(sp.course - sp.heading))):
        return sp.course
    return float(wrap_angle(ahead))


def lateral_accel(sp: Setpoint, floor: float, max_roll: float) -> float:
    """43002 param3: V·|ψ̇| within [floor, g·tan(max_roll)] (m/s²)."""
    cap = G * math.tan(max_roll)
    want = sp.speed * abs(sp.turn_rate)
    return min(max(want, floor), cap)


@dataclass
class HeadingSteering:
    """GUIDED_CHANGE_HEADING, re-sent on a course change or at the slow refresh."""

    cfg: Config
    loop: HeadingLoop = field(default_factory=HeadingLoop)
    sent: int = 0
    _last_deg: float | None = None
    _last_t: float = -math.inf

    def reset(self) -> None:
        self._last_deg, self._last_t = None, -math.inf

    def step(self, target: Target, sp: Setpoint, t: float) -> list[mav.MAVLink_message]:
        mc, af = self.cfg.mavlink, self.cfg.airframe
        lead = self.loop.lead(sp.turn_rate, sp.speed, af.max_roll_rad,
                              math.radians(mc.course_resend_deg))
        deg = enu_rad_to_ned_deg(aim_course(sp, lead))
        if self._last_deg is not None and t - self._last_t < mc.course_refresh_s:
            change = abs((deg - self._last_deg + 180.0) % 360.0 - 180.0)
            if change <= mc.course_resend_deg:
                return []
        accel = lateral_accel(sp, mc.lateral_accel_min_mps2, af.max_roll_rad)
        self._last_deg, self._last_t = deg, t
        self.sent += 1
        return [mav.MAVLink_command_int_message(
            *target, mav.MAV_FRAME_GLOBAL, CHANGE_HEADING, 0, 0, HEADING_TYPE_COURSE, deg,
            accel, 0.0, 0, 0, 0.0)]


@dataclass
class AttitudeSteering:
    """SET_ATTITUDE_TARGET roll-only, every step."""

    cfg: Config
    sent: int = 0

    def reset(self) -> None:
        """Nothing to forget: every step sends."""

    def step(self, target: Target, sp: Setpoint, t: float) -> list[mav.MAVLink_message]:
        lim = self.cfg.airframe.max_roll_rad
        roll = min(max(enu_roll_to_ned(sp.roll), -lim), lim)
        q = [float(v) for v in Quaternion([roll, 0.0, 0.0]).q]
        self.sent += 1
        return [mav.MAVLink_set_attitude_target_message(
            int(t * 1000.0) & 0xFFFFFFFF, *target, ROLL_ONLY_MASK, q, 0.0, 0.0, 0.0, 0.0)]


Altitude = Callable[[], tuple[float, float] | None]  # (height m, climb m/s) if known


@dataclass
class OffboardSteering:
    """PX4 fixed-wing OFFBOARD: roll, pitch and thrust in one SET_ATTITUDE_TARGET, every
    step (the module docstring). ``level`` is the wings-level setpoint streamed while no
    guidance steers: before the switch (PX4 needs the stream first) and while handing back
    (a lost AUTO request must not leave OFFBOARD without setpoints)."""

    cfg: Config
    altitude: Altitude
    sent: int = 0
    _ref: float | None = None

    def reset(self) -> None:
        """A new engagement: the altitude to hold is taken afresh."""
        self._ref = None

    def pitch(self) -> float:
        """NED pitch holding the reference altitude, within ± ``offboard_max_pitch``."""
        mc = self.cfg.mavlink
        now = self.altitude()
        if now is None or not all(math.isfinite(v) for v in now):
            return mc.offboard_pitch_trim_rad
        height, climb = now
        if self._ref is None:
            self._ref = height
        pitch = mc.offboard_pitch_trim_rad + ALT_GAIN * (self._ref - height) - CLIMB_GAIN * climb
        lim = mc.offboard_max_pitch_rad
        return min(max(pitch, -lim), lim)

    def step(self, target: Target, sp: Setpoint, t: float) -> list[mav.MAVLink_message]:
        return [self._message(target, t, enu_roll_to_ned(sp.roll), sp.heading)]

    def level(self, target: Target, t: float, heading: float | None) -> list[mav.MAVLink_message]:
        """Wings level; ``heading`` (ENU course, rad) for the quaternion's yaw if known."""
        return [self._message(target, t, 0.0, heading)]

    def _message(self, target: Target, t: float, roll: float,
                 heading: float | None) -> mav.MAVLink_message:
        lim = self.cfg.airframe.max_roll_rad
        roll = min(max(roll, -lim), lim)
        # the yaw of q: the present course in NED (fixed-wing attitude control turns by
        # roll; the yaw only keeps the quaternion the aircraft's own attitude)
        yaw = 0.0 if heading is None or not math.isfinite(heading) else float(
            wrap_angle(0.5 * math.pi - heading))
        q = [float(v) for v in Quaternion([roll, self.pitch(), yaw]).q]
        self.sent += 1
        return mav.MAVLink_set_attitude_target_message(
            int(t * 1000.0) & 0xFFFFFFFF, *target, PX4_ATTITUDE_MASK, q, 0.0, 0.0, 0.0,
            self.cfg.mavlink.offboard_thrust)


Steering = HeadingSteering | AttitudeSteering | OffboardSteering


def make_steering(cfg: Config, altitude: Altitude | None = None) -> Steering:
    """The flavour's steering: OFFBOARD attitude on PX4, else the ``steering`` key's."""
    if cfg.mavlink.flavour == "px4":
        return OffboardSteering(cfg, altitude or (lambda: None))
    return AttitudeSteering(cfg) if cfg.mavlink.steering == "attitude" else HeadingSteering(cfg)


@dataclass
class AckBook:
    """COMMAND_ACK bookkeeping: what is awaited, what was accepted, what was refused."""

    accepted: int = 0
    refused: dict[str, int] = field(default_factory=dict)  # "COMMAND:RESULT" -> count
    timeouts: int = 0
    _waiting: dict[int, float] = field(default_factory=dict)  # command -> sent at

    def expect(self, command: int, t: float) -> None:
        self._waiting[command] = t

    def forget(self, command: int) -> None:
        """Stop waiting for ``command``'s ACK (the outcome is known otherwise)."""
        self._waiting.pop(command, None)

    def waiting(self, command: int) -> bool:
        return command in self._waiting

    def overdue(self, command: int, t: float, timeout_s: float) -> bool:
        sent = self._waiting.get(command)
        if sent is not None and t - sent > timeout_s:
            del self._waiting[command]
            self.timeouts += 1
            return True
        return False

    def on_ack(self, msg: mav.MAVLink_message) -> tuple[int, int]:
        """(command, result) of a COMMAND_ACK, counted."""
        command, result = int(msg.command), int(msg.result)
        self._waiting.pop(command, None)
        if result == mav.MAV_RESULT_ACCEPTED:
            self.accepted += 1
        elif result != mav.MAV_RESULT_IN_PROGRESS:
            cmd = mav.enums["MAV_CMD"].get(command)
            res = mav.enums["MAV_RESULT"].get(result)
            key = f"{cmd.name if cmd else command}:{res.name if res else result}"
            self.refused[key] = self.refused.get(key, 0) + 1
        return command, result

    @property
    def refusals(self) -> int:
        return sum(self.refused.values())
