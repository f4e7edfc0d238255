"""A scripted ArduPilot for driving ``CompanionCore`` with pymavlink messages.

``ArduPilotLike`` answers what the companion sends the way ArduPlane does where the
companion depends on it (docs/companion.md "Fields read"): the mission download with
MISSION_CURRENT.total excluding home, DO_SET_MODE with a COMMAND_ACK and the mode in the
next HEARTBEAT (1 Hz), SET_MESSAGE_INTERVAL, PARAM_REQUEST_READ with PARAM_VALUE. Tests
script the bad luck: a link dropout, a refused or lost ACK, a pilot's mode change, a
spoofed message. ``scripted_threat`` replaces the guidance's "a repulsive field acts"
with a switch the test flips, so the supervisor is tested without a tracker scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import parse_config
from companion.core import CompanionCore
from companion.measurement import Return

AP = (1, 1)
LAT0, LON0 = -353632620, 1491652370  # degE7
CFG = parse_config({"sensors": [{"id": "front", "kind": "laser", "rate_hz": 50.0}]})
AUTO, GUIDED = mav.PLANE_MODE_AUTO, mav.PLANE_MODE_GUIDED
M_PER_DEG_LAT = 111_319.49


def msg(m: mav.MAVLink_message, src: tuple[int, int] = AP) -> mav.MAVLink_message:
    """``m`` as if received from ``src``."""
    m._header = mav.MAVLink_header(m.id, srcSystem=src[0], srcComponent=src[1])
    return m


def heartbeat(mode: int, src: tuple[int, int] = AP, kind: int = mav.MAV_TYPE_FIXED_WING,
              autopilot: int = mav.MAV_AUTOPILOT_ARDUPILOTMEGA) -> mav.MAVLink_message:
    return msg(mav.MAVLink_heartbeat_message(kind, autopilot, 0, mode, 4, 3), src)


def items(norths: tuple[float, ...], east: float = 0.0
          ) -> list[mav.MAVLink_mission_item_int_message]:
    """Home plus waypoints due north of it (metres), as MISSION_ITEM_INT."""
    out = []
    lon = LON0 + round(east / (M_PER_DEG_LAT * math.cos(math.radians(LAT0 * 1e-7))) * 1e7)
    for seq, north in enumerate((0.0, *norths)):
        lat = LAT0 + round(north / M_PER_DEG_LAT * 1e7)
        out.append(msg(mav.MAVLink_mission_item_int_message(
            0, 0, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT,
            0, 1, 0, 0, 0, 0, lat, LON0 if seq == 0 else lon, 50.0,
            mav.MAV_MISSION_TYPE_MISSION)))
    return out


@dataclass
class ArduPilotLike:
    """Answers the companion as ArduPlane does; flies due north at 12 m/s."""

    items: list[mav.MAVLink_mission_item_int_message]
    src: tuple[int, int] = AP
    mode: int = AUTO
    seq: int = 1
    boot_t: float = 0.0  # companion time at which the autopilot booted
    deny_modes: int = 0  # refuse this many DO_SET_MODE (MAV_RESULT_DENIED)
    lose_acks_until: float = -math.inf  # ACKs (and telemetry) lost before this time
    params: dict[str, float] = field(default_factory=lambda: {"GUIDED_P": 5000.0,
                                                              "ROLL_LIMIT_DEG": 45.0})
    answer_params: bool = True
    request_lists: int = 0
    set_modes: list[tuple[float, int]] = field(default_factory=list)
    intervals: list[float] = field(default_factory=list)  # times SET_MESSAGE_INTERVAL came
    param_reads: list[str] = field(default_factory=list)
    home_requests: int = 0
    t: float = 0.0

    def answer(self, out: list[mav.MAVLink_message]) -> list[mav.MAVLink_message]:
        replies: list[mav.MAVLink_message] = []
        for m in out:
            kind = m.get_type()
            if kind == "MISSION_REQUEST_LIST":
                self.request_lists += 1
                replies.append(msg(mav.MAVLink_mission_count_message(
                    255, 0, len(self.items), mav.MAV_MISSION_TYPE_MISSION), self.src))
            elif kind == "MISSION_REQUEST_INT" and m.seq < len(self.items):
                replies.append(msg(self.items[m.seq], self.src))
            elif kind == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE:
                replies += self._set_mode(int(m.param2))
            elif kind == "COMMAND_LONG" and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.intervals.append(self.t)
            elif kind == "COMMAND_LONG" and m.command == mav.MAV_CMD_REQUEST_MESSAGE:
                self.home_requests += 1
            elif kind == "PARAM_REQUEST_READ":
                name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else \
                    m.param_id.decode().rstrip("\x00")
                self.param_reads.append(name)
                if self.answer_params and name in self.params:
                    replies.append(msg(mav.MAVLink_param_value_message(
                        name.encode(), self.params[name], mav.MAV_PARAM_TYPE_REAL32,
                        len(self.params), 0), self.src))
        if self.t < self.lose_acks_until:
            return [r for r in replies if r.get_type() != "COMMAND_ACK"]
        return replies

    def _set_mode(self, mode: int) -> list[mav.MAVLink_message]:
        self.set_modes.append((self.t, mode))
        if self.deny_modes > 0:
            self.deny_modes -= 1
            result = mav.MAV_RESULT_DENIED
        else:
            self.mode, result = mode, mav.MAV_RESULT_ACCEPTED
        return [msg(mav.MAVLink_command_ack_message(mav.MAV_CMD_DO_SET_MODE, result, 0, 0,
                                                    1, 191), self.src)]

    def position(self, t: float) -> tuple[int, int]:
        """(lat, lon) degE7 at ``t``: due north of home at 12 m/s."""
        return LAT0 + round(12.0 * t / M_PER_DEG_LAT * 1e7), LON0

    def telemetry(self, t: float) -> list[mav.MAVLink_message]:
        self.t = t
        if t < self.lose_acks_until:
            return []
        lat, lon = self.position(t)
        out = []
        if round(t * 10) % 10 == 0:  # HEARTBEAT at 1 Hz, as ArduPilot sends it
            out.append(heartbeat(self.mode, self.src))
        boot_ms = max(int((t - self.boot_t) * 1000), 0)
        out += [
            msg(mav.MAVLink_home_position_message(LAT0, LON0, 0, 0, 0, 0, [1, 0, 0, 0],
                                                  0, 0, 0, 0), self.src),
            msg(mav.MAVLink_global_position_int_message(boot_ms, lat, lon, 50_000, 50_000,
                                                        1200, 0, 0, 0), self.src),
            msg(mav.MAVLink_mission_current_message(self.seq, len(self.items) - 1,
                                                    mav.MISSION_STATE_ACTIVE, 1), self.src),
        ]
        return out


def fly(ap: ArduPilotLike, core: CompanionCore, t0: float, t1: float,
        extra=None, dt: float = 0.1) -> float:
    """Step the pair from ``t0`` to ``t1``; ``extra(t)`` adds messages (spoofs) per step."""
    t = t0
    while t < t1 - 1e-9:
        inbound = ap.telemetry(t) + (extra(t) if extra else [])
        for m in inbound:
            ap.answer(core.on_message(m, t))
        core.on_measurement(Return("front", t, None), t)  # the laser: no obstacle
        out = core.step(t)
        replies = ap.answer(out)
        while replies:  # the protocol turn-arounds (mission items, ACKs)
            nxt = []
            for r in replies:
                nxt += ap.answer(core.on_message(r, t))
            replies = nxt
        t = round(t + dt, 9)
    return t


@dataclass
class Threat:
    """The switch ``scripted_threat`` reads: a repulsive field acts while ``on``."""

    on: bool = False
    track_id: int = 7
    egos: list[np.ndarray] = field(default_factory=list)  # positions guidance was given


def scripted_threat(monkeypatch) -> Threat:
    """Replace ``guidance_step``'s engaged flag by the test's switch (full-rate left turn)."""
    import companion.core as core_module

    threat = Threat()
    real = core_module.guidance_step

    def step(avoid, ego, tracks, path, dt, cfg, sensor_range):
        threat.egos.append(np.array(ego.pos[0]))
        g, state = real(avoid, ego, tracks, path, dt, cfg, sensor_range)
        if threat.on:
            rate = cfg.airframe.max_yaw_rate_rad_s
            g = replace(g, engaged=np.array([True]), track_id=np.array([threat.track_id]),
                        turn_rate=np.array([rate]),
                        course=np.array([float(ego.heading[0]) + rate * dt]))
        return g, state

    monkeypatch.setattr(core_module, "guidance_step", step)
    return threat


def engaging(monkeypatch) -> tuple[Threat, ArduPilotLike, CompanionCore, float]:
    """A core 3 s into a straight mission with the scripted threat just switched on."""
    threat = scripted_threat(monkeypatch)
    ap = ArduPilotLike(items((300.0, 600.0, 900.0)))
    core = CompanionCore(CFG)
    t = fly(ap, core, 0.0, 3.0)
    threat.on = True
    return threat, ap, core, t
