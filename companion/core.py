"""``CompanionCore``: one guidance step of the aircraft app, with no sockets and no clock.

Messages from the autopilot and measurements from the drivers go in (``on_message``,
``on_measurement``, each with the time it arrived); ``step(t)`` runs
``fusion_step`` + ``guidance_step`` (the same core the simulators run) and returns the
MAVLink messages to send. The asyncio app (``companion/app.py``) only moves bytes and
calls these at ``guidance_rate_hz``; tests drive the same object on a simulated clock.

The supervisor (what is sent when, docs/companion.md "Mode changes"). Every wait has a
timeout; the autopilot's mode is believed when two consecutive HEARTBEATs agree (one
HEARTBEAT only pauses steering or a retry: a single spoofed one neither ends an
engagement nor makes the companion fight).

``MONITOR`` the autopilot flies its mission; the core tracks and assesses threats and
keeps its waypoint index on the autopilot's MISSION_CURRENT. A repulsive field acting
(``Guidance.engaged``) while the autopilot is in AUTO, the companion healthy and the
encounter not declined by the pilot sends DO_SET_MODE GUIDED -> ``ENGAGING``. Any other
mode is the pilot's choice: never touched.

``ENGAGING`` waits ``ack_timeout_s`` for the COMMAND_ACK; a lost or refused one is retried
up to ``MODE_ATTEMPTS`` requests in all. ACCEPTED, or GUIDED confirmed by the HEARTBEATs
after our request (the ACK was lost, or a refusal was spoofed) -> ``ENGAGED``. Out of
attempts, or the threat or health gone before the switch -> DO_SET_MODE AUTO,
``HANDING_BACK`` (the request may have worked with its ACK lost: never strand the
autopilot in GUIDED). A pilot's mode (neither AUTO nor GUIDED) -> ``MONITOR``, encounter
declined.

``ENGAGED`` steers (commands.py) every step. After ``hand_back_s`` without a repulsive
field, or at once on a failsafe, DO_SET_MODE AUTO (after DO_SET_MISSION_CURRENT if the
guidance has moved past the autopilot's current item) -> ``HANDING_BACK``. If the
autopilot is confirmed in any other mode (pilot, GCS, its own failsafe; AUTO included)
the core stops steering and goes back to ``MONITOR``, and that encounter is declined: no
re-engagement until the guidance has had no repulsive field for ``hand_back_s``.

``HANDING_BACK`` re-sends AUTO every ``ack_timeout_s`` until it is ACCEPTED or the
HEARTBEATs confirm AUTO (or a pilot's mode) after the request -> ``MONITOR``. A COMMAND_ACK
does not say which mode it accepted: GUIDED confirmed within ``HANDBACK_VERIFY_S`` of an
accepted hand-back means the AUTO did not happen, and it is sent again.

Failsafes: no ego state for more than ``ego_timeout_s`` (no origin, no fresh plausible
GLOBAL_POSITION_INT), or every configured sensor lost (silent for more than
``sensor_timeout_s``, or excluded by the plausibility monitor: stuck, noise burst,
out-of-spec rate, companion/plausibility.py): never engage, and hand back to AUTO if
engaged. Some sensors lost while others still report is *degraded*, not a failsafe: the
lost ones are kept out of fusion and avoidance goes on with the rest. Reasons are listed
in ``health()`` (``failsafe``, ``degraded``). The monitor sits between the sensor inbox and
fusion, in ``step``: an excluded sensor's looks never reach the tracker, and the tracks only it has
seen are dropped; while a sensor is *suspect* (a fault not yet proven) no engagement
starts (``engagements_held``).

The companion's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 1 Hz)
comes from here, not from a timer thread, so its ``system_status`` tells the truth about
the companion's health (docs/companion.md "What is sent").
"""

from __future__ import annotations

import enum
import math
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.avoid.cpa import threats, track_radius
from companion.avoid.guidance import AvoidState, guidance_step, init_avoid_state
from companion.avoid.path import PathBatch
from companion.batch import EgoBatch, Guidance
from companion.config import Config, ConfigError
from companion.fusion.pipeline import fusion_step, init_tracker
from companion.link.commands import (
    SET_MODE,
    AckBook,
    Guard,
    HeadingLoop,
    HeadingSteering,
    OffboardSteering,
    Target,
    make_steering,
    set_mission_current_message,
)
from companion.link.ego import EgoTracker, MissionPath, mission_path
from companion.link.flavour import FLAVOURS
from companion.link.gcs import Fov, Ground, Picture, Threat
from companion.link.mission import MissionDownload, mission_item_key
from companion.measurement import Return, Scan
from companion.plausibility import PlausibilityMonitor
from companion.sensor_inbox import SensorInbox

HEARTBEAT_PERIOD_S = 1.0
HOME_REQUEST_PERIOD_S = 2.0
MODE_GRACE_S = 0.5  # a HEARTBEAT this soon after our accepted mode change may predate it
LINK_TIMEOUT_S = 3.0
HANDBACK_VERIFY_S = 5.0  # GUIDED confirmed this soon after an accepted AUTO: AUTO again
MODE_ATTEMPTS = 3  # DO_SET_MODE GUIDED requests per encounter before giving up
MISSION_RECHECK_S = 30.0  # [PROP] re-download this often in MONITOR: a same-count upload
GROUND_SPEED_FACTOR = 3.0  # [PROP] plausible ground speed: this × airframe.speed_mps
PARAM_RETRY_S = 2.0  # a PARAM_REQUEST_READ unanswered this long is re-sent ...
PARAM_TRIES = 3  # ... this many times in all, then ArduPlane's defaults are assumed
ACCEPTED_TYPES = frozenset({mav.MAV_TYPE_FIXED_WING})


class Phase(enum.Enum):
    MONITOR = "monitor"
    ENGAGING = "engaging"
    ENGAGED = "engaged"
    HANDING_BACK = "handing_back"


def check_supported(cfg: Config) -> None:
    """Fail at start, naming the key, for what the app does not implement."""
    if not cfg.sensors:
        raise ConfigError("sensors", [], "at least one sensor (the companion has nothing to "
                          "avoid with otherwise)")
    mc = cfg.mavlink
    wanted = {"ardupilot": "ardupilotmega", "px4": "px4"}[mc.flavour]
    if mc.autopilot not in (wanted, "any"):
        raise ConfigError("mavlink.autopilot", mc.autopilot,
                          f"{wanted} or any (the autopilot of flavour {mc.flavour})")
    if mc.flavour == "px4" and mc.steering != "attitude":
        raise ConfigError("mavlink.steering", mc.steering,
                          "attitude (PX4 fixed-wing OFFBOARD is steered by SET_ATTITUDE_TARGET; "
                          "see docs/companion.md 'PX4')")
    if mc.flavour == "px4" and mc.guidance_rate_hz <= 2.0:
        raise ConfigError("mavlink.guidance_rate_hz", mc.guidance_rate_hz,
                          "more than 2 Hz with px4 (the OFFBOARD setpoint stream)")


def path_batch(path: MissionPath) -> PathBatch:
    """The guidance's one-lane ``PathBatch`` of the mission's local waypoints."""
    return PathBatch(np.asarray(path.points, dtype=float)[None, :, :],
                     np.array([len(path.points)], dtype=np.int64))


class CompanionCore:
    """The companion's per-step logic; see the module docstring for the supervisor."""

    def __init__(self, cfg: Config) -> None:
        check_supported(cfg)
        self.cfg = cfg
        mc = cfg.mavlink
        self.own: Target = (mc.source_system, mc.source_component)
        self.ego = EgoTracker(mc.ego_timeout_s,
                              max_speed_mps=GROUND_SPEED_FACTOR * cfg.airframe.speed_mps)
        self.inbox = SensorInbox(cfg)
        self.plausibility = PlausibilityMonitor(cfg)
        self.fl = FLAVOURS[mc.flavour]  # what differs between ArduPlane and PX4
        self.mission = MissionDownload(total=self.fl.expected_total)
        self.guard = Guard(cfg)
        self.steering = make_steering(cfg, self._altitude)
        self.acks = AckBook()
        self.tracker = init_tracker(1, cfg, len(cfg.sensors))
        self.ground = Ground(cfg.gcs, [Fov(s.mount_yaw_rad, s.fov_rad, s.range_m)
                                       for s in cfg.sensors], [s.kind for s in cfg.sensors])
        self.sensor_range_m = max((s.range_m for s in cfg.sensors), default=0.0)
        self.target: Target | None = None
        self.path: MissionPath | None = None
        self.path_batch: PathBatch | None = None
        self.avoid: AvoidState | None = None
        self.guidance: Guidance | None = None
        self.phase = Phase.MONITOR
        self.mode: int | None = None  # confirmed by two agreeing HEARTBEATs
        self.counts = {"engagements": 0, "hand_backs": 0, "failsafe_hand_backs": 0,
                       "overridden": 0, "dropped_messages": 0, "engage_give_ups": 0,
                       "guided_by_heartbeat": 0, "relocks": 0, "link_returns": 0,
                       "hand_back_repeats": 0,
                       "param_defaults": 0, "engagements_held": 0, "tracks_dropped": 0}
        self.autopilot_params: dict[str, float] = {}  # GUIDED_P, ROLL_LIMIT_DEG / LIM_ROLL_CD
        self._param_tries = 0
        self._param_t = -math.inf
        self.ignored: dict[str, int] = {}
        self._hb_mode: int | None = None  # the latest HEARTBEAT's mode (not yet believed)
        self._mode_confirm_t = -math.inf  # when self.mode was last confirmed
        self._mode_set_t = -math.inf
        self._phase_t = -math.inf  # our first DO_SET_MODE of this ENGAGING / HANDING_BACK
        self._verify_until = -math.inf  # after an accepted hand-back: GUIDED here is not ours
        self._attempts = 0
        self._retry_t = -math.inf
        self._calm_since: float | None = None
        self._declined: int | None = None  # driving track of an encounter the pilot ended
        self._declined_calm: float | None = None
        self._last_step_t: float | None = None
        self._next_heartbeat_t = -math.inf
        self._home_request_t = -math.inf
        self._intervals_sent = False
        self._mission_done = 0
        self._mission_stale_flag = False
        self._mission_t = -math.inf
        self._mission_id: int | None = None  # MISSION_CURRENT.mission_id at the last download
        self._path_items: list[tuple[object, ...]] = []
        self._reasons: list[str] = ["no autopilot heartbeat"]
        self._degraded: list[str] = []  # sensors lost while others still see (not failsafe)
        self._held = False  # the last step held an engagement back (a suspect sensor)
        self._stream_since: float | None = None  # PX4: when the setpoint stream began

    # ------------------------------------------------------------------ inputs

    def on_message(self, msg: mav.MAVLink_message, t: float) -> list[mav.MAVLink_message]:
        """One message from the link at ``t``; returns replies due at once (mission protocol)."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            reason = self._not_the_autopilot(msg, src)
            if reason is not None:
                self._ignore(reason)
                return []
            if src != self.target and not self._lock(src, t):
                self._ignore("source")
                return []
            if t - self.ego.heartbeat_t > LINK_TIMEOUT_S and math.isfinite(self.ego.heartbeat_t):
                self.counts["link_returns"] += 1
                self._intervals_sent = False  # the autopilot may have lost them (or rebooted)
            self._on_mode(int(msg.custom_mode), t)
        elif self.target is None or src != self.target:
            self._ignore("source")
            return []
        if kind == "COMMAND_ACK":
            self._on_ack(msg, t)
            return []
        if kind == "PARAM_VALUE":
            self._on_param(msg)
        if kind == "MISSION_ACK" and self._is_upload_ack(msg):
            self._mission_stale_flag = True  # someone else uploaded a mission
        self.ego.on_message(msg, t)
        self.mission.announced = self.ego.mission_total
        return self.mission.on_message(msg, t)

    def on_measurement(self, m: Return | Scan, t: float) -> None:
        self.inbox.put(m, t)
        self.plausibility.put(m, t)

    def _altitude(self) -> tuple[float, float] | None:
        """(height above home m, climb m/s) of a fresh accepted fix, else None (PX4's
        altitude hold then sends the trim pitch rather than steer on stale numbers)."""
        e = self.ego
        if (e.alt_rel_m is None or e.climb_mps is None
                or e.position_age(self._last_step_t or 0.0) > self.cfg.mavlink.ego_timeout_s):
            return None
        return e.alt_rel_m, e.climb_mps

    def _missing_params(self) -> list[str]:
        if not self.fl.heading_params:
            return []  # PX4: no heading loop of the autopilot's to model
        p = self.autopilot_params
        missing = [] if "GUIDED_P" in p else ["GUIDED_P"]
        if "ROLL_LIMIT_DEG" not in p and "LIM_ROLL_CD" not in p:
            missing += ["ROLL_LIMIT_DEG", "LIM_ROLL_CD"]  # the second: firmware before 4.5
        return missing

    def _param_requests(self, t: float) -> list[mav.MAVLink_message]:
        """PARAM_REQUEST_READ of the heading loop's parameters, retried, then defaults."""
        assert self.target is not None
        missing = self._missing_params()
        if not missing or self._param_tries > PARAM_TRIES or t - self._param_t < PARAM_RETRY_S:
            return []
        self._param_t = t
        self._param_tries += 1
        if self._param_tries > PARAM_TRIES:
            self.counts["param_defaults"] += 1  # ArduPlane's defaults stand (HeadingLoop)
            return []
        return [mav.MAVLink_param_request_read_message(*self.target, name.encode(), -1)
                for name in missing]

    def _on_param(self, msg: mav.MAVLink_message) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name, value = name.rstrip("\x00"), float(msg.param_value)
        if name not in ("GUIDED_P", "ROLL_LIMIT_DEG", "LIM_ROLL_CD") or not (
                math.isfinite(value) and value > 0.0):
            return
        self.autopilot_params[name] = value
        p = self.autopilot_params
        roll_deg = p.get("ROLL_LIMIT_DEG", p.get("LIM_ROLL_CD", 4500.0) / 100.0)
        loop = HeadingLoop(p.get("GUIDED_P", HeadingLoop.guided_p), math.radians(roll_deg))
        if isinstance(self.steering, HeadingSteering):
            self.steering.loop = loop

    def _ignore(self, reason: str) -> None:
        self.ignored[reason] = self.ignored.get(reason, 0) + 1

    def _not_the_autopilot(self, msg: mav.MAVLink_message, src: Target) -> str | None:
        """Why a HEARTBEAT is not the configured autopilot's, or None if it is."""
        mc = self.cfg.mavlink
        if src[0] != (mc.source_system if mc.autopilot_sysid is None else mc.autopilot_sysid):
            return "sysid"
        if mc.autopilot_compid and src[1] != mc.autopilot_compid:
            return "compid"
        if msg.autopilot == mav.MAV_AUTOPILOT_INVALID or (
                mc.autopilot != "any" and msg.autopilot != self.fl.autopilot):
            return "autopilot"
        if msg.type not in ACCEPTED_TYPES:
            return "type"
        return None

    def _lock(self, src: Target, t: float) -> bool:
        """Lock on ``src``: the first match, or a new one after the locked one fell silent."""
        if self.target is not None:
            if t - self.ego.heartbeat_t <= LINK_TIMEOUT_S:
                return False
            self.counts["relocks"] += 1
        self.target = src
        self._intervals_sent = False
        self.mode = self._hb_mode = None
        return True

    def _is_upload_ack(self, msg: mav.MAVLink_message) -> bool:
        """The autopilot's MISSION_ACK ACCEPTED of a mission upload addressed to another node."""
        return (msg.type == mav.MAV_MISSION_ACCEPTED
                and getattr(msg, "mission_type", 0) == mav.MAV_MISSION_TYPE_MISSION
                and (msg.target_system, msg.target_component) != self.own)

    def _on_mode(self, mode: int, t: float) -> None:
        """A HEARTBEAT's custom_mode: believed when two in a row agree (or the first)."""
        if t - self._mode_set_t < MODE_GRACE_S:
            return
        if self.mode is None or mode == self._hb_mode:
            self.mode, self._mode_confirm_t = mode, t
        self._hb_mode = mode

    def _confirmed_since(self, mode: int, since: float) -> bool:
        return self.mode == mode and self._mode_confirm_t > since

    def _on_ack(self, msg: mav.MAVLink_message, t: float) -> None:
        ours = (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
        if ours != (0, 0) and ours != self.own:
            return  # someone else's command
        command, result = self.acks.on_ack(msg)
        if command != SET_MODE or self.phase not in (Phase.ENGAGING, Phase.HANDING_BACK):
            return
        if result == mav.MAV_RESULT_ACCEPTED:
            if self.phase is Phase.ENGAGING:
                self._engaged(t)
            else:
                self.phase, self._verify_until = Phase.MONITOR, t + HANDBACK_VERIFY_S
            self.mode = self.fl.steer if self.phase is Phase.ENGAGED else self.fl.auto
            self._mode_set_t = t
        elif result != mav.MAV_RESULT_IN_PROGRESS:
            self._retry_t = t + self.cfg.mavlink.ack_timeout_s

    def _engaged(self, t: float) -> None:
        self.phase = Phase.ENGAGED
        if not self.fl.offboard_stream:  # PX4's stream (and its altitude) began engaging
            self.steering.reset()
        self._calm_since = None

    # ------------------------------------------------------------------ the step

    def step(self, t: float) -> list[mav.MAVLink_message]:
        """Everything due at ``t``: heartbeat, link set-up, fusion + guidance, commands,
        then what the ground station is shown (companion/link/gcs.py)."""
        out = self._step(t)
        return out + self.ground.step(t, self._picture(t))

    def _step(self, t: float) -> list[mav.MAVLink_message]:
        out: list[mav.MAVLink_message] = []
        if t >= self._next_heartbeat_t:
            self._next_heartbeat_t = t + HEARTBEAT_PERIOD_S
            out.append(self._heartbeat())
        dt = self._dt(t)
        self.plausibility.update(t, self.ego.ego(t), self.ego.yaw(t))
        if self.target is None:
            return out
        out += self._link_setup(t)
        ego = self.ego.ego(t)
        self._update_path()
        self.guidance = None
        if ego is not None and self.path is not None and self.avoid is not None:
            assert self.path_batch is not None
            self.tracker, dropped = self.plausibility.drop_tracks(self.tracker)
            self.counts["tracks_dropped"] += dropped
            self.tracker = fusion_step(self.tracker,
                                       self.plausibility.filter(self.inbox.frames()),
                                       self._sensor_ego(ego, t), t, self.cfg)
            avoid = self.avoid
            if self.phase is Phase.MONITOR and self.ego.mission_seq is not None:
                avoid = replace(avoid, waypoint=np.array(
                    [self.path.index_of_seq(self.ego.mission_seq)], dtype=np.int64))
            self.guidance, self.avoid = guidance_step(
                avoid, ego, self.tracker.tracks, self.path_batch, dt, self.cfg,
                self.sensor_range_m)
        self._reasons = self._failsafe_reasons(t, ego)
        out += self._supervise(t, ego)
        return out

    def _dt(self, t: float) -> float:
        nominal = 1.0 / self.cfg.mavlink.guidance_rate_hz
        last, self._last_step_t = self._last_step_t, t
        if last is None:
            return nominal
        return min(max(t - last, 1e-3), 5.0 * nominal)

    def _sensor_ego(self, ego: EgoBatch, t: float) -> EgoBatch:
        """The ego whose heading turns sensor bearings into the world: the body's yaw.

        The sensors are fixed to the airframe, so in a crosswind their boresight follows
        the yaw, not the course over ground (the crab angle apart). Falls back to the
        course when no fresh ATTITUDE has come.
        """
        yaw = self.ego.yaw(t)
        return ego if yaw is None else replace(ego, heading=np.array([yaw]))

    def _link_setup(self, t: float) -> list[mav.MAVLink_message]:
        """Stream rates (again after a reboot or a link return), HOME, the mission download."""
        assert self.target is not None
        out: list[mav.MAVLink_message] = []
        if self.ego.rebooted:
            self.ego.rebooted = False
            self._intervals_sent = False
            self._home_request_t = -math.inf
            self._mission_stale_flag = True
            out.append(self._request_home())
        if not self._intervals_sent:
            self._intervals_sent = True
            interval_us = 1e6 / self.cfg.mavlink.guidance_rate_hz
            for msgid in (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_ATTITUDE):
                out.append(mav.MAVLink_command_long_message(
                    *self.target, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid, interval_us,
                    0, 0, 0, 0, 0))
        out += self._param_requests(t)
        if self.ego.frame is None and t - self._home_request_t >= HOME_REQUEST_PERIOD_S:
            self._home_request_t = t
            out.append(self._request_home())
        if not self.mission.active and self._mission_stale(t):
            self._mission_stale_flag = False
            self._mission_t, self._mission_id = t, self.ego.mission_id
            out += self.mission.start(self.target, t)
        out += self.mission.poll(t)
        return out

    def _request_home(self) -> mav.MAVLink_message:
        assert self.target is not None
        return mav.MAVLink_command_long_message(
            *self.target, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_HOME_POSITION,
            0, 0, 0, 0, 0, 0)

    def _mission_stale(self, t: float) -> bool:
        """True when the held mission may not be the autopilot's (docs/companion.md).

        No mission held; an announced item count that differs (MISSION_CURRENT.total
        counts the mission *without* home: ArduPilot's ``GCS_MAVLINK::send_mission_current``
        sends ``num_commands() - 1``, while the download's MISSION_COUNT includes home);
        another mission id (MISSION_CURRENT.mission_id, newer definitions); an upload
        announced by the autopilot's MISSION_ACK to another node, or a reboot;
        or, in MONITOR, ``MISSION_RECHECK_S`` since the last download (an upload that
        keeps the count is announced by nothing the companion is sure to see).
        """
        if (self.mission.items is None or self._mission_stale_flag
                or self.ego.mission_id != self._mission_id):
            return True
        total = self.ego.mission_total
        if total is not None and total != self.fl.expected_total(len(self.mission.items)):
            return True
        return self.phase is Phase.MONITOR and t - self._mission_t >= MISSION_RECHECK_S

    def _update_path(self) -> None:
        """(Re)build the path after a completed download, once the origin is known.

        A download whose items equal the ones held changes nothing: the avoidance state
        (waypoint index, frozen swirl sides) of an encounter in progress is kept.
        """
        if (self.mission.completed == self._mission_done or self.ego.frame is None
                or self.mission.items is None):
            return
        self._mission_done = self.mission.completed
        items = [mission_item_key(m) for m in self.mission.items]
        if self.path is not None and items == self._path_items:
            return
        self._path_items = items
        self.path = mission_path(self.mission.items, self.ego.frame, self.fl.first_seq)
        self.path_batch = None if self.path is None else path_batch(self.path)
        self.avoid = (None if self.path_batch is None
                      else init_avoid_state(self.path_batch, self.cfg))

    def _failsafe_reasons(self, t: float, ego: EgoBatch | None) -> list[str]:
        reasons = []
        if t - self.ego.heartbeat_t > LINK_TIMEOUT_S:
            reasons.append("no autopilot heartbeat")
        if ego is None:
            if self.ego.frame is None:
                reasons.append("no home position")
            else:
                reasons.append("ego implausible" if self.ego.implausible(t) else "no ego state")
        if self.path is None:
            reasons.append("no mission path")
        limit = self.cfg.mavlink.sensor_timeout_s
        lost: dict[str, list[str]] = {}
        for sid, age in self.inbox.ages(t).items():
            if age > limit:
                lost.setdefault(sid, []).append(f"sensor {sid} stale")
        for sid, faults in self.plausibility.excluded().items():
            lost.setdefault(sid, []).append(f"sensor {sid} {'+'.join(faults)}")
        # Degraded, not failsafe, while some sensor is still healthy: avoidance goes on
        # with the sensors left (an excluded sensor's looks and its own tracks are already
        # kept out of fusion). Handing back to AUTO while a healthy radar tracks the threat
        # flew into it (sitl faults: sensor_stuck_engaged). All sensors lost: blind.
        flat = [r for rs in lost.values() for r in rs]
        if lost and len(lost) == len(self.cfg.sensors):
            reasons += flat
            self._degraded = []
        else:
            self._degraded = flat
        return reasons

    # ------------------------------------------------------------------ the supervisor

    def _supervise(self, t: float, ego: EgoBatch | None) -> list[mav.MAVLink_message]:
        out = self._supervise_phase(t, ego)
        if self.fl.offboard_stream:
            return self._offboard_stream(t, ego, not self._reasons, out)
        return out

    def _supervise_phase(self, t: float, ego: EgoBatch | None) -> list[mav.MAVLink_message]:
        healthy = not self._reasons
        threat = self.guidance is not None and bool(self.guidance.engaged[0])
        self._update_declined(t, threat)
        if self.phase is Phase.MONITOR:
            if t < self._verify_until and self._confirmed_since(self.fl.steer, self._mode_set_t):
                self.counts["hand_back_repeats"] += 1  # the ACK was not for our AUTO
                return self._hand_back(t, count=False)
            wanted = (threat and healthy and self.mode == self.fl.auto and t >= self._retry_t
                      and self._declined is None)
            held = wanted and bool(self.plausibility.suspect())
            if held and not self._held:
                self.counts["engagements_held"] += 1  # once per hold, not per step
            self._held = held
            if held:
                return []
            if wanted:
                self.phase, self._attempts, self._phase_t = Phase.ENGAGING, 0, t
                self.counts["engagements"] += 1
                if not self.fl.offboard_stream:
                    return self._request(self.fl.steer, t)
                # PX4 refuses OFFBOARD until setpoints stream: the request waits for them
                since = t if self._stream_since is None else self._stream_since
                self._retry_t = since + self.cfg.mavlink.offboard_prestream_s
            else:
                return []
        if self.phase is Phase.ENGAGING:
            return self._engaging(t, threat and healthy)
        if self.phase is Phase.HANDING_BACK:
            return self._handing_back(t)
        return self._engaged_step(t, ego, threat, healthy)

    def _offboard_stream(self, t: float, ego: EgoBatch | None, healthy: bool,
                         out: list[mav.MAVLink_message]) -> list[mav.MAVLink_message]:
        """PX4: add this step's OFFBOARD setpoint to ``out`` while a stream is wanted.

        Wanted from the first confirmed track in AUTO (so the stream has run for
        ``offboard_prestream_s`` by the time an encounter engages, and the OFFBOARD
        request is not held back; PX4 ignores the setpoints outside OFFBOARD,
        mavlink_receiver.cpp) until AUTO is confirmed again after an engagement.
        """
        tr = self.tracker.tracks
        wanted = self.phase is not Phase.MONITOR or (
            healthy and self.mode == self.fl.auto and self._declined is None
            and bool((tr.active & tr.confirmed)[0].any()))
        if not wanted:
            self._stream_since = None
            return out
        if self._stream_since is None:
            self._stream_since = t
            self.steering.reset()  # the altitude to hold is the one the stream starts at
        if any(m.get_type() == "SET_ATTITUDE_TARGET" for m in out):
            return out
        return self._stream(t, ego) + out

    def _stream(self, t: float, ego: EgoBatch | None) -> list[mav.MAVLink_message]:
        """PX4: this step's OFFBOARD setpoint (docs/companion.md "PX4").

        One goes out every step of a stream: before the request (PX4 refuses OFFBOARD
        without a fresh one, offboardCheck.cpp), while steering, and while handing back (a
        lost AUTO request must not leave the aircraft in OFFBOARD without setpoints: after
        COM_OF_LOSS_T PX4 would fly its COM_OBL_RC_ACT failsafe instead of the mission).
        The guidance's setpoint while a threat is assessed, else wings level.
        """
        steering = self.steering
        assert isinstance(steering, OffboardSteering) and self.target is not None
        if (self.phase in (Phase.ENGAGING, Phase.ENGAGED) and self.guidance is not None
                and ego is not None):
            sp = self.guard.setpoint(self.guidance, ego)
            if sp is not None:
                return steering.step(self.target, sp, t)
        return steering.level(self.target, t, None if ego is None else float(ego.heading[0]))

    def _update_declined(self, t: float, threat: bool) -> None:
        """An encounter the pilot ended stays declined until ``hand_back_s`` without threat."""
        if self._declined is None:
            return
        if threat:
            self._declined_calm = None
        elif self._declined_calm is None:
            self._declined_calm = t
        elif t - self._declined_calm >= self.cfg.mavlink.hand_back_s - 1e-9:
            self._declined = self._declined_calm = None

    def _decline(self, t: float) -> None:
        g = self.guidance
        self._declined = -1 if g is None else int(g.track_id[0])
        self._declined_calm = None
        self.phase = Phase.MONITOR

    def _pilot_mode(self, since: float) -> bool:
        """A mode neither AUTO nor the steering mode confirmed after ``since``: the pilot's."""
        return (self.mode is not None and self.mode not in (self.fl.auto, self.fl.steer)
                and self._mode_confirm_t > since)

    def _engaging(self, t: float, wanted: bool) -> list[mav.MAVLink_message]:
        if self._confirmed_since(self.fl.steer, self._phase_t):
            self.counts["guided_by_heartbeat"] += 1  # the ACK was lost (or spoofed away)
            self._engaged(t)
            return []
        if self._pilot_mode(self._phase_t):
            self.counts["overridden"] += 1
            self._decline(t)
            return []
        timeout = self.cfg.mavlink.ack_timeout_s
        overdue = self.acks.overdue(SET_MODE, t, timeout)
        if not wanted:
            if self.acks.waiting(SET_MODE):
                return []  # the GUIDED answer first: it must not pass for AUTO's ACK
            return self._hand_back(t, count=False)
        refused = not self.acks.waiting(SET_MODE) and t >= self._retry_t
        if not (overdue or refused):
            return []
        if self._hb_mode not in (None, self.fl.auto, self.fl.steer):
            return []  # one HEARTBEAT says a pilot's mode: wait for the next before retrying
        if self._attempts >= MODE_ATTEMPTS:
            self.counts["engage_give_ups"] += 1
            out = self._hand_back(t, count=False)
            self._declined, self._declined_calm = -1, None
            return out
        return self._request(self.fl.steer, t)

    def _handing_back(self, t: float) -> list[mav.MAVLink_message]:
        if self._confirmed_since(self.fl.auto, self._phase_t) or self._pilot_mode(self._phase_t):
            self.phase = Phase.MONITOR
            self.acks.forget(SET_MODE)
            return []
        timeout = self.cfg.mavlink.ack_timeout_s
        if self.acks.overdue(SET_MODE, t, timeout) or (
                not self.acks.waiting(SET_MODE) and t >= self._retry_t):
            return self._request(self.fl.auto, t)
        return []

    def _engaged_step(self, t: float, ego: EgoBatch | None, threat: bool,
                      healthy: bool) -> list[mav.MAVLink_message]:
        assert self.target is not None
        mc = self.cfg.mavlink
        if not healthy:
            self.counts["failsafe_hand_backs"] += 1
            return self._hand_back(t)
        if self.mode != self.fl.steer:
            self.counts["overridden"] += 1
            self._decline(t)
            return []
        if self._hb_mode not in (None, self.fl.steer) and t - self._mode_set_t >= MODE_GRACE_S:
            return []  # one HEARTBEAT says otherwise: hold off until the next one
        assert self.guidance is not None and ego is not None
        out: list[mav.MAVLink_message] = []
        sp = self.guard.setpoint(self.guidance, ego)
        if sp is not None:
            out += self.steering.step(self.target, sp, t)
        if threat:
            self._calm_since = None
        else:
            self._calm_since = t if self._calm_since is None else self._calm_since
            if t - self._calm_since >= mc.hand_back_s - 1e-9:  # float-robust
                out += self._hand_back(t)
        return out

    def _request(self, mode: int, t: float) -> list[mav.MAVLink_message]:
        assert self.target is not None
        if mode == self.fl.steer:
            self._attempts += 1
        self._retry_t = t + self.cfg.mavlink.ack_timeout_s
        self.acks.expect(SET_MODE, t)
        return [self.fl.set_mode_message(self.target, mode)]

    def _hand_back(self, t: float, count: bool = True) -> list[mav.MAVLink_message]:
        assert self.target is not None
        self.phase, self._phase_t = Phase.HANDING_BACK, t
        if count:
            self.counts["hand_backs"] += 1
        out: list[mav.MAVLink_message] = []
        current = self.ego.mission_seq
        if self.path is not None and self.avoid is not None and current is not None:
            seq = self.path.seq_of_index(int(self.avoid.waypoint[0]))
            if seq > current:
                out.append(set_mission_current_message(self.target, seq))
        return out + self._request(self.fl.auto, t)

    def shutdown(self, t: float) -> list[mav.MAVLink_message]:
        """What to send when the app stops (SIGTERM, ``systemctl stop``): while engaging or
        engaged, the hand-back to the mission, so a clean stop never leaves the autopilot
        in the steering mode until its own companion watchdog fires (docs/companion.md
        "Mode changes"). Nothing otherwise: a stop in MONITOR changes no mode."""
        if self.target is None or self.phase not in (Phase.ENGAGING, Phase.ENGAGED):
            return []
        out = self._hand_back(t)
        if self.ground.enabled_text:
            self.ground.texts.post(mav.MAV_SEVERITY_WARNING, "companion stopping: hand-back")
            out += self.ground.texts.due(t)
        return out

    # ------------------------------------------------------------------ reporting

    def _picture(self, t: float) -> Picture:
        """The state the ground view reports: reasons, counters, the confirmed tracks."""
        counts = {**self.counts, "ack_timeouts": self.acks.timeouts}
        # degraded sensors are posted (and cleared) like failsafe reasons, after them
        base = Picture([*self._reasons, *self._degraded], self.plausibility.suspect(), counts,
                       self.acks.refused, frame=self.ego.frame)
        ego = self.ego.ego(t)
        if ego is None:
            return base
        tr = self.tracker.tracks
        lane = (tr.active & tr.confirmed)[0]
        yaw = self.ego.yaw(t)
        threat = None
        g = self.guidance
        if g is not None and bool(g.engaged[0]):
            thr = threats(ego, tr, self.cfg.avoidance, self.sensor_range_m)
            slot = np.flatnonzero(tr.track_id[0] == g.track_id[0])
            if slot.size:
                k = int(slot[0])
                threat = Threat(int(g.track_id[0]), float(thr.distance[0, k]),
                                math.atan2(float(thr.dpy[0, k]), float(thr.dpx[0, k])),
                                float(thr.t_cpa[0, k]))
        return replace(base, threat=threat, pos=ego.pos[0],
                       yaw=float(ego.heading[0]) if yaw is None else yaw,
                       track_ids=tr.track_id[0][lane], centres=tr.pos[0][lane],
                       velocities=tr.vel[0][lane], radii=track_radius(tr)[0][lane],
                       ages=t - tr.last_update[0][lane])

    def _heartbeat(self) -> mav.MAVLink_message:
        if self._reasons and self.phase is not Phase.MONITOR:
            status = mav.MAV_STATE_CRITICAL
        elif self._reasons:
            status = mav.MAV_STATE_STANDBY if self.target is None else mav.MAV_STATE_CRITICAL
        else:
            status = mav.MAV_STATE_ACTIVE
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                             mav.MAV_AUTOPILOT_INVALID, 0, 0, status, 3)

    def health(self, t: float) -> dict[str, object]:
        """A plain dict for the health log: state, ages, counters, refusals."""
        tracks = self.tracker.tracks
        g = self.guidance
        return {
            "phase": self.phase.value,
            "autopilot": self.target,
            "autopilot_mode": self.mode,
            "autopilot_params": dict(self.autopilot_params),
            "failsafe": list(self._reasons),
            "degraded": list(self._degraded),
            "ego_age_s": self.ego.position_age(t),
            "ego_rejected": dict(self.ego.rejected),
            "reboots": self.ego.reboots,
            "ignored": dict(self.ignored),
            "sensor_age_s": self.inbox.ages(t),
            "tracks": int(tracks.active.sum()),
            "confirmed": int((tracks.active & tracks.confirmed).sum()),
            "threat": None if g is None else bool(g.engaged[0]),
            "driving_track": None if g is None else int(g.track_id[0]),
            "declined_track": self._declined,
            "mission_seq": self.ego.mission_seq,
            "mission": {"downloads": self.mission.completed, "restarts": self.mission.restarts,
                        "count_mismatch": self.mission.count_mismatch},
            "waypoint_index": None if self.avoid is None else int(self.avoid.waypoint[0]),
            "setpoints_sent": self.steering.sent,
            "bad_guidance_records": self.guard.bad_records,
            "acks_accepted": self.acks.accepted,
            "refusals": dict(self.acks.refused),
            "ack_timeouts": self.acks.timeouts,
            "radar_targets_truncated": self.inbox.truncated,
            "plausibility": self.plausibility.health(t),
            "suspect_sensors": self.plausibility.suspect(),
            **self.counts,
            **self.plausibility.counts(),
            **self.ground.health(),
        }
