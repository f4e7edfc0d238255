"""Follow one MAVLink vehicle: lock on to it, ask for its pose streams, feed the pose track.

The link is the companion's own (``companion.link.transport.MavlinkLink``: asyncio UDP,
TCP or serial with pymavlink's endpoint strings, retried while it cannot be opened), so
``--follow`` takes what ``mavlink.endpoint`` takes.

What is asked of the vehicle (as a ground station asks; ArduPilot's GCS_Common.cpp and
PX4's mavlink_receiver.cpp both handle these):

- ``MAV_CMD_SET_MESSAGE_INTERVAL`` for GLOBAL_POSITION_INT (33) and ATTITUDE (30) at
  ``rate_hz``, repeated every second until acknowledged (at most ``REQUEST_TRIES``);
  only if the vehicle refuses it, or never answers, the legacy ``REQUEST_DATA_STREAM``
  (POSITION and EXTRA1, ArduPilot before 4.0). Not both: on ArduPilot a later stream
  request would reset the per-message interval.
- the origin: ``MAV_CMD_REQUEST_MESSAGE`` HOME_POSITION (242) every second (with the
  older ``MAV_CMD_GET_HOME_POSITION`` if the first is unsupported) until a
  HOME_POSITION arrives; after ``home_wait_s`` without one, the first fix with a
  non-zero lat/lon becomes the origin instead. The origin never moves afterwards (a
  vehicle that re-sets its home at arming keeps the world where it was; a move of more
  than a metre is reported).

The vehicle is the first one that sends a HEARTBEAT from a real autopilot
(``autopilot`` ≠ MAV_AUTOPILOT_INVALID, not a GCS); only the messages of that system and
component are used. This
process sends no HEARTBEAT: it is an observer, and as sysid 254 it is not the
``SYSID_MYGCS`` (255) whose heartbeats ArduPilot's GCS failsafe watches.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.link.transport import MavlinkLink
from sitl.follow.pose import PoseTrack
from sitl.follow.rates import Arrivals
from sitl.mavsim.truth import TruthLog

SOURCE_SYSTEM = 254
SOURCE_COMPONENT = mav.MAV_COMP_ID_USER1
REQUEST_TRIES = 5
STREAMS = {mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: mav.MAV_DATA_STREAM_POSITION,
           mav.MAVLINK_MSG_ID_ATTITUDE: mav.MAV_DATA_STREAM_EXTRA1}
NOT_VEHICLES = (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_TYPE_GIMBAL,
                mav.MAV_TYPE_ADSB, mav.MAV_TYPE_CAMERA)
APERIODIC = ("COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE")  # no rate worth reporting
ACCEPTED = mav.MAV_RESULT_ACCEPTED
UNSUPPORTED = (mav.MAV_RESULT_UNSUPPORTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_FAILED)


class FollowError(RuntimeError):
    """The vehicle cannot be followed (never heard); the message is the one line shown."""


class _LastWarning(logging.Handler):
    """The link's last warning (why it cannot open the endpoint), for the error line."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.message = ""

    def emit(self, record: logging.LogRecord) -> None:
        # the link logs ("MAVLink %s %s: %s", endpoint, state, why): keep the why
        why = record.args[-1] if isinstance(record.args, tuple) and record.args else \
            record.getMessage()
        self.message = str(why).split("; retrying")[0]


@dataclass
class Follower:
    """The vehicle at ``url`` followed into ``track`` (and ``truth``, one record per fix)."""

    url: str
    track: PoseTrack
    truth: TruthLog | None = None
    rate_hz: float = 50.0
    home_wait_s: float = 5.0
    say: Callable[[str], None] = print
    target: tuple[int, int] | None = None  # (sysid, compid) of the vehicle
    heartbeat: Any = None  # its latest HEARTBEAT
    origin_source: str = ""
    streams: dict[str, Arrivals] = field(default_factory=dict)
    acks: dict[int, int] = field(default_factory=dict)  # command -> last result
    latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=200_000))
    errors_m: deque[float] = field(default_factory=lambda: deque(maxlen=200_000))

    def __post_init__(self) -> None:
        self.link = MavlinkLink(self.url, SOURCE_SYSTEM, SOURCE_COMPONENT,
                                is_autopilot=self._is_vehicle_heartbeat)
        self._tries: dict[tuple[int, int], int] = {}
        self._first_fix: Any = None
        self._home_moved_said = False
        self._why = _LastWarning()
        logging.getLogger("companion.link").addHandler(self._why)

    # ------------------------------------------------------------------ receive

    def _is_vehicle_heartbeat(self, msg: Any) -> bool:
        return (msg.get_type() == "HEARTBEAT" and self.target is not None
                and (msg.get_srcSystem(), msg.get_srcComponent()) == self.target)

    def deliver(self, msg: Any, t: float) -> None:
        kind = msg.get_type()
        if self.target is None:
            if (kind != "HEARTBEAT" or msg.autopilot == mav.MAV_AUTOPILOT_INVALID
                    or msg.type in NOT_VEHICLES):
                return
            self.target = (msg.get_srcSystem(), msg.get_srcComponent())
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
            return  # another vehicle, or another component of it (a companion's heartbeat)
        self.streams.setdefault(kind, Arrivals()).add(t)
        if kind == "HEARTBEAT":
            self.heartbeat = msg
        elif kind == "GLOBAL_POSITION_INT":
            self._position(msg, t)
        elif kind == "ATTITUDE":
            self.track.on_attitude(msg)
        elif kind == "HOME_POSITION":
            self._home(msg)
        elif kind == "COMMAND_ACK":
            self.acks[msg.command] = msg.result

    def _home(self, msg: Any) -> None:
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if self.track.origin is None:
            self.track.set_origin(lat, lon)
            self.origin_source = "HOME_POSITION"
            self.say(f"origin: HOME_POSITION {lat:.7f}, {lon:.7f}")
            return
        east, north = self.track.origin.to_local(lat, lon)
        if math.hypot(east, north) > 1.0 and not self._home_moved_said:
            self._home_moved_said = True
            self.say(f"the vehicle's home moved {math.hypot(east, north):.1f} m; the world "
                     "stays about the origin taken first")

    def _position(self, msg: Any, t: float) -> None:
        if self.track.origin is None:
            if self._first_fix is None and (msg.lat or msg.lon):
                self._first_fix = msg
            return
        got = self.track.on_position(msg, t)
        if got is None:
            return
        fix, error = got
        self.latency_s.append(t - fix.t_s)  # + the unknown clock offset: only spreads count
        if error is not None:
            self.errors_m.append(error)
        if self.truth is None:
            return
        _, att = self.track.latest
        hb = self.heartbeat
        vehicle: dict[str, Any] = {
            "north_m": fix.north_m, "east_m": fix.east_m, "alt_m": fix.alt_m,
            "lat_deg": fix.lat_deg, "lon_deg": fix.lon_deg, "vn_mps": fix.vn_mps,
            "ve_mps": fix.ve_mps,
            "mode": None if hb is None else hb.custom_mode,
            "mode_name": None if hb is None else mavutil.mode_string_v10(hb),
            "armed": None if hb is None else bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED),
        }
        if att is not None:
            vehicle |= {"roll_deg": math.degrees(att.roll_rad),
                        "pitch_deg": math.degrees(att.pitch_rad),
                        "yaw_deg": math.degrees(att.yaw_rad)}
        self.truth.write(fix.t_s, fix.east_m, fix.north_m, vehicle, {
            "received_s": t, "extrapolation_error_m": error})

    # ------------------------------------------------------------------ ask

    def _command(self, command: int, *params: float) -> None:
        assert self.target is not None
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.link.send(mav.MAVLink_command_long_message(*self.target, command, 0, *p))

    def _try(self, command: int, param1: int, done: bool) -> bool:
        """Whether to ask (again): not ``done`` and tried fewer than ``REQUEST_TRIES`` times."""
        n = self._tries.get((command, param1), 0)
        if done or n >= REQUEST_TRIES:
            return False
        self._tries[(command, param1)] = n + 1
        return True

    def request(self, since_heard_s: float) -> None:
        """One round of asking (called every second)."""
        interval = mav.MAV_CMD_SET_MESSAGE_INTERVAL
        for msgid, stream in STREAMS.items():
            refused = self.acks.get(interval) in UNSUPPORTED
            unanswered = self._tries.get((interval, msgid), 0) >= REQUEST_TRIES \
                and interval not in self.acks
            name = mav.mavlink_map[msgid].msgname
            arriving = name in self.streams
            if refused or unanswered:
                if self._try(-1, stream, False):  # the legacy request: REQUEST_TRIES times
                    assert self.target is not None
                    self.link.send(mav.MAVLink_request_data_stream_message(
                        *self.target, stream, max(1, round(self.rate_hz)), 1))
            elif self._try(interval, msgid, arriving and self.acks.get(interval) == ACCEPTED):
                self._command(interval, msgid, 1e6 / self.rate_hz)
        if self.track.origin is None:
            if "HOME_POSITION" not in self.streams:
                if self.acks.get(mav.MAV_CMD_REQUEST_MESSAGE) in UNSUPPORTED:
                    self._command(mav.MAV_CMD_GET_HOME_POSITION)
                else:
                    self._command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
            if since_heard_s >= self.home_wait_s and self._first_fix is not None:
                fix = self._first_fix
                self.track.set_origin(fix.lat / 1e7, fix.lon / 1e7)
                self.origin_source = "first fix"
                self.say(f"origin: no HOME_POSITION in {self.home_wait_s:g} s; the first fix "
                         f"{fix.lat / 1e7:.7f}, {fix.lon / 1e7:.7f}")

    # ------------------------------------------------------------------ run

    async def run(self, stop: asyncio.Event, wait_s: float,
                  every_second: Callable[[], None] = lambda: None) -> None:
        """Follow until ``stop``; ``FollowError`` if no vehicle is heard in ``wait_s``."""
        loop = asyncio.get_running_loop()
        self.link.start(loop, self.deliver)
        try:
            t0 = loop.time()
            while self.target is None:
                if stop.is_set():
                    return
                if loop.time() - t0 > wait_s:
                    why = f" ({self._why.message})" if self._why.message else ""
                    raise FollowError(f"--follow {self.url}: no vehicle heard in {wait_s:g} s"
                                      + why)
                await asyncio.sleep(0.05)
            heard = loop.time()
            self.say(f"following system {self.target[0]} component {self.target[1]} "
                     f"on {self.url}")
            while not stop.is_set():
                self.request(loop.time() - heard)
                every_second()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), 1.0)
        finally:
            self.link.close()
            logging.getLogger("companion.link").removeHandler(self._why)

    def summary(self) -> dict[str, Any]:
        """Rates achieved, latency spread and extrapolation error (``--json``)."""
        lat = np.asarray(self.latency_s)
        err = np.asarray(self.errors_m)
        spans = np.asarray(self.track.spans_s)
        spread = lat - lat.min() if lat.size else lat

        def pct(a: np.ndarray, q: float, scale: float = 1.0) -> float | None:
            return round(float(np.percentile(a, q)) * scale, 3) if a.size else None

        return {
            "target": list(self.target) if self.target else None,
            "origin": self.origin_source or None,
            "rates_hz": {k: round(s.rate_hz, 2) for k, s in sorted(self.streams.items())
                         if s.count >= 3 and k not in APERIODIC},
            "requested_hz": self.rate_hz,
            "acks": {mav.enums["MAV_CMD"][c].name if c in mav.enums["MAV_CMD"] else str(c):
                     mav.enums["MAV_RESULT"][r].name for c, r in self.acks.items()},
            "latency_spread_ms_p50": pct(spread, 50, 1e3),
            "latency_spread_ms_p99": pct(spread, 99, 1e3),
            "extrapolation_error_m_p50": pct(err, 50),
            "extrapolation_error_m_p99": pct(err, 99),
            "pose_samples": self.track.samples,
            "extrapolated_ms_p50": pct(spans, 50, 1e3),
            "extrapolated_ms_p99": pct(spans, 99, 1e3),
            "frozen_samples": self.track.frozen,
            "link": self.link.health(),
        }
