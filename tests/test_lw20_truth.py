"""The LW20/C emulator fed by the SITL's truth (sitl/mavsim/lw20_truth.py) and its CLI.

The ray must leave the aircraft's true position along body yaw + mount yaw (+ a servo
bearing) and stop at the nearest obstacle surface, as every simulated device sees it.
"""

from __future__ import annotations

import asyncio
import math
import re
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import parse_config
from companion.drivers.lw20.driver import LW20Driver, LW20Settings
from companion.link.frames import ned_yaw_to_enu_rad
from companion.measurement import Return
from sitl import cli
from sitl.devices.lw20_emulator import LW20Device
from sitl.fastsim.world import Circle
from sitl.flight.aircraft import AircraftState
from sitl.mavsim.harness import Sitl, SitlConfig
from sitl.mavsim.lw20_truth import LaserTruth, LayoutSensorError, attach_lw20, lw20_sensor
from sitl.mavsim.plane import MANUAL
from sitl.mavsim.truth import obstacles_of

LAYOUT = {"sensors": [{"id": "radar0", "kind": "radar"},
                      {"id": "fwd", "kind": "laser", "range_m": 100.0},
                      {"id": "left", "kind": "laser", "mount_yaw_deg": 90.0}]}


def _pose(east: float, north: float, yaw_ned: float, t: float = 0.0) -> AircraftState:
    return AircraftState(t_s=t, east_m=east, north_m=north, yaw_rad=yaw_ned)


def test_the_ray_follows_body_yaw_plus_mount_yaw():
    cfg = parse_config(LAYOUT)
    obstacles = obstacles_of((Circle(x=0.0, y=60.0, radius=10.0),))  # 60 m north of home
    fwd, left = LaserTruth(lw20_sensor(cfg, "fwd"), obstacles), \
        LaserTruth(lw20_sensor(cfg, "left"), obstacles)
    assert fwd(0.0, 0.0) is None  # no pose published yet
    fwd.publish(_pose(0.0, 0.0, 0.0))  # heading north
    assert fwd(123.0, 0.0) == pytest.approx(50.0)  # the emulator's clock is not used
    left.publish(_pose(0.0, 0.0, math.pi / 2))  # heading east: the left laser looks north
    assert left(0.0, 0.0) == pytest.approx(50.0)
    fwd.publish(_pose(0.0, 0.0, math.pi / 2))
    assert fwd(0.0, 0.0) is None  # looking east: open sky
    assert fwd(0.0, math.radians(90.0)) == pytest.approx(50.0)  # a servo bearing to the left
    fwd.publish(_pose(0.0, -60.0, 0.0))  # 110 m to the surface: beyond the 100 m range
    assert fwd(0.0, 0.0) is None


def test_moving_obstacles_are_placed_at_the_pose_sim_time():
    cfg = parse_config(LAYOUT)
    truth = LaserTruth(lw20_sensor(cfg), obstacles_of((Circle(0.0, 60.0, 10.0, vy=2.0),)))
    truth.publish(_pose(0.0, 0.0, 0.0, t=5.0))
    assert truth(0.0, 0.0) == pytest.approx(60.0)


@given(east=st.floats(-500, 500), north=st.floats(-500, 500), yaw=st.floats(-math.pi, math.pi),
       mount=st.floats(-180, 180), dist=st.floats(12.0, 95.0))
def test_an_obstacle_on_the_boresight_reads_its_surface_distance(east, north, yaw, mount, dist):
    cfg = parse_config({"sensors": [{"id": "l", "kind": "laser", "mount_yaw_deg": mount}]})
    sensor = cfg.sensors[0]
    angle = ned_yaw_to_enu_rad(yaw) + sensor.mount_yaw_rad
    centre = Circle(east + dist * math.cos(angle), north + dist * math.sin(angle), 10.0)
    truth = LaserTruth(sensor, obstacles_of((centre,)))
    truth.publish(_pose(east, north, yaw))
    assert truth(0.0, 0.0) == pytest.approx(dist - 10.0, abs=1e-6)


def test_the_layout_must_hold_the_lw20():
    cfg = parse_config(LAYOUT)
    assert lw20_sensor(cfg).id == "fwd"
    assert lw20_sensor(cfg, "left").mount_yaw_rad == pytest.approx(math.pi / 2)
    with pytest.raises(LayoutSensorError, match=r"'radar0'.*radar0 \(radar\), fwd \(laser\)"):
        lw20_sensor(cfg, "radar0")


def test_autopilot_cli_refuses_an_lw20_without_a_usable_layout(tmp_path, capsys):
    assert cli.main(["autopilot", "--lw20-pty", str(tmp_path / "tty")]) == 2
    assert "--lw20-pty needs --layout" in capsys.readouterr().err
    radar_only = tmp_path / "radar.yaml"
    radar_only.write_text("sensors: [{id: r, kind: radar}]\n")
    assert cli.main(["autopilot", "--lw20-pty", str(tmp_path / "tty"),
                     "--layout", str(radar_only)]) == 2
    assert "no laser or lidar sensor;" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("sensors: [{id: l, kind: laser, range_m: -1}]\n")
    assert cli.main(["autopilot", "--lw20-pty", str(tmp_path / "tty"),
                     "--layout", str(bad)]) == 2
    assert "sensors[0].range_m" in capsys.readouterr().err
    assert not (tmp_path / "tty").exists()


@pytest.mark.slow
def test_the_driver_reads_the_sitl_world_through_the_pty(tmp_path: Path):
    """The real driver on the emulator's pty sees the obstacle come closer as the SITL flies."""
    sensor = lw20_sensor(parse_config(LAYOUT))
    # MANUAL holds the wings level: straight north at the obstacle, 80 m ahead at the start
    sitl = Sitl(SitlConfig(obstacles=(Circle(0.0, 90.0, 10.0),), initial_mode=MANUAL))
    link = tmp_path / "ttyLW20"
    truth_at: list[float] = []

    async def read_two() -> list[Return]:
        driver = LW20Driver(LW20Settings.from_sensor(sensor, port=str(link)),
                            clock=time.monotonic)
        first = None
        async for m in driver.measurements():
            if not isinstance(m, Return) or m.range_m is None:
                continue
            if first is None:
                first = m
                truth_at.append(sitl.state.north_m)
                sitl.advance(2.0)  # ~30 m closer; the emulator samples the poses meanwhile
                truth_at.append(sitl.state.north_m)
                flown = time.monotonic()
            elif m.t > flown + 0.1:  # polled after the flight stopped (pty latency << 0.1 s)
                return [first, m]
        raise AssertionError("driver stopped")

    emulator = attach_lw20(sitl, sensor, link)
    try:
        first, later = asyncio.run(asyncio.wait_for(read_two(), 10.0))
    finally:
        emulator.stop()
        sitl.close()
    # the pose of the latest autopilot tick: at most one tick of flight behind, + the wire's cm
    stale = sitl.sim.ap_period * sitl.state.groundspeed_mps + 0.01
    assert first.range_m == pytest.approx(80.0 - truth_at[0], abs=stale)
    assert later.range_m == pytest.approx(80.0 - truth_at[1], abs=stale)
    assert later.range_m < first.range_m - 25.0
    assert not link.exists()


# ---- the emulator's default bytes, read by ArduPilot's LightWare serial parser --------------

_STRTOF = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)")
LINEBUF = 10  # AP_RangeFinder_LightWareSerial.h: char linebuf[10]


def ardupilot_lightware_text(stream: bytes) -> list[float]:
    """``AP_RangeFinder_LightWareSerial::get_reading``'s text ("legacy") branch, restated.

    Only digits, '.' and '-' are kept; '\\r' ends a line, which ``strtof`` reads (its
    longest numeric prefix, 0.0 when there is none); a non-negative value is a valid range.
    A line reaching the buffer size is discarded. Every other byte is ignored.
    """
    ranges, line = [], ""
    for b in stream:
        c = chr(b)
        if c == "\r":
            m = _STRTOF.match(line)
            value = float(m.group(0)) if m else 0.0
            if value >= 0.0:
                ranges.append(value)
            line = ""
        elif c.isdigit() or c in ".-":
            line += c
            if len(line) == LINEBUF:
                line = ""
    return ranges


def _poll_like_ardupilot(device: LW20Device, n: int) -> bytes:
    """ArduPilot's requests: ``www\\r\\n`` to select serial, then one ``d`` per reading."""
    out = device.receive(b"www\r\n", 0.0)
    for i in range(n):
        out += device.receive(b"d", 0.02 * (i + 1))
    return out


def test_ardupilots_parser_reads_only_true_ranges_from_the_default_emulator():
    truth = [5.0 + 0.37 * i for i in range(200)]
    it = iter(truth)
    device = LW20Device(lambda _t, _a: next(it))
    read = ardupilot_lightware_text(_poll_like_ardupilot(device, len(truth)))
    assert read == pytest.approx(truth, abs=0.005)  # every poll, exactly, no extra reading


def test_a_banner_would_be_a_false_range_to_ardupilot():
    """The regression the default guards against: the old invented banner read as 201.6 m."""
    device = LW20Device(lambda _t, _a: 12.0, banner=b"LW20 1.6.4 ready\r\n")
    read = ardupilot_lightware_text(_poll_like_ardupilot(device, 3))
    assert read[0] == pytest.approx(201.6) and read[1:] == [12.0, 12.0, 12.0]
