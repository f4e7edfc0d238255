"""Telemetry streams: which messages go out on a channel, how often, and their encoding.

Each channel has its own ``StreamSchedule`` (ArduPilot's stream rates are per link). A
message is encoded only when some channel is due to send it, and once per step however
many channels want it (``TelemetryEncoder`` caches by step time), which keeps the cost of
the fast-time tier per *sent* message, not per physics step.

Clients change rates the two ways ArduPilot accepts: ``MAV_CMD_SET_MESSAGE_INTERVAL``
(per message, µs; -1 off, 0 default) and the legacy ``REQUEST_DATA_STREAM`` (per
stream group, as MAVProxy sends with ``set streamrate``). ``MAV_CMD_REQUEST_MESSAGE``
sends one message now.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.mavsim.missions import deg_e7

if TYPE_CHECKING:
    from sitl.flight.aircraft import AircraftState
    from sitl.mavsim.flavour import Flavour
    from sitl.mavsim.plane import PlaneVehicle

HEARTBEAT = mav.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mav.MAVLINK_MSG_ID_SYS_STATUS
GPS_RAW_INT = mav.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = mav.MAVLINK_MSG_ID_ATTITUDE
GLOBAL_POSITION_INT = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
LOCAL_POSITION_NED = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
VFR_HUD = mav.MAVLINK_MSG_ID_VFR_HUD
MISSION_CURRENT = mav.MAVLINK_MSG_ID_MISSION_CURRENT
HOME_POSITION = mav.MAVLINK_MSG_ID_HOME_POSITION
AUTOPILOT_VERSION = mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION

# Default rates [Hz]: what a GCS sees from ArduPlane after its usual stream requests.
DEFAULT_RATES_HZ: dict[int, float] = {
    HEARTBEAT: 1.0,
    SYS_STATUS: 1.0,
    GPS_RAW_INT: 2.0,
    ATTITUDE: 10.0,
    GLOBAL_POSITION_INT: 5.0,
    LOCAL_POSITION_NED: 5.0,
    VFR_HUD: 4.0,
    MISSION_CURRENT: 1.0,
    HOME_POSITION: 0.2,
}

# REQUEST_DATA_STREAM groups, as ArduPilot files these messages (GCS_Common ap_message).
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, GPS_RAW_INT, MISSION_CURRENT),
    mav.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    mav.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    mav.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
}
DATA_STREAMS[mav.MAV_DATA_STREAM_ALL] = tuple(m for g in DATA_STREAMS.values() for m in g)

# ArduPlane 4.5.x, official release (FIRMWARE_VERSION_TYPE_OFFICIAL = 255).
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | 255
CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mav.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
           | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_AHRS)


class StreamSchedule:
    """Per-channel send intervals and next-due times (seconds of vehicle time)."""

    def __init__(self) -> None:
        self.interval: dict[int, float] = {m: 1.0 / hz for m, hz in DEFAULT_RATES_HZ.items()}
        self._next: dict[int, float] = dict.fromkeys(self.interval, 0.0)
        self._next_any = 0.0

    def set_interval(self, msgid: int, interval_s: float | None) -> None:
        """``None`` = back to default; ``0`` or negative = stop sending."""
        if interval_s is None:
            interval_s = 1.0 / DEFAULT_RATES_HZ[msgid]
        if interval_s <= 0:
            self.interval.pop(msgid, None)
            self._next.pop(msgid, None)
        else:
            self.interval[msgid] = interval_s
            self._next[msgid] = min(self._next.get(msgid, 0.0), self._next_any)
        self._next_any = min(self._next.values(), default=math.inf)

    def due(self, t: float) -> list[int]:
        """Message ids due at ``t``; each is rescheduled one interval on (no burst catch-up)."""
        if t < self._next_any:
            return []
        out = []
        for msgid, nxt in self._next.items():
            if t >= nxt:
                out.append(msgid)
                step = self.interval[msgid]
                self._next[msgid] = max(nxt + step, t + 0.5 * step)
        self._next_any = min(self._next.values(), default=math.inf)
        return out


def _cdeg(rad: float) -> int:
    return round(math.degrees(rad) % 360.0 * 100.0) % 36000


class TelemetryEncoder:
    """Builds telemetry messages from the vehicle and its ``AircraftState``."""

    def __init__(self, vehicle: PlaneVehicle, flavour: Flavour | None = None) -> None:
        from sitl.mavsim.flavour import ArduPilotFlavour  # flavour imports plane: no cycle

        self.vehicle = vehicle
        self.flavour: Flavour = flavour or ArduPilotFlavour()
        self.boot_t0 = 0.0  # sim time of the (last) boot: time_boot_ms counts from it
        self._cache_t = -1.0
        self._cache: dict[int, mav.MAVLink_message] = {}
        self._encoders: dict[int, Callable[[AircraftState], mav.MAVLink_message | None]] = {
            HEARTBEAT: self.heartbeat,
            SYS_STATUS: self._sys_status,
            GPS_RAW_INT: self._gps_raw_int,
            ATTITUDE: self._attitude,
            GLOBAL_POSITION_INT: self._global_position_int,
            LOCAL_POSITION_NED: self._local_position_ned,
            VFR_HUD: self._vfr_hud,
            MISSION_CURRENT: self.mission_current,
            HOME_POSITION: self._home_position,
            AUTOPILOT_VERSION: self._autopilot_version,
        }

    def can_encode(self, msgid: int) -> bool:
        return msgid in self._encoders

    def encode(self, msgid: int, state: AircraftState) -> mav.MAVLink_message | None:
        """The message for ``state``, encoded once per state time whatever the channel count
        (None: not sent in this state, e.g. HOME_POSITION before home exists)."""
        if state.t_s != self._cache_t:
            self._cache_t = state.t_s
            self._cache.clear()
        msg = self._cache.get(msgid)
        if msg is None:
            msg = self._cache[msgid] = self._encoders[msgid](state)
        return msg

    def _ms(self, state: AircraftState) -> int:
        return int((state.t_s - self.boot_t0) * 1000.0) & 0xFFFFFFFF

    def heartbeat(self, state: AircraftState | None = None) -> mav.MAVLink_message:
        v = self.vehicle
        f = self.flavour
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_FIXED_WING, f.autopilot, v.base_mode(), f.encode_mode(v.mode),
            v.system_status(), 3)

    def _sys_status(self, state: AircraftState) -> mav.MAVLink_message:
        return mav.MAVLink_sys_status_message(
            SENSORS, SENSORS, SENSORS, 150, 16_400, int(state.throttle * 2500), -1,
            0, 0, 0, 0, 0, 0)

    def _gps_raw_int(self, state: AircraftState) -> mav.MAVLink_message:
        return mav.MAVLink_gps_raw_int_message(
            int(state.t_s * 1e6), mav.GPS_FIX_TYPE_3D_FIX, deg_e7(state.lat_deg),
            deg_e7(state.lon_deg), int(state.alt_m * 1000.0), 121, 200,
            int(state.groundspeed_mps * 100.0), _cdeg(state.course_rad), 12)

    def _attitude(self, state: AircraftState) -> mav.MAVLink_message:
        yaw = math.atan2(math.sin(state.yaw_rad), math.cos(state.yaw_rad))
        return mav.MAVLink_attitude_message(self._ms(state), state.roll_rad, state.pitch_rad, yaw,
                                            state.p_rad_s, state.q_rad_s, state.r_rad_s)

    def _global_position_int(self, state: AircraftState) -> mav.MAVLink_message:
        v = self.vehicle
        return mav.MAVLink_global_position_int_message(
            self._ms(state), deg_e7(state.lat_deg), deg_e7(state.lon_deg),
            int(state.alt_m * 1000.0), int(v.alt_rel(state) * 1000.0),
            int(state.vn_mps * 100.0), int(state.ve_mps * 100.0), int(state.vd_mps * 100.0),
            _cdeg(state.yaw_rad))

    def _local_position_ned(self, state: AircraftState) -> mav.MAVLink_message:
        return mav.MAVLink_local_position_ned_message(
            self._ms(state), state.north_m, state.east_m, -self.vehicle.alt_rel(state),
            state.vn_mps, state.ve_mps, state.vd_mps)

    def _vfr_hud(self, state: AircraftState) -> mav.MAVLink_message:
        return mav.MAVLink_vfr_hud_message(
            state.airspeed_mps, state.groundspeed_mps, _cdeg(state.yaw_rad) // 100,
            round(state.throttle * 100.0), state.alt_m, state.climb_mps)

    def mission_current(self, state: AircraftState | None = None) -> mav.MAVLink_message:
        # GCS_MAVLINK::send_mission_current: total excludes home (num_commands() - 1, 0 when
        # nothing is stored), mission_state per GCS_MAVLINK::mission_state, mission_mode 1
        # while the mode needs the mission (Plane: AUTO, current_mode_requires_mission).
        # PX4 numbers without home and counts every item (the flavour).
        v, f = self.vehicle, self.flavour
        return mav.MAVLink_mission_current_message(
            max(v.current_seq - f.seq_offset, 0), f.mission_total(len(v.mission)),
            v.mission_state(), 1 if v.in_auto() else 0)

    def _home_position(self, state: AircraftState) -> mav.MAVLink_message | None:
        if not self.vehicle.home_set:
            return None
        h = self.vehicle.home
        return mav.MAVLink_home_position_message(
            deg_e7(h.lat_deg), deg_e7(h.lon_deg), int(h.alt_amsl_m * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(state.t_s * 1e6))

    def _autopilot_version(self, state: AircraftState) -> mav.MAVLink_message:
        return mav.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x5349544C)  # uid "SITL"
