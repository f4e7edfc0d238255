"""``sitl sensors --follow``: emulated sensors riding on a MAVLink vehicle (docs/follow.md).

Fast: the pose track (clock offset, carry-forward, reboot, the yaw-rate kinematics), the
world file, a radar served behind an slcan pty and read by the companion's T-79 driver,
and every bad input as one line and exit 2. Slow: the flight tier 3 flies
(``tests/test_companion_tier3.py``), but with the laser served by the follower from the
vehicle's telemetry instead of inside ``sitl autopilot``; and, when ``ARDUPILOT_SITL_BIN``
names an ``arduplane`` binary, the same encounter against ArduPilot's own SITL.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import load_config, parse_config
from companion.drivers.t79.driver import T79Driver
from companion.link.commands import AUTO, GUIDED
from companion.link.frames import LocalFrame
from sitl import cli
from sitl.fastsim.world import Circle
from sitl.follow.devices import ServedLayout
from sitl.follow.pose import PoseTrack, earth_yaw_rate
from sitl.follow.world import WorldFileError, parse_world
from sitl.mavsim.lw20_truth import LaserTruth
from sitl.mavsim.sensor_truth import Pose
from sitl.mavsim.truth import obstacles_of
from sitl.processes import (
    BIN,
    child_process,
    follower_command,
    free_udp_port,
    health_lines,
    stop_process,
    wait_until,
)
from tests.test_companion_tier3 import EXAMPLES, MavlinkTap, _collapse

HOME = (38.7369, -9.1395)
FRAME = LocalFrame(*HOME)


def _gpi(boot_s: float, north: float, east: float, vn: float = 0.0, ve: float = 0.0,
         hdg: int = 65535) -> mav.MAVLink_global_position_int_message:
    lat, lon = FRAME.ne_to_latlon(north, east)
    return mav.MAVLink_global_position_int_message(
        round(boot_s * 1000), round(lat * 1e7), round(lon * 1e7), 100_000, 100_000,
        round(vn * 100), round(ve * 100), 0, hdg)


def _att(boot_s: float, yaw_ned: float, yaw_rate: float = 0.0
         ) -> mav.MAVLink_attitude_message:
    return mav.MAVLink_attitude_message(round(boot_s * 1000), 0.0, 0.0, yaw_ned, 0.0, 0.0,
                                        yaw_rate)


def _track(**kw) -> PoseTrack:
    track = PoseTrack(**kw)
    track.set_origin(*HOME)
    return track


# ---------------------------------------------------------------------------- the pose


def test_no_pose_before_an_origin_and_a_fix():
    track = PoseTrack()
    assert track.on_position(_gpi(1.0, 0, 0), 5.0) is None  # no origin: nothing placed
    assert track(5.0) is None
    track.set_origin(*HOME)
    assert track(5.0) is None  # an origin but no fix yet


def test_the_pose_is_carried_forward_from_the_latest_fix_on_the_vehicle_clock():
    track = _track()
    track.on_position(_gpi(10.0, 100.0, -20.0, vn=15.0, ve=-2.0), arrival=50.04)
    # the least-delayed message sets the offset (40.04 s); a slower one does not move it
    track.on_position(_gpi(10.02, 100.3, -20.04, vn=15.0, ve=-2.0), arrival=50.09)
    assert track.vehicle_time(50.14) == pytest.approx(10.1)
    pose = track(50.14)
    assert pose.t_s == pytest.approx(10.1)
    assert pose.north_m == pytest.approx(100.3 + 15.0 * 0.08, abs=0.01)
    assert pose.east_m == pytest.approx(-20.04 - 2.0 * 0.08, abs=0.01)
    # a faster message lowers the offset at once
    track.on_position(_gpi(10.04, 100.6, -20.08, vn=15.0, ve=-2.0), arrival=50.05)
    assert track.vehicle_time(50.05) == pytest.approx(10.04)


def test_a_stale_pose_is_frozen_after_the_extrapolation_limit():
    track = _track(max_extrapolation_s=0.5)
    track.on_position(_gpi(3.0, 0.0, 0.0, vn=20.0), arrival=10.0)
    assert track(10.4).north_m == pytest.approx(8.0, abs=0.01)
    assert track.frozen == 0
    assert track(20.0).north_m == pytest.approx(10.0, abs=0.01)  # 0.5 s at most
    assert track.frozen == 1 and max(track.spans_s) == pytest.approx(0.5)


def test_the_extrapolation_error_is_reported_per_fix():
    track = _track()
    track.on_position(_gpi(1.0, 0.0, 0.0, vn=10.0), arrival=2.0)
    _, error = track.on_position(_gpi(1.1, 1.3, 0.0, vn=10.0), arrival=2.1)
    assert error == pytest.approx(0.3, abs=0.01)  # predicted 1.0 m, found 1.3 m


def test_a_reboot_restarts_the_clock():
    track = _track(window_s=100.0)
    track.on_position(_gpi(500.0, 0.0, 0.0), arrival=600.0)  # offset 100
    track.on_position(_gpi(0.5, 0.0, 0.0), arrival=601.0)  # booted again: offset 600.5
    assert track.vehicle_time(601.0) == pytest.approx(0.5)


def test_the_yaw_comes_from_attitude_carried_by_its_rate_else_from_the_heading():
    track = _track()
    track.on_position(_gpi(1.0, 0.0, 0.0, vn=0.0, ve=10.0, hdg=9000), arrival=2.0)
    assert track(2.0).yaw_rad == pytest.approx(0.0, abs=1e-6)  # heading east: ENU 0
    track.on_attitude(_att(1.0, 0.0, yaw_rate=0.5))  # north, turning right at 0.5 rad/s
    assert track(2.2).yaw_rad == pytest.approx(math.pi / 2 - 0.1, abs=1e-6)


@given(st.lists(st.floats(0.0, 0.4), min_size=1, max_size=60), st.floats(0.0, 0.3))
def test_a_sample_never_sees_a_pose_older_than_the_newest_fix(delays, wait):
    # whatever the transit delays, the vehicle time of a sample taken after the newest
    # fix arrived is never before that fix, and the delay is at least partly known
    track = _track(window_s=1.0)
    for k, delay in enumerate(delays):
        boot = 0.02 * k
        track.on_position(_gpi(boot, 0.3 * k, 0.0, vn=15.0), arrival=100.0 + boot + delay)
        t = 100.0 + boot + delay + wait
        assert track.vehicle_time(t) >= boot - 1e-9
        pose = track(t)
        assert pose.t_s >= boot - 1e-9
        assert pose.t_s - boot <= wait + delay + 1e-9  # the offset never over-corrects


@given(st.floats(-1.2, 1.2), st.floats(-0.5, 0.5), st.floats(-1.0, 1.0))
def test_earth_yaw_rate_inverts_the_body_rates_of_a_steady_turn(roll, pitch, rate):
    # a yaw rate ψ̇ alone seen in body axes: q = ψ̇ sinφ cosθ, r = ψ̇ cosφ cosθ
    q = rate * math.sin(roll) * math.cos(pitch)
    r = rate * math.cos(roll) * math.cos(pitch)
    assert earth_yaw_rate(roll, pitch, q, r) == pytest.approx(rate, abs=1e-9)


def test_the_laser_sees_the_world_from_the_followed_pose():
    track = _track()
    truth = LaserTruth(parse_config({"sensors": [{"id": "l", "kind": "laser"}]}).sensors[0],
                       obstacles_of((Circle(x=0.0, y=200.0, radius=10.0, vy=-5.0),)), track)
    assert truth(0.0, 0.0) is None  # nothing followed yet: nothing seen
    track.on_position(_gpi(20.0, 50.0, 0.0, vn=15.0), arrival=100.0)
    track.on_attitude(_att(20.0, 0.0))
    # at vehicle time 20.2: aircraft at 53 m, obstacle centre at 200 - 101 = 99 m
    assert truth(100.2, 0.0) == pytest.approx(99.0 - 10.0 - 53.0, abs=0.05)


# ---------------------------------------------------------------------------- the world


def test_a_world_file_gives_circles_about_home():
    circles = parse_world({"obstacles": [{"e": 1, "n": 300, "r": 10},
                                         {"e": -40, "n": 600.5, "r": 5, "ve": 2, "vn": -1}]})
    assert circles == (Circle(1.0, 300.0, 10.0), Circle(-40.0, 600.5, 5.0, 2.0, -1.0))
    assert parse_world({"obstacles": []}) == ()


@pytest.mark.parametrize(("doc", "needle"), [
    ([1, 2], "a mapping with one key"),
    ({"obstacle": []}, "a mapping with one key"),
    ({"obstacles": {"e": 1}}, "must be a list"),
    ({"obstacles": [3]}, "obstacles[0]: expected a mapping"),
    ({"obstacles": [{"e": 1, "n": 2}]}, "missing r"),
    ({"obstacles": [{"e": 1, "n": 2, "r": 3, "x": 4}]}, "unknown key x"),
    ({"obstacles": [{"e": 1, "n": 2, "r": 0}]}, "r must be > 0"),
    ({"obstacles": [{"e": "a", "n": 2, "r": 1}]}, "e (east, m) must be a finite number"),
    ({"obstacles": [{"e": 1, "n": float("nan"), "r": 1}]}, "n (north, m) must be a finite"),
])
def test_a_bad_world_is_one_clear_error(doc, needle):
    with pytest.raises(WorldFileError) as err:
        parse_world(doc, "w.yaml")
    assert needle in str(err.value) and str(err.value).startswith("w.yaml")


# ---------------------------------------------------------------------------- radars on slcan


def test_a_t79_served_on_slcan_is_read_by_the_companion_driver(tmp_path):
    layout = {"sensors": [{"id": "radar0", "kind": "radar", "range_m": 120, "fov_deg": 50,
                           "accuracy_m": 0.22, "rate_hz": 20,
                           "transport": {"kind": "can", "protocol": "t79",
                                         "interface": "socketcan", "channel": "can0"}}]}
    obstacle = Circle(x=10.0, y=60.0, radius=5.0)  # north-north-east of home
    pose = Pose(0.0, 0.0, 0.0, math.pi / 2)  # at home, heading north

    served = ServedLayout(parse_config(layout), obstacles_of((obstacle,)), lambda _t: pose,
                          tmp_path / "dev", np.random.default_rng(3))
    try:
        doc = served.companion_doc(layout)
        tr = doc["sensors"][0]["transport"]
        assert tr["interface"] == "slcan" and Path(tr["channel"]).is_symlink()
        driver = T79Driver.from_sensors(parse_config(doc).sensors)
        driver.open()
        try:
            scans, end = [], time.monotonic() + 10.0
            while len(scans) < 5 and time.monotonic() < end:
                scans += [s for s in driver.step(0.1) if np.isfinite(s.ranges_m).any()]
        finally:
            driver.close()
    finally:
        served.close()
    assert len(scans) >= 5 and served.served[0].truth.calls >= 5
    true_range = math.hypot(10.0, 60.0) - 5.0
    true_bearing = math.atan2(60.0, 10.0) - math.pi / 2  # CCW from the boresight: right = -
    for s in scans:
        (i,) = np.flatnonzero(np.isfinite(s.ranges_m))
        assert s.ranges_m[i] == pytest.approx(true_range, abs=4 * 0.22 / 3 + 0.1)
        assert s.bearings_rad[i] == pytest.approx(true_bearing, abs=math.radians(3))
    assert not (tmp_path / "dev" / "can-radar0").exists()  # unlinked on close


# ---------------------------------------------------------------------------- bad input


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _write(path: Path, doc: object) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


LASER_LAYOUT = {"sensors": [{"id": "lw20", "kind": "laser"}]}


@pytest.mark.parametrize(("extra", "needle"), [
    (["--obstacle", "1,2"], "--obstacle '1,2': expected E,N,R"),
    (["--obstacle", "a,b,c"], "numbers expected"),
    (["--world", "missing.yaml"], "--world missing.yaml:"),
    (["--follow", "bogus:1"], "--follow 'bogus:1': expected udpin:HOST:PORT"),
    (["--companion-endpoint", "udp:x"], "--companion-endpoint 'udp:x': expected udpin:"),
    (["--world", "WORLD"], "obstacles[0]: missing r"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, extra, needle):
    layout = _write(tmp_path / "layout.yaml", LASER_LAYOUT)
    world = _write(tmp_path / "world.yaml", {"obstacles": [{"e": 1, "n": 2}]})
    argv = ["sensors", "--follow", "udpin:127.0.0.1:1", "--layout", str(layout),
            "--truth-log", str(tmp_path / "t.jsonl"), "--wait-s", "1",
            *[str(world) if a == "WORLD" else a for a in extra]]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err, err


@pytest.mark.parametrize(("layout", "needle"), [
    ({"sensors": []}, "the layout has no sensor"),
    ({"sensors": [{"id": "x", "kind": "laser",
                   "transport": {"kind": "serial", "port": "/dev/x", "protocol": "nope"}}]},
     "sensor x:"),
])
def test_a_layout_without_sensors_to_serve_is_refused(tmp_path, capsys, layout, needle):
    path = _write(tmp_path / "layout.yaml", layout)
    assert cli.main(["sensors", "--follow", "udpin:127.0.0.1:1", "--layout", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"sitl sensors: --layout {path}: ") and needle in err
    assert err.count("\n") == 1


def test_an_unreachable_vehicle_is_one_line_and_exit_2_with_nothing_left_behind(tmp_path):
    layout = _write(tmp_path / "layout.yaml", LASER_LAYOUT)
    dev = tmp_path / "dev"
    url = f"tcp:127.0.0.1:{_free_tcp_port()}"  # nobody listens: refused, retried, given up
    done = subprocess.run([str(BIN / "sitl"), "sensors", "--follow", url, "--layout",
                           str(layout), "--device-dir", str(dev), "--truth-log",
                           str(tmp_path / "t.jsonl"), "--wait-s", "1.5"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr == (f"sitl sensors: --follow {url}: no vehicle heard in 1.5 s "
                           f"([Errno 111] Connect call failed ('127.0.0.1', {url.rsplit(':')[-1]}))"
                           "\n"), done.stderr
    assert f"lw20 (laser) on {dev / 'lw20'}" in done.stdout  # it was served while waiting
    assert not (dev / "lw20").exists()


# ---------------------------------------------------------------------------- flights


def _min_clearance(records: list[dict]) -> float:
    return min(r["clearance_m"] for r in records)


def _read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.endswith("}")]


@pytest.mark.slow
def test_follow_serves_the_laser_from_sitl_autopilot_telemetry_and_the_companion_avoids(
        tmp_path):
    """``sitl autopilot`` (no sensors of its own), ``sitl sensors --follow`` on its GCS
    port serving the tier-3 laser, ``companion run`` on the follower's config: the
    encounter of tier 3, engaged and handed back, with the two truths agreeing."""
    companion_port, tap_port, gcs_port = free_udp_port(), free_udp_port(), free_udp_port()
    layout_path = EXAMPLES / "companion_lw20.yaml"  # as shipped: the follower rewrites it
    comp_cfg = tmp_path / "companion.yaml"
    follow_truth, sitl_truth = tmp_path / "follow.jsonl", tmp_path / "sitl.jsonl"
    logs = {n: tmp_path / f"{n}.log" for n in ("follow", "companion", "sitl")}
    tap = MavlinkTap(tap_port, companion_port)
    try:
        with child_process(follower_command(gcs_port, layout_path, tmp_path / "dev", comp_cfg,
                                            companion_port, follow_truth),
                           logs["follow"]) as follower:
            procs = {"follower": (follower, logs["follow"])}
            wait_until(comp_cfg.exists, 60.0, procs, "the follower's companion config")
            with child_process([str(BIN / "companion"), "run", "--config", str(comp_cfg)],
                               logs["companion"]) as comp:
                procs["companion"] = (comp, logs["companion"])
                wait_until(lambda: health_lines(logs["companion"]), 60.0, procs, "the companion")
                with child_process([str(BIN / "sitl"), "autopilot",
                                    "--mission", str(EXAMPLES / "north.waypoints"),
                                    "--companion", f"udp:127.0.0.1:{tap_port}",
                                    "--gcs", f"udp:127.0.0.1:{gcs_port}",
                                    "--obstacle", "300,0,10",  # N,E,R: its own truth's
                                    "--truth-log", str(sitl_truth)], logs["sitl"]) as sitl:
                    procs["sitl"] = (sitl, logs["sitl"])

                    def handed_back_and_past() -> bool:
                        recs = _read_jsonl(follow_truth) if follow_truth.exists() else []
                        modes = _collapse([r["vehicle"]["mode"] for r in recs])
                        health = health_lines(logs["companion"])
                        return modes[-3:] == [AUTO, GUIDED, AUTO] \
                            and recs[-1]["vehicle"]["north_m"] > 340.0 \
                            and health[-1][1]["hand_backs"] >= 1

                    wait_until(handed_back_and_past, 120.0, procs,
                               "the hand-back past the obstacle")
                    assert stop_process(comp) == 0, logs["companion"].read_text()[-3000:]
                assert sitl.returncode == 0
            assert stop_process(follower) == 0, logs["follow"].read_text()[-3000:]
    finally:
        tap.close()
    follow_log = logs["follow"].read_text()
    summary = json.loads(follow_log.splitlines()[-1])
    cfg = load_config(comp_cfg)
    assert cfg.sensors[0].transport.port == str(tmp_path / "dev" / "lw20")
    assert cfg.mavlink.endpoint == f"udpin:127.0.0.1:{companion_port}"
    assert not (tmp_path / "dev" / "lw20").exists()  # unlinked on SIGTERM

    # the follower's truth: AUTO -> GUIDED -> AUTO, never closer than R_s
    records = _read_jsonl(follow_truth)
    assert _collapse([r["vehicle"]["mode_name"] for r in records]) == ["AUTO", "GUIDED", "AUTO"]
    clearance = _min_clearance(records)
    assert clearance > cfg.avoidance.r_s_m, clearance
    assert all(r["obstacles"][0]["clearance_m"] == r["clearance_m"] for r in records)
    # ... and it is the vehicle's own: the SITL's truth, at the same times, agrees
    sitl_records = {round(r["t"], 2): r for r in _read_jsonl(sitl_truth)}
    pairs = [(r, sitl_records[round(r["t"], 2)]) for r in records
             if round(r["t"], 2) in sitl_records]
    assert len(pairs) > 100
    gap = max(math.hypot(a["vehicle"]["north_m"] - b["vehicle"]["north_m"],
                         a["vehicle"]["east_m"] - b["vehicle"]["east_m"]) for a, b in pairs)
    assert gap < 0.05, gap  # lat/lon in 1e-7 degrees: about a centimetre
    assert abs(min(b["clearance_m"] for _, b in pairs) - clearance) < 1.0

    # what was achieved: the asked-for pose rate, the laser polled at the driver's rate
    assert summary["origin"] == "HOME_POSITION"
    assert summary["acks"]["MAV_CMD_SET_MESSAGE_INTERVAL"] == "MAV_RESULT_ACCEPTED"
    for kind in ("GLOBAL_POSITION_INT", "ATTITUDE"):
        assert summary["rates_hz"][kind] >= 0.8 * summary["requested_hz"], summary
    assert summary["extrapolation_error_m_p99"] < 0.3, summary
    lw20 = summary["sensors"]["lw20"]
    poll_hz = 20.0  # the driver's MMI poll rate (examples/tier3: legacy d polling)
    assert 0.8 * poll_hz <= lw20["rate_hz"] <= 1.05 * poll_hz, lw20
    assert summary["extrapolated_ms_p50"] < 100.0 and summary["cpu_pct"] is not None

    # the companion's own account: one engagement, one hand-back, the driver healthy
    last = health_lines(logs["companion"])[-1][1]
    assert last["engagements"] == 1 and last["hand_backs"] == 1, last
    driver = last["drivers"]["lw20"]["lw20"]
    assert driver["malformed"] == 0 and driver["reconnects"] == 0, driver
    assert 0 < driver["no_return"] < driver["frames"]


# ---------------------------------------------------------------------------- ArduPilot

ARDUPILOT = os.environ.get("ARDUPILOT_SITL_BIN", "")
ARDUPILOT_REASON = ("ARDUPILOT_SITL_BIN is not set to an executable ArduPilot SITL "
                    "arduplane binary (e.g. ardupilot/build/sitl/bin/arduplane)")


def _ardupilot_defaults(binary: Path) -> Path | None:
    """plane.parm: ``ARDUPILOT_SITL_DEFAULTS``, else looked for in the binary's checkout."""
    if os.environ.get("ARDUPILOT_SITL_DEFAULTS"):
        return Path(os.environ["ARDUPILOT_SITL_DEFAULTS"])
    for root in binary.resolve().parents:
        for rel in ("Tools/autotest/models/plane.parm",
                    "Tools/autotest/default_params/plane.parm"):
            if (root / rel).is_file():
                return root / rel
    return None


def _upload(gcs, items: list[tuple[int, float, float, float, float]]) -> None:
    """A mission (command, param1, north m, east m, alt m above home) by MISSION_ITEM_INT."""
    gcs.mav.mission_count_send(gcs.target_system, gcs.target_component, len(items))
    end = time.monotonic() + 30.0
    while time.monotonic() < end:
        m = gcs.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                           blocking=True, timeout=2.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            assert m.type == mav.MAV_MISSION_ACCEPTED, m
            return
        command, p1, north, east, alt = items[m.seq]
        lat, lon = FRAME.ne_to_latlon(north, east)
        gcs.mav.mission_item_int_send(
            gcs.target_system, gcs.target_component, m.seq,
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1, p1, 0, 0, math.nan,
            round(lat * 1e7), round(lon * 1e7), alt)
    raise AssertionError("mission upload timed out")


@pytest.mark.slow
@pytest.mark.skipif(not (ARDUPILOT and os.access(ARDUPILOT, os.X_OK)), reason=ARDUPILOT_REASON)
def test_follow_against_ardupilot_sitl(tmp_path):
    """docs/companion.md's tier-3 encounter against ArduPilot's own SITL (docs/follow.md).

    ``arduplane --model plane`` waits for a client on tcp:5760 (SERIAL0); SERIAL1 and
    SERIAL2 are tcp:5762 and tcp:5763 (ArduPilot's "UARTs and the Console"). This test is
    the GCS on 5760 (mission, arm, AUTO), the companion is on 5762, the follower on 5763.
    ArduPlane takes off first (NAV_TAKEOFF), so the tier-3 legs are moved 1 km north.
    """
    from pymavlink import mavutil

    binary = Path(ARDUPILOT)
    cmd = [str(binary), "-w", "--model", "plane", "--speedup", "1", "-I0",
           "--home", f"{HOME[0]},{HOME[1]},0,0"]
    defaults = _ardupilot_defaults(binary)
    if defaults is not None:
        cmd += ["--defaults", str(defaults)]
    layout_path = EXAMPLES / "companion_lw20.yaml"
    comp_cfg, truth = tmp_path / "companion.yaml", tmp_path / "follow.jsonl"
    logs = {n: tmp_path / f"{n}.log" for n in ("arduplane", "follow", "companion")}
    obstacle_n = 1300.0
    with child_process(cmd, logs["arduplane"], cwd=tmp_path) as ap:  # its eeprom.bin, logs
        procs = {"arduplane": (ap, logs["arduplane"])}
        gcs = _connect(mavutil, "tcp:127.0.0.1:5760", ap)
        with child_process([str(BIN / "sitl"), "sensors", "--follow", "tcp:127.0.0.1:5763",
                       "--layout", str(layout_path), "--obstacle", f"0,{obstacle_n},10",
                       "--device-dir", str(tmp_path / "dev"), "--write-config", str(comp_cfg),
                       "--companion-endpoint", "tcp:127.0.0.1:5762",
                       "--truth-log", str(truth), "--wait-s", "120", "--json"],
                      logs["follow"]) as follower:
            procs["follower"] = (follower, logs["follow"])
            wait_until(comp_cfg.exists, 60.0, procs, "the follower's companion config")
            with child_process([str(BIN / "companion"), "run", "--config", str(comp_cfg)],
                               logs["companion"]) as comp:
                procs["companion"] = (comp, logs["companion"])
                wait_until(lambda: health_lines(logs["companion"]), 60.0, procs, "the companion")
                _upload(gcs, [(mav.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0),  # home
                              (mav.MAV_CMD_NAV_TAKEOFF, 15, 300, 0, 60),
                              (mav.MAV_CMD_NAV_WAYPOINT, 0, 1000, 0, 100),
                              (mav.MAV_CMD_NAV_WAYPOINT, 0, 1600, 0, 100),
                              (mav.MAV_CMD_NAV_WAYPOINT, 0, 2000, 0, 100)])
                _arm_auto(gcs)
                wait_until(lambda: truth.exists() and any(
                    r["vehicle"]["north_m"] > obstacle_n + 100 for r in _read_jsonl(truth)),
                    300.0, procs, "the aircraft past the obstacle")
                assert stop_process(comp) == 0
            assert stop_process(follower) == 0
        gcs.close()
    records = [r for r in _read_jsonl(truth) if r["vehicle"]["north_m"] > 900.0]
    assert _collapse([r["vehicle"]["mode_name"] for r in records])[:3] == \
        ["AUTO", "GUIDED", "AUTO"]
    assert _min_clearance(records) > 0.0
    summary = json.loads(logs["follow"].read_text().splitlines()[-1])
    assert summary["rates_hz"]["GLOBAL_POSITION_INT"] >= 0.8 * summary["requested_hz"]


def _connect(mavutil, url: str, proc: subprocess.Popen):
    """The test as arduplane's GCS on ``url`` (its port opens once it has booted)."""
    end = time.monotonic() + 60.0
    while True:
        assert proc.poll() is None, f"arduplane exited ({proc.returncode})"
        try:
            gcs = mavutil.mavlink_connection(url, source_system=255, retries=0)
            break
        except OSError:
            assert time.monotonic() < end, f"arduplane never opened {url}"
            time.sleep(1.0)
    assert gcs.wait_heartbeat(timeout=60.0) is not None, "no heartbeat from arduplane"
    gcs.mav.request_data_stream_send(gcs.target_system, gcs.target_component,
                                     mav.MAV_DATA_STREAM_ALL, 4, 1)
    return gcs


def _arm_auto(gcs) -> None:
    """Arm once the EKF allows it (retried), then AUTO."""
    end = time.monotonic() + 120.0
    while time.monotonic() < end:
        gcs.mav.command_long_send(gcs.target_system, gcs.target_component,
                                  mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
        if ack is not None and ack.command == mav.MAV_CMD_COMPONENT_ARM_DISARM \
                and ack.result == mav.MAV_RESULT_ACCEPTED:
            break
        time.sleep(2.0)
    else:
        raise AssertionError("arduplane would not arm in 120 s")
    gcs.mav.command_long_send(gcs.target_system, gcs.target_component,
                              mav.MAV_CMD_DO_SET_MODE, 0,
                              mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO, 0, 0, 0, 0, 0)
