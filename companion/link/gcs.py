"""What a ground station sees of the companion: STATUSTEXT, OBSTACLE_DISTANCE, ADSB_VEHICLE.

WHY: an integrator on MAVProxy or QGroundControl must see what the companion is doing
(docs/companion.md "Seen from the ground"). Everything here is pure: the core hands in
plain numbers (tracks as arrays, the layout, the failsafe reasons, counters) and gets
MAVLink messages back, at bounded rates, with every field finite and in range.

- ``TextQueue``: STATUSTEXT, at most ``gcs.statustext_per_s`` on average (a token bucket
  of ``gcs.statustext_burst``), each ≤ 50 characters (MAVLink 2 chunking never needed), an
  identical text already waiting coalesced. When the queue is full the least severe
  waiting text goes (a more severe one is never pushed out by a less severe one); every
  drop is counted and reported by a NOTICE once the queue has drained.
- ``Events``: turns the core's state into texts by difference (a reason that appears or
  clears, a counter that moved), so the core is wired at one place.
- ``obstacle_distance``: 72 sectors of 5° in MAV_FRAME_BODY_FRD, sector j centred on
  j·5° clockwise from the nose (angle_offset 0), as ArduPilot's
  libraries/AP_Proximity/AP_Proximity_MAV.cpp reads it (``mid_angle = j·increment +
  angle_offset``, a value of 0, UINT16_MAX, < min_distance or > max_distance ignored):
  outside every sensor's field of view UINT16_MAX (unknown), inside with no track
  max_distance + 1 (no obstacle), else the nearest confirmed track's surface distance.
- ``adsb_vehicle``: one confirmed track as a synthetic ADS-B target (ICAO 0xF00000 + id,
  in the unallocated block above every state's allocation, callsign ``OBS<id>``), which
  MAVProxy's adsb module and QGroundControl's ADSBVehicleManager draw on their maps.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import GcsConfig
from companion.geometry import wrap_angle
from companion.link.frames import LocalFrame, deg_to_deg_e7, enu_rad_to_ned_deg

TEXT_MAX = 50  # STATUSTEXT.text is char[50]: longer needs MAVLink 2 chunks (id/chunk_seq)
PREFIX = "CA: "  # collision avoidance: tells the companion's texts from the autopilot's
QUEUE_MAX = 16
FAR_M = 1e7  # coordinates beyond this are not a track (and would overflow the cm maths)
STARTUP_GRACE_S = 10.0  # start-up failsafe reasons are posted once they last this long
SECTORS = 72
SECTOR_DEG = 5.0
UNKNOWN = 0xFFFF  # UINT16_MAX: "unknown / not used" (OBSTACLE_DISTANCE.distances)
MAX_CM = 0xFFFF - 2  # max_distance + 1 must stay below UINT16_MAX
ICAO_BASE = 0xF00000  # synthetic: no state is allocated addresses in 0xF00000-0xFFFFFF
ICAO_SPAN = 0x0FFFFF
ADSB_FLAGS = (mav.ADSB_FLAGS_VALID_COORDS | mav.ADSB_FLAGS_VALID_HEADING
              | mav.ADSB_FLAGS_VALID_VELOCITY | mav.ADSB_FLAGS_VALID_CALLSIGN)

INFO, NOTICE = mav.MAV_SEVERITY_INFO, mav.MAV_SEVERITY_NOTICE
WARNING, CRITICAL = mav.MAV_SEVERITY_WARNING, mav.MAV_SEVERITY_CRITICAL


def clip_text(text: str) -> str:
    """``PREFIX`` + text, ASCII, at most ``TEXT_MAX`` characters."""
    s = (PREFIX + text).encode("ascii", "replace").decode("ascii")
    return s[:TEXT_MAX]


@dataclass
class TextQueue:
    """Rate-limited STATUSTEXT with coalescing and counted drops (module docstring)."""

    per_s: float
    burst: int
    sent: int = 0
    coalesced: int = 0
    dropped: int = 0
    _pending: deque[tuple[int, str]] = field(default_factory=deque)
    _tokens: float = 0.0
    _t: float | None = None
    _unreported: int = 0
    # every text posted, before rate limit and coalescing (the decision log, companion/logs)
    listener: Callable[[int, str], None] | None = None

    def post(self, severity: int, text: str) -> None:
        if self.listener is not None:
            self.listener(severity, text)
        item = (severity, clip_text(text))
        if item in self._pending:
            self.coalesced += 1
            return
        if len(self._pending) >= QUEUE_MAX:
            worst = max(range(len(self._pending)), key=lambda i: (self._pending[i][0], i))
            if self._pending[worst][0] <= severity:  # the new one is no more severe
                self._drop()
                return
            del self._pending[worst]
            self._drop()
        self._pending.append(item)

    def _drop(self) -> None:
        self.dropped += 1
        self._unreported += 1

    def due(self, t: float) -> list[mav.MAVLink_statustext_message]:
        """The texts that may go at ``t``, oldest first."""
        if self._t is None:
            self._tokens = float(self.burst)
        else:
            gained = max(t - self._t, 0.0) * self.per_s  # a clock step back removes none
            self._tokens = min(float(self.burst), self._tokens + gained)
        self._t = t
        if not self._pending and self._unreported:
            self._pending.append((NOTICE, clip_text(f"{self._unreported} texts dropped")))
            self._unreported = 0
        out = []
        while self._pending and self._tokens >= 1.0:
            severity, text = self._pending.popleft()
            self._tokens -= 1.0
            self.sent += 1
            out.append(mav.MAVLink_statustext_message(severity, text.encode("ascii")))
        return out

    @property
    def waiting(self) -> int:
        return len(self._pending)


@dataclass(frozen=True)
class Threat:
    """The driving track at an engagement: range (m), true bearing (rad ENU), t_cpa (s)."""

    track_id: int
    range_m: float
    bearing: float
    t_cpa: float


def _fmt(value: float, spec: str) -> str:
    return format(value, spec) if math.isfinite(value) else "?"


def engage_text(threat: Threat | None) -> str:
    """``engage trk 3 45m brg 012 tcpa 3.2s``: bearing true, degrees clockwise from north."""
    if threat is None:
        return "engage"
    brg = (round(enu_rad_to_ned_deg(threat.bearing)) % 360 if math.isfinite(threat.bearing)
           else math.nan)
    return (f"engage trk {threat.track_id} {_fmt(threat.range_m, '.0f')}m "
            f"brg {_fmt(brg, '03.0f')} tcpa {_fmt(threat.t_cpa, '.1f')}s")


@dataclass
class Events:
    """Texts from differences of the core's state between two steps (module docstring).

    Until the companion is first ready, a failsafe reason is posted only once it has
    lasted ``STARTUP_GRACE_S``: the link, HOME and the mission download take a few
    seconds at every start, and a WARNING for each would teach the pilot to ignore them.
    A reason never posted is never "cleared".
    """

    started: bool = False
    _since: dict[str, float] = field(default_factory=dict)  # reason -> first seen
    _posted: set[str] = field(default_factory=set)
    _ever_ready: bool = False
    _reasons: tuple[str, ...] = ()
    _suspect: tuple[str, ...] = ()
    _counts: dict[str, int] = field(default_factory=dict)
    _refused: dict[str, int] = field(default_factory=dict)
    _healthy: bool = False

    def observe(self, queue: TextQueue, t: float, *, sensors: int, reasons: Sequence[str],
                suspect: Sequence[str], counts: Mapping[str, int],
                refused: Mapping[str, int], threat: Threat | None) -> None:
        if not self.started:
            self.started = True
            queue.post(INFO, f"companion started, {sensors} sensors")
        before = self._counts
        moved = {k: v - before.get(k, 0) for k, v in counts.items() if v != before.get(k, 0)}
        if moved.get("failsafe_hand_backs"):
            queue.post(CRITICAL, f"failsafe hand-back: {reasons[0] if reasons else '?'}")
        for r in reasons:
            first = self._since.setdefault(r, t)
            if r not in self._posted and (self._ever_ready or t - first >= STARTUP_GRACE_S):
                self._posted.add(r)
                queue.post(WARNING, r)
        for r in self._reasons:
            if r not in reasons:
                self._since.pop(r, None)
                if r in self._posted:
                    self._posted.discard(r)
                    queue.post(NOTICE, f"cleared: {r}")
        for s in suspect:
            if s not in self._suspect:
                queue.post(NOTICE, f"sensor {s} suspect")
        healthy = not reasons
        if healthy and not self._healthy:
            self._ever_ready = True
            queue.post(INFO, "ready: monitoring")
        if moved.get("engagements"):
            queue.post(WARNING, engage_text(threat))
        if moved.get("hand_backs", 0) > moved.get("failsafe_hand_backs", 0):
            queue.post(NOTICE, "hand-back to AUTO")
        if moved.get("overridden"):
            queue.post(NOTICE, "pilot mode: encounter declined")
        if moved.get("engage_give_ups"):
            queue.post(WARNING, "GUIDED not confirmed: gave up")
        if moved.get("ack_timeouts"):
            queue.post(WARNING, "command not acknowledged")
        for key, n in refused.items():
            if n != self._refused.get(key, 0):
                queue.post(WARNING, "refused " + key.replace("MAV_CMD_", "")
                           .replace("MAV_RESULT_", ""))
        self._reasons, self._suspect = tuple(reasons), tuple(suspect)
        self._counts, self._refused = dict(counts), dict(refused)
        self._healthy = healthy


# ------------------------------------------------------------------------ OBSTACLE_DISTANCE

@dataclass(frozen=True)
class Fov:
    """One sensor's horizontal coverage: boresight (rad CCW from the nose), FOV, range."""

    mount_yaw: float
    fov: float
    range_m: float


def coverage(fovs: Sequence[Fov]) -> np.ndarray:
    """(72,) bool: sector j (centred j·5° clockwise from the nose) overlaps some sensor's FOV."""
    centre = -np.radians(np.arange(SECTORS) * SECTOR_DEG)  # CCW from the nose
    half = math.radians(SECTOR_DEG) / 2.0
    out = np.zeros(SECTORS, dtype=bool)
    for f in fovs:
        off = np.abs(wrap_angle(centre - f.mount_yaw))
        out |= off <= half + f.fov / 2.0
    return out


def sector_of(rel_ccw: np.ndarray) -> np.ndarray:
    """Sector index of a bearing relative to the nose (rad, CCW positive)."""
    cw_deg = np.degrees(-wrap_angle(np.asarray(rel_ccw, dtype=float))) % 360.0
    return np.rint(cw_deg / SECTOR_DEG).astype(np.int64) % SECTORS


def obstacle_distance(t: float, fovs: Sequence[Fov], sensor_type: int, pos: np.ndarray,
                      yaw: float, centres: np.ndarray, radii: np.ndarray
                      ) -> mav.MAVLink_obstacle_distance_message:
    """OBSTACLE_DISTANCE of tracks (centres (N, 2) m, radii (N,) m) seen from ``pos``, ``yaw``.

    A track's distance is its surface distance ‖Δp‖ − r, at least min_distance (1 cm: a
    0 is ignored by ArduPilot) and at most max_distance; a track farther than the sensors
    reach shows as "no obstacle" there. Tracks outside the coverage are reported too (the
    tracker still knows them); their sector then stops being "unknown".
    """
    max_cm = int(min(max((f.range_m for f in fovs), default=0.0) * 100.0, MAX_CM))
    max_cm = max(max_cm, 2)
    dist = np.where(coverage(fovs), max_cm + 1, UNKNOWN).astype(np.int64)
    centres = np.asarray(centres, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    far = FAR_M + np.abs(np.asarray(pos, dtype=float)).max(initial=0.0)
    ok = (np.abs(centres) < far).all(axis=1) & (np.abs(radii) < FAR_M)  # False for NaN
    if ok.any() and abs(yaw) < FAR_M and (np.abs(pos) < FAR_M).all():
        d = centres[ok] - np.asarray(pos, dtype=float)
        surface = np.hypot(d[:, 0], d[:, 1]) - np.maximum(radii[ok], 0.0)
        cm = np.clip(np.rint(surface * 100.0), 1, max_cm).astype(np.int64)
        near = surface * 100.0 <= max_cm
        sector = sector_of(np.arctan2(d[:, 1], d[:, 0]) - yaw)
        for j, c in zip(sector[near], cm[near], strict=True):
            if dist[j] >= max_cm + 1 or c < dist[j]:
                dist[j] = c
    usec = int(min(t, 1.8e13) * 1e6) if math.isfinite(t) and t > 0 else 0  # < 2**64 µs
    return mav.MAVLink_obstacle_distance_message(
        usec, sensor_type, [int(v) for v in dist], int(SECTOR_DEG), 1, max_cm,
        SECTOR_DEG, 0.0, mav.MAV_FRAME_BODY_FRD)


# ------------------------------------------------------------------------ ADSB_VEHICLE

def icao_of(track_id: int) -> int:
    return ICAO_BASE + (int(track_id) % ICAO_SPAN)


def callsign_of(track_id: int) -> str:
    return f"OBS{int(track_id) % 100000}"


def adsb_vehicle(frame: LocalFrame, track_id: int, centre: Sequence[float],
                 velocity: Sequence[float], age_s: float
                 ) -> mav.MAVLink_adsb_vehicle_message | None:
    """ADSB_VEHICLE of one track (ENU centre and velocity, m and m/s); None if not finite
    or not on the globe.

    No altitude: the tracks are 2-D, so ADSB_FLAGS_VALID_ALTITUDE stays clear (QGC then
    shows the target without a height; MAVProxy without the altitude label).
    """
    x, y = float(centre[0]), float(centre[1])
    vx, vy = float(velocity[0]), float(velocity[1])
    if not all(math.isfinite(v) for v in (x, y, vx, vy)):
        return None
    lat, lon = frame.to_latlon(x, y)
    if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
        return None  # far off the plane (no track is): would not pack as degE7
    speed_cm = round(min(math.hypot(vx, vy) * 100.0, 0xFFFF))  # inf for huge: clipped first
    heading = round(enu_rad_to_ned_deg(math.atan2(vy, vx)) * 100.0) % 36000 if speed_cm else 0
    tslc = int(min(max(age_s, 0.0), 255.0)) if math.isfinite(age_s) else 255
    return mav.MAVLink_adsb_vehicle_message(
        icao_of(track_id), deg_to_deg_e7(lat), deg_to_deg_e7(lon),
        mav.ADSB_ALTITUDE_TYPE_GEOMETRIC, 0, heading, speed_cm, 0,
        callsign_of(track_id).encode("ascii"), mav.ADSB_EMITTER_TYPE_POINT_OBSTACLE, tslc,
        ADSB_FLAGS, 0)


@dataclass
class Every:
    """A period gate: ``due(t)`` True at most once per ``1/hz`` (never when hz is 0)."""

    hz: float
    _next: float = -math.inf

    def due(self, t: float) -> bool:
        if self.hz <= 0.0 or t < self._next - 1e-9:
            return False
        period = 1.0 / self.hz
        # on the schedule (no drift from the step grid), but never a burst after a gap
        self._next = self._next + period if t - self._next < period else t + period
        return True


# ------------------------------------------------------------------------ the whole view

@dataclass(frozen=True)
class Picture:
    """What the core knows at a step, as plain values (the one input of ``Ground.step``)."""

    reasons: Sequence[str]
    suspect: Sequence[str]
    counts: Mapping[str, int]
    refused: Mapping[str, int]
    threat: Threat | None = None
    frame: LocalFrame | None = None
    pos: np.ndarray | None = None  # (2,) m, the aircraft
    yaw: float = math.nan  # rad ENU, the body's yaw (sensor boresights follow it)
    track_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    radii: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ages: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _sensor_type(kinds: Sequence[str]) -> int:
    types = {"laser": mav.MAV_DISTANCE_SENSOR_LASER, "lidar": mav.MAV_DISTANCE_SENSOR_LASER,
             "radar": mav.MAV_DISTANCE_SENSOR_RADAR}
    found = {types.get(k, mav.MAV_DISTANCE_SENSOR_UNKNOWN) for k in kinds}
    return found.pop() if len(found) == 1 else mav.MAV_DISTANCE_SENSOR_UNKNOWN


class Ground:
    """The companion's ground-station output: texts, sectors, ADS-B targets, rate-bounded."""

    def __init__(self, gcs: GcsConfig, fovs: Sequence[Fov], kinds: Sequence[str]) -> None:
        self.enabled_text = gcs.statustext
        self.texts = TextQueue(gcs.statustext_per_s, gcs.statustext_burst)
        self.events = Events()
        self.fovs = tuple(fovs)
        self.sensor_type = _sensor_type(kinds)
        self.obstacle_gate = Every(gcs.obstacle_distance_hz)
        self.adsb_gate = Every(gcs.adsb_hz)
        self.sent = {"STATUSTEXT": 0, "OBSTACLE_DISTANCE": 0, "ADSB_VEHICLE": 0}

    def step(self, t: float, p: Picture) -> list[mav.MAVLink_message]:
        out: list[mav.MAVLink_message] = []
        if self.enabled_text:
            self.events.observe(self.texts, t, sensors=len(self.fovs), reasons=p.reasons,
                                suspect=p.suspect, counts=p.counts, refused=p.refused,
                                threat=p.threat)
            out += self.texts.due(t)
        posed = p.pos is not None and math.isfinite(p.yaw)
        if posed and self.obstacle_gate.due(t):
            assert p.pos is not None
            out.append(obstacle_distance(t, self.fovs, self.sensor_type, p.pos, p.yaw,
                                         p.centres, p.radii))
        if p.frame is not None and len(p.track_ids) and self.adsb_gate.due(t):
            for i, tid in enumerate(p.track_ids):
                m = adsb_vehicle(p.frame, int(tid), p.centres[i], p.velocities[i],
                                 float(p.ages[i]))
                if m is not None:
                    out.append(m)
        for m in out:
            self.sent[m.get_type()] += 1
        return out

    def health(self) -> dict[str, int]:
        q = self.texts
        return {**{f"gcs_{k.lower()}": v for k, v in self.sent.items()},
                "gcs_text_coalesced": q.coalesced, "gcs_text_dropped": q.dropped,
                "gcs_text_waiting": q.waiting}
