"""The emulated autopilot's flavour: what PX4 does differently from ArduPlane on the wire.

One ``PlaneVehicle`` (sitl/mavsim/plane.py) flies for both; its modes stay ArduPlane's
internal numbers (AUTO, GUIDED, LOITER, RTL, ...). A flavour object decides everything
the autopilots disagree on, so the MAVLink server (sitl/mavsim/gcs.py), the telemetry
and the mission protocol ask it instead of hard-coding ArduPilot:

- the HEARTBEAT's autopilot and custom_mode, and how DO_SET_MODE / SET_MODE name a mode;
- which commands the autopilot takes;
- the mission numbering: ArduPilot's item 0 is home (``seq_offset`` 0), PX4 has no home
  item (wire seq k is the vehicle's item k + 1, ``seq_offset`` 1) and announces
  MISSION_CURRENT.total = the item count, UINT16_MAX with no mission
  (``MavlinkMissionManager::send_mission_current``, PX4 src/modules/mavlink/mavlink_mission.cpp);
- SET_ATTITUDE_TARGET and the steering mode's rules.

``ArduPilotFlavour`` keeps the behaviour listed in docs/mavlink_sitl.md. ``Px4Flavour``
(docs/companion.md "PX4", with the PX4 source of each rule):

- modes: OFFBOARD (main 6) is the vehicle's GUIDED, AUTO.MISSION (main 4 sub 4) its
  AUTO, AUTO.LOITER (4/3) LOITER, AUTO.RTL (4/5) RTL, MANUAL (1) MANUAL, STABILIZED (7)
  FBWA (px4_custom_mode.h). A DO_SET_MODE whose mode cannot be entered is answered
  TEMPORARILY_REJECTED (Commander.cpp, ``main_ret == TRANSITION_DENIED``).
- OFFBOARD is refused unless an offboard setpoint arrived within ``COM_OF_LOSS_T``
  (offboardCheck.cpp: ``offboard_control_signal_lost`` is a mode requirement).
- SET_ATTITUDE_TARGET (mavlink_receiver.cpp): ``q`` is used unless ATTITUDE_IGNORE;
  every such message counts as offboard signal, in any mode; only in OFFBOARD does it
  steer: roll and pitch from ``q`` and thrust from ``thrust`` unless THROTTLE_IGNORE
  (then 0: PX4's setpoint is zero-initialised), held until the next one (nothing
  expires it but the offboard-loss failsafe). Body-rate setpoints count as signal but
  are not flown here.
- Offboard loss: in OFFBOARD with no setpoint for more than ``COM_OF_LOSS_T``, the
  ``COM_OBL_RC_ACT`` action (failsafe.cpp ``fromOffboardLossActParam``). The emulation
  has no RC, so Position/Altitude/Stabilized (0/1/2) cannot run and fall through to Hold
  (framework.cpp ``getSelectedAction``: PosCtrl → AltCtrl → Stab → Hold → RTL → Land);
  3 Return flies RTL, 5 Hold loiters, 7 Disarm disarms. 4 Land and 6 Terminate are not
  emulated (refused at construction).
- 43000/43001/43002 and DO_REPOSITION answer UNSUPPORTED (not emulated for PX4);
  SET_POSITION_TARGET_GLOBAL_INT is not flown.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.quaternion import Quaternion

from companion.link.flavour import (
    NO_MISSION_TOTAL,
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    PX4_AUTO_RTL,
    PX4_MAIN_MANUAL,
    PX4_MAIN_STABILIZED,
    PX4_OFFBOARD,
    px4_main_sub,
    px4_mode,
)
from sitl.mavsim.plane import (
    AUTO,
    FBWA,
    GUIDED,
    INITIALISING,
    LOITER,
    MANUAL,
    RTL,
    PlaneVehicle,
)

TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
ATTITUDE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
THROTTLE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
ROLL_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
PITCH_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
ARDUPILOT_ONLY = frozenset({mav.MAV_CMD_GUIDED_CHANGE_HEADING, mav.MAV_CMD_GUIDED_CHANGE_SPEED,
                            mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, mav.MAV_CMD_DO_REPOSITION})


class ArduPilotFlavour:
    """ArduPlane on the wire (docs/mavlink_sitl.md)."""

    name = "ardupilot"
    autopilot = mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    seq_offset = 0
    position_targets = True

    def encode_mode(self, mode: int) -> int:
        return mode

    def decode_mode(self, main: float, sub: float) -> int | None:
        """The vehicle mode of DO_SET_MODE param2 (ArduPlane: the mode number)."""
        return int(main)

    def decode_custom_mode(self, custom_mode: int) -> int | None:
        return int(custom_mode)

    def mission_total(self, stored: int) -> int:
        """``GCS_MAVLINK::send_mission_current``: num_commands() - 1, home excluded."""
        return max(stored - 1, 0)

    def accepts(self, command: int) -> bool:
        return True

    def set_mode(self, vehicle: PlaneVehicle, mode: int, t: float) -> int:
        return vehicle.set_mode(mode)

    def attitude_target(self, vehicle: PlaneVehicle, msg: mav.MAVLink_message,
                        t: float) -> bool:
        """ArduPlane: ``type_mask ^= 0xFF``; roll from ``q`` if ATTITUDE or ROLL_RATE
        "ignore" is clear, pitch likewise with PITCH_RATE, thrust if THROTTLE is clear;
        False for a non-finite (or zero) quaternion or thrust, never applied."""
        mask = msg.type_mask ^ 0xFF  # ArduPlane inverts: set bits now mean "use"
        att = mask & 0b1000_0111
        every = att == 0b1000_0000
        thrust = msg.thrust if mask & 0b0100_0000 else None
        if not _finite_q(msg):
            return False
        q = Quaternion(list(msg.q))
        roll = q.euler[0] if (att & 0b1000_0001 or every) else None
        pitch = q.euler[1] if (att & 0b1000_0010 or every) else None
        vehicle.set_attitude_target(t, roll, pitch, thrust)
        return True

    def step(self, vehicle: PlaneVehicle, t: float) -> None:
        """Nothing per tick: ArduPlane's own 3 s attitude timeout lives in plane.py."""


def _finite_q(msg: mav.MAVLink_message) -> bool:
    return all(math.isfinite(v) for v in (*msg.q, msg.thrust)) and any(msg.q)


# vehicle mode <-> PX4 custom_mode
PX4_MODES: dict[int, int] = {
    AUTO: PX4_AUTO_MISSION, GUIDED: PX4_OFFBOARD, LOITER: PX4_AUTO_LOITER, RTL: PX4_AUTO_RTL,
    MANUAL: px4_mode(PX4_MAIN_MANUAL), FBWA: px4_mode(PX4_MAIN_STABILIZED),
    INITIALISING: px4_mode(PX4_MAIN_MANUAL),
}
VEHICLE_MODES = {c: m for m, c in PX4_MODES.items() if m != INITIALISING}
# COM_OBL_RC_ACT -> what the vehicle does (no RC here: 0/1/2 fall through to Hold)
OBL_ACTIONS: dict[int, int | None] = {0: LOITER, 1: LOITER, 2: LOITER, 3: RTL, 5: LOITER,
                                      7: None}  # None: disarm
PX4_DEFAULTS = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0}  # commander_params.c


@dataclass
class Px4Flavour:
    """PX4 fixed-wing on the wire; ``params`` COM_OF_LOSS_T / COM_OBL_RC_ACT over
    ``PX4_DEFAULTS`` (see the module docstring)."""

    params: Mapping[str, float] = field(default_factory=dict)
    setpoint_t: float = -math.inf  # the last offboard setpoint (any mode)
    failsafes: int = 0  # offboard-loss actions taken
    failsafe_t: list[float] = field(default_factory=list)
    name = "px4"
    autopilot = mav.MAV_AUTOPILOT_PX4
    seq_offset = 1
    position_targets = False

    def __post_init__(self) -> None:
        unknown = set(self.params) - set(PX4_DEFAULTS)
        if unknown:
            raise ValueError(f"unknown PX4 parameter(s) {sorted(unknown)}; "
                             f"emulated: {', '.join(PX4_DEFAULTS)}")
        values = {**PX4_DEFAULTS, **self.params}
        self.of_loss_t = float(values["COM_OF_LOSS_T"])
        if not (math.isfinite(self.of_loss_t) and 0.0 <= self.of_loss_t <= 60.0):
            raise ValueError(f"COM_OF_LOSS_T must be in [0, 60] s, got {self.of_loss_t}")
        act = values["COM_OBL_RC_ACT"]
        if act not in OBL_ACTIONS:
            raise ValueError(f"COM_OBL_RC_ACT {act} not emulated (emulated: "
                             f"{', '.join(map(str, OBL_ACTIONS))})")
        self.obl_action = OBL_ACTIONS[int(act)]
        self._held: tuple[float, float, float] | None = None

    def encode_mode(self, mode: int) -> int:
        return PX4_MODES.get(mode, px4_mode(PX4_MAIN_MANUAL))

    def decode_mode(self, main: float, sub: float) -> int | None:
        """DO_SET_MODE param2 main, param3 sub -> the vehicle mode, None if not emulated."""
        return VEHICLE_MODES.get(px4_mode(int(main), int(sub)))

    def decode_custom_mode(self, custom_mode: int) -> int | None:
        return self.decode_mode(*px4_main_sub(custom_mode))

    def mission_total(self, stored: int) -> int:
        """PX4: the item count (no home item), UINT16_MAX when there is none."""
        return stored - 1 if stored > 1 else NO_MISSION_TOTAL

    def accepts(self, command: int) -> bool:
        return command not in ARDUPILOT_ONLY

    def _signal(self, t: float) -> bool:
        return t - self.setpoint_t <= self.of_loss_t

    def set_mode(self, vehicle: PlaneVehicle, mode: int, t: float) -> int:
        if mode == GUIDED and vehicle.mode != GUIDED:
            if not self._signal(t):
                vehicle.say(mav.MAV_SEVERITY_CRITICAL, "Rejecting mode switch cmd")
                return TEMPORARILY_REJECTED
            self._held = None
        return vehicle.set_mode(mode)

    def attitude_target(self, vehicle: PlaneVehicle, msg: mav.MAVLink_message,
                        t: float) -> bool:
        mask = int(msg.type_mask)
        attitude = not mask & ATTITUDE_IGNORE
        rates = not mask & ROLL_RATE_IGNORE and not mask & PITCH_RATE_IGNORE
        if not (attitude or rates):
            return True  # neither: no offboard_control_mode published
        if not _finite_q(msg):
            return False  # the emulation never flies a NaN (PX4 itself does not check)
        self.setpoint_t = t
        if attitude and vehicle.mode == GUIDED:
            roll, pitch, _ = Quaternion(list(msg.q)).euler
            thrust = 0.0 if mask & THROTTLE_IGNORE else float(msg.thrust)
            self._held = (float(roll), float(pitch), thrust)
        return True

    def step(self, vehicle: PlaneVehicle, t: float) -> None:
        """Once per tick: the offboard-loss failsafe, else the held setpoint re-asserted."""
        if vehicle.mode != GUIDED:
            return
        if not self._signal(t):
            self.failsafes += 1
            self.failsafe_t.append(t)
            vehicle.say(mav.MAV_SEVERITY_CRITICAL, "Failsafe: no offboard")
            self._held = None
            if self.obl_action is None:
                vehicle.set_mode(LOITER)
                vehicle.arm(False, force=True)
            else:
                vehicle.set_mode(self.obl_action)
            return
        if self._held is not None:
            vehicle.set_attitude_target(t, *self._held)


Flavour = ArduPilotFlavour | Px4Flavour


def make_flavour(name: str, params: Mapping[str, float] | None = None) -> Flavour:
    if name == "ardupilot":
        if params:
            raise ValueError(f"PX4 parameters {sorted(params)} need the px4 flavour "
                             "(ArduPlane parameters: params, --param)")
        return ArduPilotFlavour()
    if name == "px4":
        return Px4Flavour(dict(params or {}))
    raise ValueError(f"flavour must be ardupilot or px4, got {name!r}")

