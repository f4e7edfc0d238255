"""``CompanionCore``: one guidance step of the aircraft app, with no sockets and no clock.

Messages from the autopilot and measurements from the drivers go in (``on_message``,
``on_measurement``, ``on_frame``, each with the time it arrived); ``step(t)`` runs
``fusion_step`` + ``guidance_step`` (the same core the simulators run) and returns the
MAVLink messages to send. The asyncio app (``companion/app.py``) only moves bytes and
calls these at ``guidance_rate_hz``; tests drive the same object on a simulated clock.

The supervisor (what is sent when, docs/companion.md):

``MONITOR`` the autopilot flies its mission; the core tracks and assesses threats and
keeps its waypoint index on the autopilot's MISSION_CURRENT. A repulsive field acting
(``Guidance.engaged``) while the autopilot is in AUTO and the companion is healthy sends
DO_SET_MODE GUIDED -> ``ENGAGING``. Any other mode is the pilot's choice: never touched.

``ENGAGING`` waits for the COMMAND_ACK (re-sent after ``ack_timeout_s``). ACCEPTED ->
``ENGAGED``; a refusal is counted and we go back to ``MONITOR``.

``ENGAGED`` steers (commands.py) every step. After ``hand_back_s`` without a repulsive
field, or at once on a failsafe, DO_SET_MODE AUTO (after DO_SET_MISSION_CURRENT if the
guidance has moved past the autopilot's current item) -> ``HANDING_BACK``. If the
autopilot leaves GUIDED for another reason (pilot, GCS, its own failsafe) the core stops
steering and goes back to ``MONITOR``.

``HANDING_BACK`` waits for the ACK of AUTO (re-sent until accepted) -> ``MONITOR``.

Failsafes: no ego state for more than ``ego_timeout_s`` (no origin, no fresh
GLOBAL_POSITION_INT), or a configured sensor silent for more than ``sensor_timeout_s``:
never engage, and hand back to AUTO if engaged. Reasons are listed in ``health()``.

The companion's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 1 Hz)
comes from here, not from a timer thread, so its ``system_status`` tells the truth about
the companion's health (mavlink.md §3).
"""

from __future__ import annotations

import enum
import math
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.avoid.guidance import AvoidState, guidance_step, init_avoid_state
from companion.batch import EgoBatch, Guidance, SensorFrameBatch
from companion.config import Config, ConfigError
from companion.fusion.pipeline import fusion_step, init_tracker
from companion.link.commands import (
    AUTO,
    GUIDED,
    SET_MODE,
    AckBook,
    Guard,
    Target,
    make_steering,
    set_mission_current_message,
    set_mode_message,
)
from companion.link.ego import EgoTracker, MissionPath, mission_path
from companion.link.mission import MissionDownload, expected_total, mission_item_key
from companion.measurement import Return, Scan
from companion.sensor_inbox import SensorInbox

HEARTBEAT_PERIOD_S = 1.0
HOME_REQUEST_PERIOD_S = 2.0
MODE_GRACE_S = 0.5  # a HEARTBEAT this soon after our accepted mode change may predate it
LINK_TIMEOUT_S = 3.0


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
    if cfg.mavlink.flavour != "ardupilot":
        raise ConfigError("mavlink.flavour", cfg.mavlink.flavour,
                          "ardupilot (the companion app does not implement PX4 yet; "
                          "see docs/companion.md 'PX4')")


class CompanionCore:
    """The companion's per-step logic; see the module docstring for the supervisor."""

    def __init__(self, cfg: Config) -> None:
        check_supported(cfg)
        self.cfg = cfg
        mc = cfg.mavlink
        self.own: Target = (mc.source_system, mc.source_component)
        self.ego = EgoTracker(mc.ego_timeout_s)
        self.inbox = SensorInbox(cfg)
        self.mission = MissionDownload()
        self.guard = Guard(cfg)
        self.steering = make_steering(cfg)
        self.acks = AckBook()
        self.tracker = init_tracker(1, cfg, len(cfg.sensors))
        self.sensor_range_m = max((s.range_m for s in cfg.sensors), default=0.0)
        self.target: Target | None = None
        self.path: MissionPath | None = None
        self.avoid: AvoidState | None = None
        self.guidance: Guidance | None = None
        self.phase = Phase.MONITOR
        self.mode: int | None = None
        self.counts = {"engagements": 0, "hand_backs": 0, "failsafe_hand_backs": 0,
                       "overridden": 0, "dropped_messages": 0}
        self._mode_set_t = -math.inf
        self._retry_t = -math.inf
        self._calm_since: float | None = None
        self._last_step_t: float | None = None
        self._next_heartbeat_t = -math.inf
        self._home_request_t = -math.inf
        self._intervals_sent = False
        self._mission_done = 0
        self._path_items: list[tuple[object, ...]] = []
        self._reasons: list[str] = ["no autopilot heartbeat"]

    # ------------------------------------------------------------------ inputs

    def on_message(self, msg: mav.MAVLink_message, t: float) -> list[mav.MAVLink_message]:
        """One message from the link at ``t``; returns replies due at once (mission protocol)."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if (kind == "HEARTBEAT" and self.target is None and src[0] == self.own[0]
                and msg.autopilot != mav.MAV_AUTOPILOT_INVALID):
            self.target = src
        if self.target is None or src != self.target:
            return []
        if kind == "HEARTBEAT" and t - self._mode_set_t >= MODE_GRACE_S:
            self.mode = int(msg.custom_mode)
        if kind == "COMMAND_ACK":
            self._on_ack(msg, t)
            return []
        self.ego.on_message(msg, t)
        return self.mission.on_message(msg, t)

    def on_measurement(self, m: Return | Scan, t: float) -> None:
        self.inbox.put(m, t)

    def on_frame(self, frame: SensorFrameBatch, t: float) -> None:
        self.inbox.put_frame(frame, t)

    def _on_ack(self, msg: mav.MAVLink_message, t: float) -> None:
        ours = (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
        if ours != (0, 0) and ours != self.own:
            return  # someone else's command
        command, result = self.acks.on_ack(msg)
        if command != SET_MODE:
            return
        accepted = result == mav.MAV_RESULT_ACCEPTED
        if self.phase is Phase.ENGAGING:
            if accepted:
                self.phase, self.mode, self._mode_set_t = Phase.ENGAGED, GUIDED, t
                self.steering.reset()
                self._calm_since = None
            else:
                self.phase = Phase.MONITOR
                self._retry_t = t + self.cfg.mavlink.ack_timeout_s
        elif self.phase is Phase.HANDING_BACK:
            if accepted:
                self.phase, self.mode, self._mode_set_t = Phase.MONITOR, AUTO, t
            else:
                self._retry_t = t + self.cfg.mavlink.ack_timeout_s

    # ------------------------------------------------------------------ the step

    def step(self, t: float) -> list[mav.MAVLink_message]:
        """Everything due at ``t``: heartbeat, link set-up, fusion + guidance, commands."""
        out: list[mav.MAVLink_message] = []
        if t >= self._next_heartbeat_t:
            self._next_heartbeat_t = t + HEARTBEAT_PERIOD_S
            out.append(self._heartbeat())
        dt = self._dt(t)
        if self.target is None:
            return out
        out += self._link_setup(t)
        ego = self.ego.ego(t)
        self._update_path()
        self.guidance = None
        if ego is not None and self.path is not None and self.avoid is not None:
            self.tracker = fusion_step(self.tracker, self.inbox.frames(),
                                       self._sensor_ego(ego, t), t, self.cfg)
            avoid = self.avoid
            if self.phase is Phase.MONITOR and self.ego.mission_seq is not None:
                avoid = replace(avoid, waypoint=np.array(
                    [self.path.index_of_seq(self.ego.mission_seq)], dtype=np.int64))
            self.guidance, self.avoid = guidance_step(
                avoid, ego, self.tracker.tracks, self.path.path, dt, self.cfg,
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
        assert self.target is not None
        out: list[mav.MAVLink_message] = []
        if not self._intervals_sent:
            self._intervals_sent = True
            interval_us = 1e6 / self.cfg.mavlink.guidance_rate_hz
            for msgid in (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_ATTITUDE):
                out.append(mav.MAVLink_command_long_message(
                    *self.target, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid, interval_us,
                    0, 0, 0, 0, 0))
        if self.ego.frame is None and t - self._home_request_t >= HOME_REQUEST_PERIOD_S:
            self._home_request_t = t
            out.append(mav.MAVLink_command_long_message(
                *self.target, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                mav.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))
        if not self.mission.active and self._mission_stale():
            out += self.mission.start(self.target, t)
        out += self.mission.poll(t)
        return out

    def _mission_stale(self) -> bool:
        """True when no mission is held or the autopilot announces another item count.

        MISSION_CURRENT.total counts the mission *without* home (ArduPilot's
        ``GCS_MAVLINK::send_mission_current`` sends ``num_commands() - 1``, as the MAVLink
        message definition says), while the download's MISSION_COUNT includes item 0
        (home). Comparing the two raw numbers re-downloaded the mission every poll on the
        real firmware (docs/companion.md "Mission sync").
        """
        if self.mission.items is None:
            return True
        total = self.ego.mission_total
        return total is not None and total != expected_total(len(self.mission.items))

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
        self.path = mission_path(self.mission.items, self.ego.frame)
        self.avoid = None if self.path is None else init_avoid_state(self.path.path, self.cfg)

    def _failsafe_reasons(self, t: float, ego: EgoBatch | None) -> list[str]:
        reasons = []
        if t - self.ego.heartbeat_t > LINK_TIMEOUT_S:
            reasons.append("no autopilot heartbeat")
        if ego is None:
            reasons.append("no ego state" if self.ego.frame is not None else "no home position")
        if self.path is None:
            reasons.append("no mission path")
        limit = self.cfg.mavlink.sensor_timeout_s
        reasons += [f"sensor {sid} stale" for sid, age in self.inbox.ages(t).items()
                    if age > limit]
        return reasons

    # ------------------------------------------------------------------ the supervisor

    def _supervise(self, t: float, ego: EgoBatch | None) -> list[mav.MAVLink_message]:
        assert self.target is not None
        mc = self.cfg.mavlink
        healthy = not self._reasons
        threat = self.guidance is not None and bool(self.guidance.engaged[0])
        if self.phase is Phase.MONITOR:
            if threat and healthy and self.mode == AUTO and t >= self._retry_t:
                self.phase = Phase.ENGAGING
                self.counts["engagements"] += 1
                return self._set_mode(GUIDED, t)
            return []
        if self.phase is Phase.ENGAGING:
            if self.acks.overdue(SET_MODE, t, mc.ack_timeout_s):
                if threat and healthy:
                    return self._set_mode(GUIDED, t)
                self.phase = Phase.MONITOR
            return []
        if self.phase is Phase.HANDING_BACK:
            if self.acks.overdue(SET_MODE, t, mc.ack_timeout_s) or (
                    not self.acks.waiting(SET_MODE) and t >= self._retry_t):
                return self._set_mode(AUTO, t)
            return []
        # ENGAGED
        if not healthy:
            self.counts["failsafe_hand_backs"] += 1
            return self._hand_back(t)
        if self.mode != GUIDED:
            self.counts["overridden"] += 1
            self.phase = Phase.MONITOR
            return []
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

    def _set_mode(self, mode: int, t: float) -> list[mav.MAVLink_message]:
        assert self.target is not None
        self.acks.expect(SET_MODE, t)
        return [set_mode_message(self.target, mode)]

    def _hand_back(self, t: float) -> list[mav.MAVLink_message]:
        assert self.target is not None
        self.phase = Phase.HANDING_BACK
        self.counts["hand_backs"] += 1
        out: list[mav.MAVLink_message] = []
        current = self.ego.mission_seq
        if self.path is not None and self.avoid is not None and current is not None:
            seq = self.path.seq_of_index(int(self.avoid.waypoint[0]))
            if seq > current:
                out.append(set_mission_current_message(self.target, seq))
        return out + self._set_mode(AUTO, t)

    # ------------------------------------------------------------------ reporting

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
            "autopilot_mode": self.mode,
            "failsafe": list(self._reasons),
            "ego_age_s": self.ego.position_age(t),
            "sensor_age_s": self.inbox.ages(t),
            "tracks": int(tracks.active.sum()),
            "confirmed": int((tracks.active & tracks.confirmed).sum()),
            "threat": None if g is None else bool(g.engaged[0]),
            "driving_track": None if g is None else int(g.track_id[0]),
            "mission_seq": self.ego.mission_seq,
            "waypoint_index": None if self.avoid is None else int(self.avoid.waypoint[0]),
            "setpoints_sent": self.steering.sent,
            "bad_guidance_records": self.guard.bad_records,
            "acks_accepted": self.acks.accepted,
            "refusals": dict(self.acks.refused),
            "ack_timeouts": self.acks.timeouts,
            "radar_targets_truncated": self.inbox.truncated,
            **self.counts,
        }
