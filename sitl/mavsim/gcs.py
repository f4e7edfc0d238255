"""The MAVLink face of the emulated ArduPlane: decode, dispatch, acknowledge, stream.

``MavlinkServer.step(state)`` runs once per autopilot tick: it drains every channel,
routes each message between the channels as ArduPilot does (``sitl.mavsim.routing``),
handles those meant for the vehicle (commands, modes, GUIDED setpoints, mission and
parameter protocols, stream requests), then sends the telemetry that is due. Every
COMMAND_LONG/COMMAND_INT gets a COMMAND_ACK; a command the emulation does not know gets
``MAV_RESULT_UNSUPPORTED``. With signing on (``sitl.mavsim.signing``) every channel signs,
and frames it refuses never get here (the channel counts them).

ArduPlane details kept on purpose (docs/mavlink_sitl.md lists the source of each):
- DO_REPOSITION only as COMMAND_INT (as COMMAND_LONG → UNSUPPORTED, as measured on Plane);
  every other command is accepted in either form (``try_command_long_as_command_int``).
- SET_MODE (msg 11) is answered with a COMMAND_ACK whose ``command`` is 11, as ArduPilot does.
- SET_ATTITUDE_TARGET: ``type_mask ^= 0xFF``; roll from ``q`` if ATTITUDE or ROLL_RATE
  "ignore" is clear, pitch likewise with PITCH_RATE, thrust if THROTTLE is clear; rates
  are selectors only. Outside GUIDED both it and SET_POSITION_TARGET_GLOBAL_INT are
  dropped silently.
- SET_POSITION_TARGET_GLOBAL_INT: altitude only, when POSITION_TARGET_TYPEMASK_Z_IGNORE is
  clear; lat/lon/velocities/yaw are ignored.

What PX4 does differently (mode encoding, the commands it takes, SET_ATTITUDE_TARGET,
the mission numbering, OFFBOARD's stream and loss rules) is the server's ``flavour``
(sitl/mavsim/flavour.py); ArduPilot's is the default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.flight.aircraft import AircraftState
from sitl.mavsim.companion_watchdog import CompanionWatchdog
from sitl.mavsim.flavour import ArduPilotFlavour, Flavour
from sitl.mavsim.links import AUTOPILOT_COMPID, AUTOPILOT_SYSID, Channel
from sitl.mavsim.mission_protocol import MissionServer
from sitl.mavsim.param_protocol import ParamServer
from sitl.mavsim.plane import (
    ACCEPTED,
    AUTO,
    DENIED,
    FAILED,
    FORCE_DISARM_MAGIC,
    GUIDED,
    LOITER,
    RTL,
    UNSUPPORTED,
    PlaneVehicle,
)
from sitl.mavsim.routing import Router
from sitl.mavsim.signing import VehicleSigning
from sitl.mavsim.telemetry import (
    AUTOPILOT_VERSION,
    DATA_STREAMS,
    HOME_POSITION,
    StreamSchedule,
    TelemetryEncoder,
)

INT_ONLY = {mav.MAV_CMD_DO_REPOSITION}
Z_IGNORE = mav.POSITION_TARGET_TYPEMASK_Z_IGNORE


@dataclass(frozen=True)
class Cmd:
    """COMMAND_LONG and COMMAND_INT in one shape (``x``, ``y`` degE7 for COMMAND_INT)."""

    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    x: float
    y: float
    z: float
    frame: int
    is_int: bool


def _cmd(msg: mav.MAVLink_message) -> Cmd:
    if msg.get_type() == "COMMAND_INT":
        return Cmd(msg.command, msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y,
                   msg.z, msg.frame, True)
    return Cmd(msg.command, msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
               msg.param6, msg.param7, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, False)


class MavlinkServer:
    """All channels of one vehicle. ``state`` (the flight sim's) is read, never written."""

    def __init__(self, vehicle: PlaneVehicle, signing_key: bytes | None = None,
                 flavour: Flavour | None = None) -> None:
        self.vehicle = vehicle
        self.flavour: Flavour = flavour or ArduPilotFlavour()
        self.signing = VehicleSigning(signing_key)
        self.telemetry = TelemetryEncoder(vehicle, self.flavour)
        self.missions = MissionServer(vehicle, self.telemetry, self.flavour.seq_offset)
        self.params = ParamServer(vehicle.params)
        self.router = Router(AUTOPILOT_SYSID, AUTOPILOT_COMPID)
        self.watchdog = CompanionWatchdog(vehicle)  # the CWD_* applet (off by default)
        self.channels: dict[str, Channel] = {}
        self._schedules: dict[str, StreamSchedule] = {}
        self.unhandled: dict[str, int] = {}
        self.rejected = 0  # setpoints dropped as non-finite
        self._after_ack: list[int] = []
        self._handlers = {
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_MODE": self._on_set_mode,
            "SET_ATTITUDE_TARGET": self._on_attitude_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "SETUP_SIGNING": self._on_setup_signing,
            "HEARTBEAT": lambda ch, msg, state: self.watchdog.heard(msg.get_srcSystem(),
                                                                    msg.get_srcComponent()),
        }
        self._commands = {
            mav.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mav.MAV_CMD_GUIDED_CHANGE_HEADING: lambda ch, c, s: self.vehicle.change_heading(
                int(c.p1), c.p2, c.p3),
            mav.MAV_CMD_GUIDED_CHANGE_SPEED: lambda ch, c, s: self.vehicle.change_speed(
                int(c.p1), c.p2),
            mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE: self._guided_change_altitude,
            mav.MAV_CMD_DO_CHANGE_SPEED: lambda ch, c, s: self.vehicle.do_change_speed(c.p2),
            mav.MAV_CMD_DO_REPOSITION: self._reposition,
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda ch, c, s: self.vehicle.set_mode(RTL),
            mav.MAV_CMD_NAV_LOITER_UNLIM: lambda ch, c, s: self.vehicle.set_mode(LOITER),
            mav.MAV_CMD_MISSION_START: self._mission_start,
            mav.MAV_CMD_DO_SET_MISSION_CURRENT: lambda ch, c, s: (
                ACCEPTED if self.vehicle.set_current(int(c.p1) + self.flavour.seq_offset)
                else DENIED),
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            mav.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda ch, c, s: self._send_now(
                ch, AUTOPILOT_VERSION, s),
            mav.MAV_CMD_GET_HOME_POSITION: lambda ch, c, s: (
                self._send_now(ch, HOME_POSITION, s) if self.vehicle.home_set else FAILED),
        }

    def add_channel(self, channel: Channel) -> Channel:
        if channel.name in self.channels:
            raise ValueError(f"channel {channel.name!r} already exists")
        if self.signing.on:
            self.signing.apply(channel, len(self.channels))
        self.channels[channel.name] = channel
        self._schedules[channel.name] = StreamSchedule()
        return channel

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()

    def reboot(self, t_s: float) -> None:
        """A fault (``sitl.faults``): the autopilot restarts in flight at ``t_s``.

        ``time_boot_ms`` counts from 0 again, every channel's stream rates are back to their
        defaults (a client must ask again) and the vehicle loses its GUIDED targets; mode,
        mission and home are kept. What the vehicle says while it boots is the caller's
        (a silent link)."""
        self.telemetry.boot_t0 = t_s
        self._schedules = {name: StreamSchedule() for name in self.channels}
        self.vehicle.restart_in_flight()

    # ---- the per-tick exchange -------------------------------------------------------------

    def step(self, state: AircraftState) -> None:
        """Handle everything received, then send what is due (telemetry, STATUSTEXT)."""
        channels = self.channels
        for ch in channels.values():
            for msg in ch.receive():
                if not self.router.check_and_forward(ch.name, msg, channels):
                    continue  # for another system or component: relayed, not ours
                handler = self._handlers.get(msg.get_type())
                if handler is not None:
                    handler(ch, msg, state)
                elif not (self.missions.handle(ch, msg, state.t_s)
                          or self.params.handle(ch, msg, channels)):
                    kind = msg.get_type()
                    self.unhandled[kind] = self.unhandled.get(kind, 0) + 1
        self.flavour.step(self.vehicle, state.t_s)  # PX4: the offboard-loss failsafe
        self.watchdog.update(state.t_s)
        self.missions.poll(channels, state.t_s)
        self.params.poll(channels)
        texts = self.vehicle.statustext
        if texts:
            for severity, text in texts:
                out = mav.MAVLink_statustext_message(severity, text.encode()[:50])
                for ch in self.channels.values():
                    ch.send(out)
            texts.clear()
        t = state.t_s
        encode = self.telemetry.encode
        for name, ch in self.channels.items():
            for msgid in self._schedules[name].due(t):
                msg = encode(msgid, state)
                if msg is not None:  # e.g. HOME_POSITION before home exists
                    ch.send(msg)

    # ---- messages ----------------------------------------------------------------------------

    def _on_command(self, ch: Channel, msg: mav.MAVLink_message, state: AircraftState) -> None:
        c = _cmd(msg)
        handler = self._commands.get(c.command)
        if handler is None or (c.command in INT_ONLY and not c.is_int) or (
                not self.flavour.accepts(c.command)):
            result = UNSUPPORTED
        else:
            result = handler(ch, c, state)
        ch.send(mav.MAVLink_command_ack_message(c.command, result, 0, 0, msg.get_srcSystem(),
                                                msg.get_srcComponent()))
        for msgid in self._after_ack:  # requested messages follow the ACK, as on ArduPilot
            out = self.telemetry.encode(msgid, state)
            if out is not None:
                ch.send(out)
        self._after_ack.clear()

    def _on_set_mode(self, ch: Channel, msg: mav.MAVLink_message, state: AircraftState) -> None:
        result = self._set_mode_common(
            msg.base_mode, self.flavour.decode_custom_mode(msg.custom_mode), state.t_s)
        ch.send(mav.MAVLink_command_ack_message(mav.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                                msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_attitude_target(self, ch: Channel, msg: mav.MAVLink_message,
                            state: AircraftState) -> None:
        if not self.flavour.attitude_target(self.vehicle, msg, state.t_s):
            self.rejected += 1  # a NaN/zero quaternion or thrust never reaches the aircraft

    def _on_position_target(self, ch: Channel, msg: mav.MAVLink_message,
                            state: AircraftState) -> None:
        if not self.flavour.position_targets:
            self.unhandled["SET_POSITION_TARGET_GLOBAL_INT"] = (
                self.unhandled.get("SET_POSITION_TARGET_GLOBAL_INT", 0) + 1)  # PX4: not flown
            return
        if self.vehicle.mode != GUIDED or msg.type_mask & Z_IGNORE:
            return
        self.vehicle.change_altitude(msg.coordinate_frame, msg.alt)

    def _on_request_data_stream(self, ch: Channel, msg: mav.MAVLink_message,
                                state: AircraftState) -> None:
        group = DATA_STREAMS.get(msg.req_stream_id, ())
        rate = msg.req_message_rate if msg.start_stop else 0
        for msgid in group:
            self._schedules[ch.name].set_interval(msgid, 1.0 / rate if rate > 0 else 0.0)

    def _on_timesync(self, ch: Channel, msg: mav.MAVLink_message, state: AircraftState) -> None:
        if msg.tc1 == 0:  # a request: answer with our clock (ns), echoing theirs
            ch.send(mav.MAVLink_timesync_message(int(state.t_s * 1e9), msg.ts1))

    def _on_setup_signing(self, ch: Channel, msg: mav.MAVLink_message,
                          state: AircraftState) -> None:
        refusal = self.signing.setup_signing(msg, self.vehicle.armed, list(self.channels.values()))
        if refusal is not None:  # GCS_MAVLINK::send_text: to the asking channel only
            ch.send(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_WARNING, refusal.encode()))

    # ---- commands ------------------------------------------------------------------------------

    def _set_mode_common(self, base_mode: int, mode: int | None, t: float) -> int:
        """``GCS_MAVLINK::_set_mode_common``: only custom modes are understood (``mode``:
        the vehicle's, decoded by the flavour; None: a mode the flavour does not emulate)."""
        if not int(base_mode) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        if mode is None:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED  # PX4: a mode it cannot enter
        return self.flavour.set_mode(self.vehicle, mode, t)

    def _do_set_mode(self, ch: Channel, c: Cmd, state: AircraftState) -> int:
        return self._set_mode_common(int(c.p1), self.flavour.decode_mode(c.p2, c.p3),
                                     state.t_s)

    def _arm_disarm(self, ch: Channel, c: Cmd, state: AircraftState) -> int:
        if c.p1 == 1.0:
            return self.vehicle.arm(True, False)
        if c.p1 == 0.0:
            return self.vehicle.arm(False, int(c.p2) == FORCE_DISARM_MAGIC)
        return UNSUPPORTED

    def _guided_change_altitude(self, ch: Channel, c: Cmd, state: AircraftState) -> int:
        if c.z in (0.0, -1.0):
            return DENIED
        return self.vehicle.change_altitude(c.frame, c.z)

    def _reposition(self, ch: Channel, c: Cmd, state: AircraftState) -> int:
        return self.vehicle.reposition(state, int(c.x), int(c.y), c.frame, c.z,
                                       bool(int(c.p2) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE),
                                       c.p3, not (math.isnan(c.p4) or c.p4 == 0.0))

    def _mission_start(self, ch: Channel, c: Cmd, state: AircraftState) -> int:
        if c.p1 != 0.0 or c.p2 != 0.0:
            return DENIED
        return self.vehicle.set_mode(AUTO)

    def _set_message_interval(self, ch: Channel, c: Cmd, state: AircraftState) -> int:
        msgid = int(c.p1)
        if not self.telemetry.can_encode(msgid) or msgid == AUTOPILOT_VERSION:
            return FAILED
        interval_us = c.p2
        self._schedules[ch.name].set_interval(
            msgid, None if interval_us == 0 else (0.0 if interval_us < 0 else interval_us * 1e-6))
        return ACCEPTED

    def _request_message(self, ch: Channel, c: Cmd, state: AircraftState) -> int:
        return self._send_now(ch, int(c.p1), state)

    def _send_now(self, ch: Channel, msgid: int, state: AircraftState) -> int:
        if not self.telemetry.can_encode(msgid):
            return FAILED
        self._after_ack.append(msgid)
        return ACCEPTED
