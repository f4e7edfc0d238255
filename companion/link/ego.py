"""Own-ship state and the mission path, built from the autopilot's telemetry.

``EgoTracker`` keeps the latest of each message the guidance needs and turns them into
the batch-1 ``EgoBatch`` of the core at the time the shell asks for (``ego(t)``):

- position and ground velocity from GLOBAL_POSITION_INT (the fused EKF solution), dead-
  reckoned from the time it arrived to ``t`` with that velocity, because the autopilot
  streams it at 5-10 Hz while the guidance steps at its own rate;
- heading = course over ground (what the kinematic model and the CPA test need); below
  ``MIN_COURSE_SPEED`` the course is undefined and ATTITUDE's yaw stands in (then
  GLOBAL_POSITION_INT.hdg);
- VFR_HUD's airspeed for the health report; HEARTBEAT's custom_mode (the flight mode);
  MISSION_CURRENT's seq (the item the autopilot flies to); HOME_POSITION latches the
  origin of the local frame (``frames.LocalFrame``), once a position fix agrees with it.

``ego(t)`` is None while the origin is unknown or the position is older than the
timeout: the caller treats that as the "no ego state" failsafe.

Every fix passes plausibility gates first (docs/companion.md "Ego plausibility"): lat/lon
in range and within ``MAX_RANGE_M`` of home, ground speed within the airframe's bound,
``time_boot_ms`` not going back (a step back of more than ``REBOOT_BACK_MS`` is a reboot:
counted in ``reboots`` and flagged for the core), and no jump from the last accepted fix
beyond max(speed) × dt + ``JUMP_MARGIN_M``. A rejected message is counted in ``rejected``
by reason and never reaches the guidance; a run of rejected fixes that agree with each
other replaces the reference only once the accepted one is older than the timeout.

``mission_path`` turns downloaded mission items into plain local waypoints: the
NAV items that carry a position, in sequence order, with the mission seq of each
waypoint so the guidance's waypoint index and the autopilot's current item can be
mapped both ways.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.batch import EgoBatch
from companion.geometry import wrap_angle
from companion.link.frames import (
    LocalFrame,
    cdeg_to_enu_rad,
    deg_e7_to_deg,
    ned_velocity_cm_to_enu,
    ned_yaw_to_enu_rad,
)

MIN_COURSE_SPEED = 1.0  # m/s: below this the ground track gives no usable course
JUMP_MARGIN_M = 25.0  # [PROP] a fix may sit this far from the last one beyond speed × dt
MAX_RANGE_M = 100_000.0  # [PROP] a fix this far from home is not this small aircraft
REBOOT_BACK_MS = 1000  # time_boot_ms this far back: the autopilot restarted

# NAV commands whose lat/lon is a place the aircraft flies to (ArduPlane's mission).
POSITION_NAV_COMMANDS = frozenset({
    mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_SPLINE_WAYPOINT, mav.MAV_CMD_NAV_LOITER_UNLIM,
    mav.MAV_CMD_NAV_LOITER_TURNS, mav.MAV_CMD_NAV_LOITER_TIME, mav.MAV_CMD_NAV_LAND,
    mav.MAV_CMD_NAV_LOITER_TO_ALT,
})


@dataclass(frozen=True)
class MissionPath:
    """The mission's positional waypoints (local ENU, m) and the mission seq of each.

    Plain numbers: the core turns ``points`` into the guidance's ``PathBatch`` (the link
    does not depend on the guidance code). ``seqs`` maps the guidance's waypoint index and
    the autopilot's current item both ways.
    """

    points: tuple[tuple[float, float], ...]
    seqs: tuple[int, ...]

    def index_of_seq(self, seq: int) -> int:
        """Path index of the first waypoint at or after mission item ``seq`` (last if none)."""
        for i, s in enumerate(self.seqs):
            if s >= seq:
                return i
        return len(self.seqs) - 1

    def seq_of_index(self, index: int) -> int:
        return self.seqs[min(max(index, 0), len(self.seqs) - 1)]


def mission_path(items: Sequence[mav.MAVLink_mission_item_int_message],
                 frame: LocalFrame, first_seq: int = 1) -> MissionPath | None:
    """The NAV-with-position items (seq ≥ ``first_seq``) as local waypoints.

    ArduPilot's item 0 is home (``first_seq`` 1); PX4's mission has no home item, its
    seq 0 is the first waypoint (``first_seq`` 0, companion/link/flavour.py).

    Items at lat = lon = 0 mean "here" to ArduPilot and have no fixed place: skipped, as
    are items outside the lat/lon range. DO_JUMP is not unrolled: while the autopilot
    flies AUTO its MISSION_CURRENT is authoritative and resynchronises the guidance's
    waypoint. None if no item qualifies.
    """
    pts: list[tuple[float, float]] = []
    seqs: list[int] = []
    for it in sorted(items, key=lambda m: m.seq):
        if (it.seq < first_seq or it.command not in POSITION_NAV_COMMANDS
                or (it.x == 0 and it.y == 0) or not lat_lon_in_range(it.x, it.y)):
            continue
        pts.append(frame.to_local(deg_e7_to_deg(it.x), deg_e7_to_deg(it.y)))
        seqs.append(int(it.seq))
    return MissionPath(tuple(pts), tuple(seqs)) if pts else None


def lat_lon_in_range(lat_e7: int, lon_e7: int) -> bool:
    """Latitude within ±90°, longitude within ±180° (degE7), as the MAVLink fields define."""
    return abs(lat_e7) <= 900_000_000 and abs(lon_e7) <= 1_800_000_000


@dataclass
class _Fix:
    t: float
    x: float
    y: float
    vx: float
    vy: float
    hdg_cdeg: int


class BootClock:
    """Maps the autopilot's ``time_boot_ms`` onto the companion's clock.

    offset = min over messages of (arrival - boot time): the least-delayed message bounds
    the link latency, so a sample's own time is ``boot + offset`` however late it was
    delivered (a 5 Hz position that waited 100 ms is 1.5 m old at 15 m/s). A mapped time
    more than ``reset_s`` in the past means the autopilot rebooted (its clock restarted):
    the offset is taken afresh.
    """

    def __init__(self, reset_s: float = 1.0) -> None:
        self.reset_s = reset_s
        self.offset: float | None = None

    def sample_time(self, time_boot_ms: int, t: float) -> float:
        boot = time_boot_ms / 1000.0
        if self.offset is None or t - (boot + self.offset) > self.reset_s:
            self.offset = t - boot
        self.offset = min(self.offset, t - boot)
        return boot + self.offset


class EgoTracker:
    """Latest telemetry of the autopilot, and the ``EgoBatch`` it implies at a time ``t``."""

    def __init__(self, timeout_s: float, max_speed_mps: float = math.inf) -> None:
        self.timeout_s = timeout_s
        self.max_speed_mps = max_speed_mps
        self.frame: LocalFrame | None = None
        self.heartbeat_t: float = -math.inf
        self.mission_seq: int | None = None
        self.mission_total: int | None = None
        self.mission_id: int | None = None  # MISSION_CURRENT.mission_id where sent (newer)
        self.airspeed_mps: float | None = None
        self.alt_rel_m: float | None = None
        self.climb_mps: float | None = None  # GLOBAL_POSITION_INT -vz (PX4 offboard pitch)
        self.rejected: dict[str, int] = {}
        self.reject_t: float = -math.inf  # when the gates last refused a fix
        self.reboots = 0
        self.rebooted = False  # set on a reboot; the core clears it after re-requesting
        self._fix: _Fix | None = None
        self._candidate: _Fix | None = None  # the last rejected fix (a new consistent run?)
        self._boot_ms: int | None = None
        self._pending_fix: tuple[mav.MAVLink_message, float] | None = None
        self._pending_home: mav.MAVLink_message | None = None  # until a position agrees
        self._yaw: tuple[float, float, float] | None = None  # (t, ENU yaw, ENU yaw rate)
        self.clock = BootClock()

    def on_message(self, msg: mav.MAVLink_message, t: float) -> None:
        """Take one message from the autopilot (others are ignored), received at ``t``."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.heartbeat_t = t
        elif kind == "GLOBAL_POSITION_INT":
            self._on_position(msg, t)
        elif kind == "ATTITUDE":
            values = (msg.roll, msg.pitch, msg.yaw, msg.pitchspeed, msg.yawspeed)
            if all(math.isfinite(v) for v in values) and abs(msg.pitch) < 1.5:
                # Euler yaw rate from the body rates: ψ̇ = (q sinφ + r cosφ) / cosθ
                rate = ((msg.pitchspeed * math.sin(msg.roll) + msg.yawspeed * math.cos(msg.roll))
                        / math.cos(msg.pitch))
                self._yaw = (self.clock.sample_time(msg.time_boot_ms, t),
                             ned_yaw_to_enu_rad(msg.yaw), -rate)
        elif kind == "VFR_HUD":
            self.airspeed_mps = float(msg.airspeed) if math.isfinite(msg.airspeed) else None
        elif kind == "MISSION_CURRENT":
            self.mission_seq = int(msg.seq)
            total = getattr(msg, "total", 0)  # MAVLink 2 extension; 0 = not sent
            self.mission_total = int(total) if total else self.mission_total
            self.mission_id = getattr(msg, "mission_id", None) or self.mission_id
        elif kind == "HOME_POSITION" and self.frame is None and (msg.latitude or msg.longitude):
            if not (lat_lon_in_range(msg.latitude, msg.longitude)
                    and abs(msg.latitude) < 890_000_000):  # the local frame's own bound
                self._reject("lat_lon_range", t)
                return
            self._pending_home = msg
            self._latch_home(t)

    def _latch_home(self, t: float) -> None:
        """Latch the origin from a HOME_POSITION that agrees with the aircraft's position.

        The origin never moves once latched, and every fix farther than ``MAX_RANGE_M``
        from it is refused; so one HOME_POSITION spoofed before the real one (the MAVLink
        fuzz found it: a random home from the autopilot's own ids) would refuse every real
        fix for good. A home is therefore taken only with a position fix within
        ``MAX_RANGE_M`` of it; one that disagrees is counted (``home_far_from_position``)
        and dropped, and the core's periodic HOME request brings the next one.
        """
        home, pending = self._pending_home, self._pending_fix
        if home is None or pending is None:
            return
        self._pending_home = None
        frame = LocalFrame.from_deg_e7(home.latitude, home.longitude)
        if math.hypot(*frame.local_of_deg_e7(pending[0].lat, pending[0].lon)) > MAX_RANGE_M:
            self._reject("home_far_from_position", t)
            return
        self.frame, self._pending_fix = frame, None
        self._on_position(*pending)

    def _reject(self, reason: str, t: float) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.reject_t = t

    def _boot_time_ok(self, boot_ms: int, t: float) -> bool:
        """False for a stale (reordered) sample; a large step back is a reboot.

        An equal time is accepted: older Plane stamped GLOBAL_POSITION_INT with the GPS
        fix time (``gps.last_fix_time_ms()``), which repeats between fixes.
        """
        last = self._boot_ms
        if last is not None and boot_ms < last:
            if last - boot_ms <= REBOOT_BACK_MS:
                self._reject("out_of_order", t)
                return False
            self.reboots += 1
            self.rebooted = True
            self._fix = self._candidate = None  # a restarted EKF: no reference to jump from
        self._boot_ms = boot_ms
        return True

    def _on_position(self, msg: mav.MAVLink_global_position_int_message, t: float) -> None:
        if msg.lat == 0 and msg.lon == 0:
            return  # no position yet (ArduPilot sends zeros before the EKF has an origin)
        if not lat_lon_in_range(msg.lat, msg.lon):
            self._reject("lat_lon_range", t)
            return
        if self.frame is None:
            self._pending_fix = (msg, t)  # kept until the origin is known
            self._latch_home(t)
            return
        x, y = self.frame.local_of_deg_e7(msg.lat, msg.lon)
        vx, vy = ned_velocity_cm_to_enu(msg.vx, msg.vy)
        if math.hypot(x, y) > MAX_RANGE_M:
            self._reject("far_from_home", t)
            return
        if math.hypot(vx, vy) > self.max_speed_mps:
            self._reject("speed", t)
            return
        if not self._boot_time_ok(int(msg.time_boot_ms), t):
            return
        fix = _Fix(self.clock.sample_time(msg.time_boot_ms, t), x, y, vx, vy, int(msg.hdg))
        if self._fix is not None and not self._consistent(self._fix, fix):
            candidate, self._candidate = self._candidate, fix
            if not (candidate is not None and self._consistent(candidate, fix)
                    and fix.t - self._fix.t > self.timeout_s):
                self._reject("jump", t)
                return
            self.rejected["reanchored"] = self.rejected.get("reanchored", 0) + 1
        self._fix, self._candidate = fix, None
        self.alt_rel_m = msg.relative_alt / 1000.0
        self.climb_mps = -msg.vz / 100.0

    def _consistent(self, a: _Fix, b: _Fix) -> bool:
        """``b`` is no farther from ``a`` than the faster of the two could fly, plus a margin."""
        dt = abs(b.t - a.t)
        reach = max(math.hypot(a.vx, a.vy), math.hypot(b.vx, b.vy)) * dt + JUMP_MARGIN_M
        return math.hypot(b.x - a.x, b.y - a.y) <= reach

    def implausible(self, t: float) -> bool:
        """The gates have been refusing fixes while no accepted one is fresh."""
        return t - self.reject_t <= self.timeout_s and self.position_age(t) > self.timeout_s

    def yaw(self, t: float) -> float | None:
        """ENU yaw of the body at ``t`` from a fresh ATTITUDE (rate-extrapolated), else None."""
        if self._yaw is None or not -self.timeout_s <= t - self._yaw[0] <= self.timeout_s:
            return None
        t0, yaw, rate = self._yaw
        return float(wrap_angle(yaw + rate * max(t - t0, 0.0)))

    def position_age(self, t: float) -> float:
        return math.inf if self._fix is None else t - self._fix.t

    def ego(self, t: float) -> EgoBatch | None:
        """Own ship at ``t`` (batch 1), or None if unknown or older than the timeout."""
        fix = self._fix
        if fix is None or t - fix.t > self.timeout_s:
            return None
        dt = max(t - fix.t, 0.0)
        speed = math.hypot(fix.vx, fix.vy)
        if speed >= MIN_COURSE_SPEED:
            heading = math.atan2(fix.vy, fix.vx)
        elif (yaw := self.yaw(t)) is not None:
            heading = yaw
        elif fix.hdg_cdeg != 65535:  # UINT16_MAX = unknown
            heading = cdeg_to_enu_rad(fix.hdg_cdeg)
        else:
            heading = 0.0
        pos = np.array([[fix.x + fix.vx * dt, fix.y + fix.vy * dt]])
        return EgoBatch(pos=pos, heading=np.array([heading]), speed=np.array([speed]))
