"""Tier 2: CompanionCore flies the in-process MAVLink SITL round a static obstacle.

A straight AUTO mission due north with a 10 m-radius obstacle on the second leg. The core
sees only MAVLink (telemetry in, commands out, real bytes on the harness's in-memory link)
and what its real T79Driver decodes from the T-79 emulator's CAN frames on an in-memory
bus (sitl/inprocess.py; the radar of examples/layouts/tier2_radar.yaml: 120 m, 50°,
20 Hz). Each flight is ~60-80 s of JSBSim flight in a few seconds of wall time. The key
encounters are flown against both flavours of the emulated autopilot (ArduPlane GUIDED,
PX4 OFFBOARD: sitl/mavsim/flavour.py), with the PX4-only rules (the setpoint stream
before and through OFFBOARD, offboard loss) tested at the end.
"""

from __future__ import annotations

import itertools
import math

import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import Config, parse_config
from companion.geometry import G
from companion.link.commands import AUTO, GUIDED, LOITER, PX4_ATTITUDE_MASK, ROLL_ONLY_MASK
from companion.link.flavour import FLAVOURS
from companion.measurement import Scan
from sitl.fastsim.world import Circle
from sitl.inprocess import Flight, north_mission
from sitl.mavsim.plane import RTL
from tests.conftest import LAYOUTS

LAYOUT = LAYOUTS / "tier2_radar.yaml"

MISSION = north_mission((200.0, 1000.0, 1400.0))
OBSTACLE = Circle(0.0, 600.0, 10.0)  # x east, y north about home, on the 200 -> 1000 m leg
FLIGHT_S = 80.0


PX4 = {"flavour": "px4", "autopilot": "px4", "steering": "attitude"}


def config(**mavlink: object) -> Config:
    """The tier-2 layout with some ``mavlink`` keys changed."""
    doc = yaml.safe_load(LAYOUT.read_text(encoding="utf-8"))
    doc["mavlink"] = {**doc.get("mavlink", {}), **mavlink}
    return parse_config(doc)


def _fly(cfg, seconds=FLIGHT_S, **kw):
    """The flight; the emulated autopilot is of the config's flavour (``Flight``)."""
    with Flight(cfg, MISSION, (OBSTACLE,), **kw) as flight:
        return flight.fly(seconds)


def _commands(flight, command):
    return [m for m in flight.sent() if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")
            and m.command == command]


def _assert_nothing_non_finite(sent):
    for m in sent:
        for name in m.get_fieldnames():
            v = getattr(m, name)
            for x in (v if isinstance(v, list) else [v]):
                assert not (isinstance(x, float) and not math.isfinite(x)), (m, name)


def _set_modes(flight):
    """Each DO_SET_MODE the companion sent, as (param2, param3)."""
    return [(int(m.param2), int(m.param3)) for m in _commands(flight, mav.MAV_CMD_DO_SET_MODE)]


@pytest.mark.parametrize(("flavour", "steering"), [("ardupilot", "heading"),
                                                   ("ardupilot", "attitude"),
                                                   ("px4", "attitude")])
@pytest.mark.slow
def test_avoids_the_obstacle_then_hands_back_and_reaches_the_next_waypoint(flavour, steering):
    """The same encounter on both autopilots: engage (GUIDED / OFFBOARD), steer round the
    obstacle, hand back to the mission (AUTO / AUTO.MISSION), which goes on."""
    cfg = config(**PX4) if flavour == "px4" else config(steering=steering)
    flight = _fly(cfg)
    modes = [m for _, m in flight.modes]  # the emulated vehicle's modes, either flavour
    assert modes[:3] == [AUTO, GUIDED, AUTO], flight.modes
    assert flight.min_clearance_m > cfg.avoidance.r_s_m
    assert flight.sitl.vehicle.current_seq == 3  # waypoint 2 (north 1000 m) was reached
    sent = flight.sent()
    _assert_nothing_non_finite(sent)
    fl = FLAVOURS[flavour]
    expected = [fl.set_mode_message((1, 1), m) for m in (fl.steer, fl.auto)]
    assert _set_modes(flight) == [(int(m.param2), int(m.param3)) for m in expected]
    assert (flavour == "px4") == (_set_modes(flight) == [(6, 0), (4, 4)])  # PX4 main/sub
    heartbeat = flight.client.latest["HEARTBEAT"]
    assert heartbeat.autopilot == fl.autopilot and heartbeat.custom_mode == fl.auto
    if flavour == "px4":
        atts = [m for m in sent if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert atts and all(m.type_mask == PX4_ATTITUDE_MASK and 0.0 < m.thrust <= 1.0
                            for m in atts)
        assert flight.sitl.flavour.failsafes == 0  # the stream never lapsed in OFFBOARD
    elif steering == "heading":
        heads = _commands(flight, mav.MAV_CMD_GUIDED_CHANGE_HEADING)
        assert heads and all(m.get_type() == "COMMAND_INT" for m in heads)
        assert all(0.0 <= m.param2 < 360.0 and m.param1 == 0 for m in heads)
        cap = G * math.tan(cfg.airframe.max_roll_rad)
        assert all(cfg.mavlink.lateral_accel_min_mps2 <= m.param3 <= cap + 1e-9 for m in heads)
        # re-sent on change only, far fewer than one per guidance step while engaged
        engaged_steps = sum(1 for _, _, phase in flight.steps if phase == "engaged")
        assert len(heads) < engaged_steps / 2
    else:
        atts = [m for m in sent if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert atts and all(m.type_mask == ROLL_ONLY_MASK for m in atts)
    health = flight.core.health(flight.sitl.t_s)
    assert health["refusals"] == {} and health["bad_guidance_records"] == 0


def test_the_radar_reaches_the_core_through_the_t79_driver_at_its_rate():
    """The core's radar looks are Scans the real T79Driver decoded from the emulator's
    CAN frames: 20 Hz, the ranges the truth gives (to the cm wire resolution + σ_r)."""
    cfg = config()
    seen: list[tuple[Scan, float]] = []
    with Flight(cfg, MISSION, (Circle(0.0, 150.0, 10.0),)) as flight:
        deliver = flight.core.on_measurement
        flight.core.on_measurement = lambda m, t: (seen.append((m, flight.min_clearance_m)),
                                                   deliver(m, t))
        flight.fly(3.0)
        health = flight.devices[0].driver.health
    assert all(isinstance(m, Scan) and m.sensor_id == "radar0" for m, _ in seen)
    assert abs(len(seen) - 3.0 * 20.0) <= 2
    assert [m.t for m, _ in seen] == sorted(m.t for m, _ in seen)
    last, clearance = seen[-1]
    # the clearance is sampled every guidance tick: 0.1 s = 1.5 m at 15 m/s
    assert last.ranges_m.size == 1 and abs(last.ranges_m[0] - clearance) < 2.0
    assert last.radial_speed_mps is not None and last.radial_speed_mps[0] < -10.0  # closing
    on_wire = sum(2 + m.ranges_m.size for m, _ in seen)  # SOF, a frame per target, EOF
    assert health["radar0"].frames == on_wire and health["radar0"].malformed == 0


def test_a_flight_is_deterministic_for_its_seed():
    cfg = config()
    flights = []
    for _ in range(2):
        with Flight(cfg, MISSION, (Circle(0.0, 150.0, 10.0),), seed=7) as flight:
            flights.append(bytes(flight.fly(2.0).tap.written))
    assert flights[0] == flights[1] and len(flights[0]) > 200


def test_without_the_companion_the_mission_hits_the_obstacle():
    """The control case: the same flight with the core's commands thrown away."""
    cfg = config()
    with Flight(cfg, MISSION, (OBSTACLE,)) as flight:
        flight.tap.inner = _Void()
        flight.fly(45.0)
    assert flight.min_clearance_m < 1.0


class _Void:
    def write(self, data: bytes) -> None:
        pass


def _flavour_config(flavour, **mavlink):
    return config(**PX4, **mavlink) if flavour == "px4" else config(**mavlink)


def _auto_requests(flight, flavour):
    auto = FLAVOURS[flavour].set_mode_message((1, 1), FLAVOURS[flavour].auto)
    return [t for t, m in flight.outbox if m.get_type() == "COMMAND_LONG"
            and m.command == mav.MAV_CMD_DO_SET_MODE
            and (m.param2, m.param3) == (auto.param2, auto.param3)]


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
@pytest.mark.slow
def test_hand_back_comes_hand_back_s_after_the_last_threat(flavour):
    cfg = _flavour_config(flavour, hand_back_s=4.0)
    flight = _fly(cfg)
    last_threat = max(t for t, threat, phase in flight.steps if threat and phase == "engaged")
    auto_t = _auto_requests(flight, flavour)
    period = 1.0 / cfg.mavlink.guidance_rate_hz
    assert len(auto_t) == 1
    # calm from the first step without a threat: one period after the last threat
    assert 4.0 < auto_t[0] - last_threat <= 4.0 + period + 1e-6


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
@pytest.mark.slow
def test_lost_position_stream_hands_back_to_auto_at_once(flavour):
    """PX4: the setpoint stream goes on, wings level at the trim pitch, until AUTO.MISSION
    is back, so no offboard-loss failsafe is flown instead of the mission."""
    cfg = _flavour_config(flavour, hand_back_s=30.0)  # only the failsafe can hand back
    state = {"engaged_t": None}

    def hide(msg, t):
        if state["engaged_t"] is None and flight_ref[0].core.phase.value == "engaged":
            state["engaged_t"] = t
        lost = state["engaged_t"] is not None and t > state["engaged_t"] + 0.5
        return lost and msg.get_type() == "GLOBAL_POSITION_INT"

    flight_ref = []
    with Flight(cfg, MISSION, (OBSTACLE,), hide=hide) as flight:
        flight_ref.append(flight)
        flight.fly(50.0)
    assert [m for _, m in flight.modes][:3] == [AUTO, GUIDED, AUTO]
    back = next(t for t, m in flight.modes if m == AUTO and t > state["engaged_t"])
    timeout = cfg.mavlink.ego_timeout_s
    assert back - (state["engaged_t"] + 0.5) <= timeout + 0.3
    health = flight.core.health(flight.sitl.t_s)
    assert health["failsafe_hand_backs"] == 1 and "no ego state" in health["failsafe"]
    if flavour == "px4":
        assert flight.sitl.flavour.failsafes == 0


@pytest.mark.slow
def test_stale_radar_never_engages():
    cfg = config()
    flight = _fly(cfg, devices_on=lambda t: t < 20.0)  # silent long before the obstacle
    assert [m for _, m in flight.modes] == [AUTO]
    assert _commands(flight, mav.MAV_CMD_DO_SET_MODE) == []
    assert "sensor radar0 stale" in flight.core.health(flight.sitl.t_s)["failsafe"]


@pytest.mark.slow
def test_radar_lost_while_avoiding_hands_back():
    cfg = config(hand_back_s=30.0)
    flight = _fly(cfg, devices_on=lambda t: t < 36.0)  # engagement starts at ~35 s
    assert [m for _, m in flight.modes][:3] == [AUTO, GUIDED, AUTO]
    assert flight.core.counts["failsafe_hand_backs"] == 1


@pytest.mark.slow
def test_a_pilot_mode_change_wins_and_the_companion_stops_steering():
    cfg = config(hand_back_s=3.0)
    flight = Flight(cfg, MISSION, (OBSTACLE,))
    switched = None
    for _ in range(round(60.0 * cfg.mavlink.guidance_rate_hz)):
        flight.tick()
        if switched is None and flight.core.phase.value == "engaged":
            switched = flight.sitl.t_s
            assert flight.sitl.vehicle.set_mode(LOITER) == mav.MAV_RESULT_ACCEPTED  # the pilot
    flight.close()
    assert switched is not None
    assert flight.core.counts["overridden"] == 1
    late = [m for t, m in flight.outbox if t > switched + 1.5
            and m.get_type() in ("COMMAND_LONG", "COMMAND_INT", "SET_ATTITUDE_TARGET")
            and getattr(m, "command", None) != mav.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert late == []  # no steering, no mode change: the aircraft stays in the pilot's LOITER
    assert flight.sitl.vehicle.mode == LOITER


def _attitude_times(flight, until=math.inf):
    return [t for t, m in flight.outbox if m.get_type() == "SET_ATTITUDE_TARGET" and t <= until]


@pytest.mark.slow
def test_px4_setpoints_stream_before_offboard_is_requested_and_until_the_mission_is_back():
    """PX4 refuses OFFBOARD without a fresh setpoint (offboardCheck.cpp): the stream runs
    ``offboard_prestream_s`` before the request, at the guidance rate (> 2 Hz), and does
    not lapse until AUTO.MISSION is confirmed again."""
    cfg = config(**PX4)
    flight = _fly(cfg)
    requests = [t for t, m in flight.outbox if m.get_type() == "COMMAND_LONG"
                and m.command == mav.MAV_CMD_DO_SET_MODE]
    assert len(requests) == 2  # OFFBOARD accepted at once, then AUTO.MISSION
    offboard_t, auto_t = requests
    atts = _attitude_times(flight)
    assert atts[0] <= offboard_t - cfg.mavlink.offboard_prestream_s + 1e-6
    back = next(t for t, m in flight.modes if m == AUTO and t > auto_t)
    during = [t for t in atts if atts[0] <= t <= back]
    assert max(b - a for a, b in itertools.pairwise(during)) < 0.5  # > 2 Hz
    assert flight.core.health(flight.sitl.t_s)["refusals"] == {}


@pytest.mark.parametrize(("act", "mode"), [(0, LOITER), (3, RTL)])
@pytest.mark.slow
def test_px4_offboard_loss_flies_com_obl_rc_act_after_com_of_loss_t(act, mode):
    """The companion's link dies while steering in OFFBOARD: after COM_OF_LOSS_T without a
    setpoint PX4 flies COM_OBL_RC_ACT (0 Position: no RC here, so Hold), and the core,
    seeing a mode it did not ask for, stops and declines the encounter."""
    cfg = config(**PX4, hand_back_s=30.0)
    loss_t = 1.0  # COM_OF_LOSS_T's default (commander_params.c)
    options = {"px4_params": {"COM_OBL_RC_ACT": act}}
    with Flight(cfg, MISSION, (OBSTACLE,), sitl_options=options) as flight:
        for _ in range(round(60.0 * cfg.mavlink.guidance_rate_hz)):
            flight.tick()
            if flight.core.phase.value == "engaged":
                break
        flight.fly(1.0)
        flight.tap.cut = True  # nothing the companion writes arrives any more
        cut = flight.sitl.t_s
        flight.fly(4.0)
    last = max(_attitude_times(flight, cut))
    failsafe_t = flight.sitl.flavour.failsafe_t
    assert len(failsafe_t) == 1 and loss_t < failsafe_t[0] - last <= loss_t + 0.1
    assert [m for _, m in flight.modes] == [AUTO, GUIDED, mode]
    assert flight.core.counts["overridden"] == 1 and flight.core.phase.value == "monitor"


@pytest.mark.slow
def test_px4_a_lost_hand_back_request_keeps_the_stream_until_auto_is_back():
    """The first AUTO.MISSION request is lost on the link: the companion re-sends it after
    ``ack_timeout_s`` (longer than COM_OF_LOSS_T here) and streams wings level meanwhile,
    so PX4 never flies its offboard-loss failsafe and the mission resumes."""
    cfg = config(**PX4, ack_timeout_s=2.0)
    with Flight(cfg, MISSION, (OBSTACLE,)) as flight:
        send, lost = flight.link.send, []

        def lossy(msg, *args, **kwargs):
            if (msg.get_type() == "COMMAND_LONG" and msg.command == mav.MAV_CMD_DO_SET_MODE
                    and int(msg.param2) == 4 and not lost):
                lost.append(flight.sitl.t_s)
                return None
            return send(msg, *args, **kwargs)

        flight.link.send = lossy
        flight.fly(FLIGHT_S)
    assert len(lost) == 1 and len(_auto_requests(flight, "px4")) == 2
    assert flight.sitl.flavour.failsafes == 0
    assert [m for _, m in flight.modes][:3] == [AUTO, GUIDED, AUTO]
    back = next(t for t, m in flight.modes if m == AUTO and t > lost[0])
    assert back - lost[0] >= cfg.mavlink.ack_timeout_s  # OFFBOARD all along, on the stream
    atts = [t for t in _attitude_times(flight) if lost[0] <= t <= back]
    assert max(b - a for a, b in itertools.pairwise(atts)) < 0.5
    assert flight.sitl.vehicle.current_seq == 3
