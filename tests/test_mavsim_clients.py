"""Real third-party MAVLink clients against ``sitl autopilot`` on loopback (real time).

The vehicle runs as its own process, exactly as a user starts it; MAVSDK (PyPI ``mavsdk``,
the native binding with its bundled C++ library) and MAVProxy (PyPI ``mavproxy``) attach
over UDP like they would to ArduPlane SITL.
"""

from __future__ import annotations

import contextlib
import math
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil

REPO = Path(__file__).resolve().parent.parent
PLAN = REPO / "examples" / "missions" / "square.plan"
pytestmark = pytest.mark.slow


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def autopilot(gcs_port: int, companion_port: int, tmp_path: Path,
              *extra: str) -> Iterator[subprocess.Popen]:
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("sitl")), "autopilot",
         "--gcs", f"udp:127.0.0.1:{gcs_port}", "--companion", f"udp:127.0.0.1:{companion_port}",
         "--truth-log", str(tmp_path / "truth.jsonl"), *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield proc
    finally:
        proc.terminate()  # SIGTERM: the vehicle must shut down cleanly
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0, out
        assert "stopped at" in out


def _companion(port: int) -> mavutil.mavfile:
    link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1,
                                      source_component=191)
    assert link.wait_heartbeat(timeout=15) is not None
    return link


def _set_mode(link: mavutil.mavfile, mode: int) -> None:
    link.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                               mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode,
                               0, 0, 0, 0, 0)
    ack = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
    assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED


def _poll(fn, timeout_s: float = 10.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = fn()
        if value:
            return value
        time.sleep(0.2)
    return fn()


def _finite(value, field: str):
    """``value`` once MAVSDK has filled it (it reports NaN until the first message)."""
    return value if math.isfinite(getattr(value, field)) else None


def test_mavsdk_reads_telemetry_and_round_trips_a_mission(tmp_path):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    gcs, comp = _free_udp_port(), _free_udp_port()
    with autopilot(gcs, comp, tmp_path, "--mission", str(PLAN)):
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        sdk.add_any_connection(f"udpin://127.0.0.1:{gcs}")
        system = sdk.first_autopilot(15.0)
        assert system is not None
        tel = Telemetry(system)
        pos = _poll(lambda: _finite(tel.position(), "latitude_deg"))
        assert abs(pos.latitude_deg - 38.7369) < 0.01 and abs(pos.longitude_deg + 9.1395) < 0.01
        assert abs(pos.relative_altitude_m - 100.0) < 10.0
        att = _poll(lambda: _finite(tel.attitude_euler(), "roll_deg"))
        assert abs(att.roll_deg) < 60.0 and abs(att.pitch_deg) < 30.0
        assert _poll(lambda: tel.flight_mode() == FlightMode.MISSION)  # AUTO
        assert _poll(tel.armed)

        link = _companion(comp)
        _set_mode(link, 11)  # RTL, commanded by the companion; MAVSDK must see it
        assert _poll(lambda: tel.flight_mode() == FlightMode.RETURN_TO_LAUNCH)

        raw = MissionRaw(system)
        plan = raw.import_qgroundcontrol_mission(str(PLAN))  # MAVSDK's own .plan reader
        items = plan.mission_items
        assert len(items) == 6  # home + 4 waypoints + DO_JUMP
        for i, it in enumerate(items):
            it.z = 100.0 + 10.0 * i if it.command == 16 and i > 0 else it.z
        raw.upload_mission(items)
        back = raw.download_mission()
        assert [it.command for it in back] == [it.command for it in items]
        assert [it.x for it in back[1:]] == [it.x for it in items[1:]]
        assert [it.z for it in back[1:5]] == [110.0, 120.0, 130.0, 140.0]


def test_mavproxy_connects_non_interactively_and_sees_commanded_mode(tmp_path):
    gcs, comp, out = _free_udp_port(), _free_udp_port(), _free_udp_port()
    with autopilot(gcs, comp, tmp_path):
        mavproxy = subprocess.Popen(
            [str(Path(sys.executable).with_name("mavproxy.py")), f"--master=udp:127.0.0.1:{gcs}",
             f"--out=udp:127.0.0.1:{out}", "--non-interactive", "--no-state",
             "--cmd=set heartbeat 1"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            link = _companion(out)  # a client behind MAVProxy: its --out forwards to us
            assert link.messages["HEARTBEAT"].custom_mode == 12  # LOITER at start
            _set_mode(link, 15)  # GUIDED, commanded through MAVProxy
            hb = link.recv_match(type="HEARTBEAT", blocking=True, timeout=5,
                                 condition="HEARTBEAT.custom_mode==15")
            assert hb is not None
            time.sleep(3.0)
        finally:
            mavproxy.terminate()
            text, _ = mavproxy.communicate(timeout=10)
        assert "Mode LOITER" in text or "LOITER>" in text, text
        assert "Mode GUIDED" in text, text


def test_mavproxy_shows_and_sets_an_arduplane_parameter_that_the_vehicle_flies(tmp_path):
    """MAVProxy's own param module: it downloads the list (after its MAVFTP attempt times
    out), ``param show GUIDED_P`` prints ArduPlane's default 5000, ``param set`` changes it,
    and the vehicle itself (read back on the companion link) holds the new value."""
    gcs, comp = _free_udp_port(), _free_udp_port()
    with autopilot(gcs, comp, tmp_path):
        mavproxy = subprocess.Popen(
            [str(Path(sys.executable).with_name("mavproxy.py")), f"--master=udp:127.0.0.1:{gcs}",
             "--no-state"],
            cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        lines: list[str] = []
        threading.Thread(target=lambda: lines.extend(iter(mavproxy.stdout.readline, "")),
                         daemon=True).start()

        def said(pattern: str) -> bool:
            return any(re.search(pattern, line) for line in list(lines))

        def command(text: str) -> None:
            mavproxy.stdin.write(text + "\n")
            mavproxy.stdin.flush()

        try:
            assert _poll(lambda: said(r"Received \d+ parameters"), 90.0), lines
            command("param show GUIDED_P")
            assert _poll(lambda: said(r"GUIDED_P\s+5000"), 10.0), lines
            command("param set GUIDED_P 12000")
            time.sleep(1.0)
            command("param show GUIDED_P")
            assert _poll(lambda: said(r"GUIDED_P\s+12000"), 10.0), lines
            link = _companion(comp)
            link.mav.param_request_read_send(1, 1, b"GUIDED_P", -1)
            value = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
            assert value is not None and value.param_value == 12000.0
        finally:
            mavproxy.terminate()
            mavproxy.communicate(timeout=10)
