"""What differs between ArduPlane and PX4 on the companion's link, in one place.

The supervisor (companion/core.py) is the same for both autopilots; it asks its
``Flavour`` for the few things that are not (docs/companion.md "PX4"):

- which HEARTBEAT.autopilot it locks on and how HEARTBEAT.custom_mode names the mission
  mode (``auto``) and the companion's steering mode (``steer``: ArduPlane GUIDED, PX4
  OFFBOARD). PX4 packs the main mode in bits 16-23 and the sub mode in bits 24-31
  (``union px4_custom_mode`` in PX4-Autopilot src/modules/commander/px4_custom_mode.h:
  ``uint16_t reserved; uint8_t main_mode; uint8_t sub_mode``);
- how DO_SET_MODE carries a mode: ArduPlane param2 = the mode number; PX4 param2 = main
  mode, param3 = sub mode (param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED for both);
- how the mission is numbered and announced: ArduPilot stores home as item 0 and
  MISSION_CURRENT.total = num_commands() - 1 (``GCS_MAVLINK::send_mission_current``); PX4
  has no home item (seq 0 is the first waypoint) and sends total = the item count, or
  UINT16_MAX when no mission is stored (``MavlinkMissionManager::send_mission_current``,
  src/modules/mavlink/mavlink_mission.cpp);
- whether the steering mode needs a setpoint stream *before* the switch and all through
  it (PX4: OFFBOARD is refused unless an offboard setpoint arrived within COM_OF_LOSS_T,
  src/modules/commander/HealthAndArmingChecks/checks/offboardCheck.cpp), and which
  autopilot parameters the heading loop reads (ArduPlane only).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.link.commands import AUTO, GUIDED, SET_MODE, Target, set_mode_message
from companion.link.mission import expected_total

# PX4's PX4_CUSTOM_MAIN_MODE / PX4_CUSTOM_SUB_MODE_AUTO (px4_custom_mode.h)
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_SUB_LOITER, PX4_SUB_MISSION, PX4_SUB_RTL, PX4_SUB_LAND = 3, 4, 5, 6
NO_MISSION_TOTAL = 0xFFFF  # MISSION_CURRENT.total of PX4 with no mission stored


def px4_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 main/sub mode."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT.custom_mode."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


PX4_AUTO_MISSION = px4_mode(PX4_MAIN_AUTO, PX4_SUB_MISSION)
PX4_AUTO_LOITER = px4_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER)
PX4_AUTO_RTL = px4_mode(PX4_MAIN_AUTO, PX4_SUB_RTL)
PX4_AUTO_LAND = px4_mode(PX4_MAIN_AUTO, PX4_SUB_LAND)
PX4_OFFBOARD = px4_mode(PX4_MAIN_OFFBOARD)


def _px4_total(count: int) -> int:
    return count if count > 0 else NO_MISSION_TOTAL


def _px4_set_mode(target: Target, mode: int) -> mav.MAVLink_command_long_message:
    main, sub = px4_main_sub(mode)
    return mav.MAVLink_command_long_message(
        *target, SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, 0, 0, 0, 0)


@dataclass(frozen=True)
class Flavour:
    """One autopilot's encoding of what the supervisor does (see the module docstring)."""

    name: str
    autopilot: int  # HEARTBEAT.autopilot
    auto: int  # HEARTBEAT.custom_mode of the mission mode the companion hands back to
    steer: int  # ... of the mode the companion steers in
    first_seq: int  # the mission's first flyable item (1: item 0 is home)
    offboard_stream: bool  # setpoints must stream before the switch and while steering
    heading_params: bool  # PARAM_REQUEST_READ of GUIDED_P / ROLL_LIMIT_DEG
    encode_set_mode: Callable[[Target, int], mav.MAVLink_command_long_message]
    expected_total: Callable[[int], int]  # MISSION_CURRENT.total for a download of N items

    def set_mode_message(self, target: Target, mode: int) -> mav.MAVLink_command_long_message:
        return self.encode_set_mode(target, mode)


ARDUPILOT = Flavour("ardupilot", mav.MAV_AUTOPILOT_ARDUPILOTMEGA, AUTO, GUIDED, 1, False,
                    True, set_mode_message, expected_total)
PX4 = Flavour("px4", mav.MAV_AUTOPILOT_PX4, PX4_AUTO_MISSION, PX4_OFFBOARD, 0, True, False,
              _px4_set_mode, _px4_total)
FLAVOURS = {f.name: f for f in (ARDUPILOT, PX4)}
