"""The followed vehicle's pose, from its telemetry, at any sensor sample time.

Inputs (MAVLink common messages, what ArduPilot, PX4 and ``sitl autopilot`` all send):

- ``GLOBAL_POSITION_INT``: lat/lon (1e-7 deg), relative altitude (mm), NED ground velocity
  (cm/s), ``time_boot_ms``. Position is taken into the local frame about the origin
  (``companion.link.frames.LocalFrame``: x east, y north, as the world's obstacles).
- ``ATTITUDE``: roll, pitch, yaw (NED, rad) and body rates, ``time_boot_ms``; without it
  the yaw is ``GLOBAL_POSITION_INT.hdg`` (UINT16_MAX: unknown, the course instead).

Time: the world's clock is the vehicle's ``time_boot_ms`` (seconds), the clock
``sitl autopilot`` places its moving obstacles by. A sensor samples at ``t`` on this
host's ``time.monotonic``; the map is ``t_vehicle = t - offset`` with ``offset`` the
least ``arrival - time_boot`` of the last ``window_s`` of position messages: the
least-delayed message bounds the true offset from above, and the window lets it follow a
vehicle clock that drifts (a loaded SITL that falls behind the wall clock). A
``time_boot_ms`` that jumps back by more than a second is a reboot: the window restarts.

Extrapolation: the pose at ``t_vehicle`` is the latest message's, moved on by its
velocity (position) and its earth-frame yaw rate (yaw), for at most
``max_extrapolation_s``; a pose older than that is frozen (a lost link does not fly the
sensor off into the distance). Because ``t_vehicle`` is never before the latest message
(``offset`` ≤ its ``arrival - time_boot``), there is nothing to interpolate between: the
pose is always the newest message carried forward. Roll and pitch are not extrapolated
(the sensors here are 2-D: only the yaw turns the beam).

Threads: the asyncio thread ingests; emulator threads call the track. Everything a
reader needs is one tuple, replaced whole, so a sample never mixes two messages.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.link.frames import LocalFrame, ned_yaw_to_enu_rad
from sitl.mavsim.sensor_truth import Pose

UNKNOWN_HDG = 65535


@dataclass(frozen=True)
class Fix:
    """One GLOBAL_POSITION_INT in the local frame (vehicle time ``t_s``)."""

    t_s: float
    east_m: float
    north_m: float
    alt_m: float  # above home
    ve_mps: float
    vn_mps: float
    lat_deg: float
    lon_deg: float
    hdg_rad: float | None  # NED yaw, None if unknown


@dataclass(frozen=True)
class Attitude:
    """One ATTITUDE (vehicle time ``t_s``); ``yaw_rate`` is the earth-frame yaw rate."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float  # NED
    yaw_rate_rad_s: float


def earth_yaw_rate(roll: float, pitch: float, q: float, r: float) -> float:
    """dψ/dt from body rates (ZYX Euler kinematics): (q sin φ + r cos φ) / cos θ."""
    c = math.cos(pitch)
    return (q * math.sin(roll) + r * math.cos(roll)) / c if abs(c) > 1e-3 else 0.0


class PoseTrack:
    """A ``PoseSource`` (``sitl.mavsim.sensor_truth``) fed with MAVLink messages."""

    def __init__(self, window_s: float = 5.0, max_extrapolation_s: float = 0.5) -> None:
        self.window_s = window_s
        self.max_extrapolation_s = max_extrapolation_s
        self.origin: LocalFrame | None = None
        self._offsets: deque[tuple[float, float]] = deque()  # (arrival, offset), min-queue
        self._last_boot_s = -math.inf
        # what readers use, replaced whole: (offset, latest fix, latest attitude)
        self._now: tuple[float, Fix | None, Attitude | None] = (math.nan, None, None)
        self.samples = 0  # pose requests answered
        self.frozen = 0  # of which the newest fix was older than max_extrapolation_s
        self.spans_s: deque[float] = deque(maxlen=200_000)  # carry-forward of recent samples

    # ------------------------------------------------------------------ ingest

    def set_origin(self, lat_deg: float, lon_deg: float) -> None:
        self.origin = LocalFrame(lat_deg, lon_deg)

    def _clock(self, boot_s: float, arrival: float) -> float:
        """Fold one message's (time_boot, arrival) into the offset; the offset now."""
        if boot_s < self._last_boot_s - 1.0:
            self._offsets.clear()  # the vehicle rebooted: its clock restarted
        self._last_boot_s = boot_s
        off = arrival - boot_s
        q = self._offsets
        while q and q[-1][1] >= off:
            q.pop()
        q.append((arrival, off))
        while q[0][0] < arrival - self.window_s:
            q.popleft()
        return q[0][1]

    def on_position(self, msg: mav.MAVLink_global_position_int_message, arrival: float
                    ) -> tuple[Fix, float | None] | None:
        """A GLOBAL_POSITION_INT: the fix and how far the previous one, carried forward to
        this one's time, was from it (the extrapolation error, m; None for the first)."""
        if self.origin is None:
            return None
        boot_s = msg.time_boot_ms / 1000.0
        lat, lon = msg.lat / 1e7, msg.lon / 1e7
        east, north = self.origin.to_local(lat, lon)
        fix = Fix(boot_s, east, north, msg.relative_alt / 1000.0, msg.vy / 100.0,
                  msg.vx / 100.0, lat, lon,
                  None if msg.hdg == UNKNOWN_HDG else math.radians(msg.hdg / 100.0))
        offset, prev, att = self._now
        error = None
        if prev is not None and boot_s >= prev.t_s:
            e, n = _carry(prev, boot_s, self.max_extrapolation_s)
            error = math.hypot(e - east, n - north)
        offset = self._clock(boot_s, arrival)
        self._now = (offset, fix, att)
        return fix, error

    def on_attitude(self, msg: mav.MAVLink_attitude_message) -> Attitude:
        """An ATTITUDE (the position messages set the clock: one offset for both)."""
        roll, pitch = msg.roll, msg.pitch
        att = Attitude(msg.time_boot_ms / 1000.0, roll, pitch, msg.yaw,
                       earth_yaw_rate(roll, pitch, msg.pitchspeed, msg.yawspeed))
        offset, fix, _ = self._now
        self._now = (offset, fix, att)
        return att

    # ------------------------------------------------------------------ read

    def vehicle_time(self, t: float) -> float:
        """The vehicle's clock at host time ``t`` (NaN before the first fix)."""
        return t - self._now[0]

    @property
    def latest(self) -> tuple[Fix | None, Attitude | None]:
        _, fix, att = self._now
        return fix, att

    def __call__(self, t: float) -> Pose | None:
        offset, fix, att = self._now
        if fix is None:
            return None
        tv = max(t - offset, fix.t_s)
        span = tv - fix.t_s
        self.samples += 1
        if span > self.max_extrapolation_s:
            self.frozen += 1
        self.spans_s.append(min(span, self.max_extrapolation_s))
        east, north = _carry(fix, tv, self.max_extrapolation_s)
        if att is not None:
            dt = min(max(tv - att.t_s, 0.0), self.max_extrapolation_s)
            yaw = att.yaw_rad + att.yaw_rate_rad_s * dt
        elif fix.hdg_rad is not None:
            yaw = fix.hdg_rad
        else:  # no attitude, no heading: the ground track (NED)
            yaw = math.atan2(fix.ve_mps, fix.vn_mps)
        return Pose(tv, east, north, ned_yaw_to_enu_rad(yaw), fix.ve_mps, fix.vn_mps)


def _carry(fix: Fix, t_s: float, max_s: float) -> tuple[float, float]:
    """(east, north) of ``fix`` carried forward to ``t_s`` at its velocity (≤ ``max_s``)."""
    dt = min(max(t_s - fix.t_s, 0.0), max_s)
    return fix.east_m + fix.ve_mps * dt, fix.north_m + fix.vn_mps * dt
