"""``companion replay``: a recorded flight flown again through ``CompanionCore``.

The slow test records a tier-3 flight (the deployed ``companion run --log-dir --capture``
with its LW20/C driver on a pty against ``sitl autopilot``, as tests/test_companion_tier3.py
flies it), replays it as fast as possible and checks that the replay decides what the
flight decided (engage and hand-back within one guidance step) and tracks what it
tracked. The fast tests cover the refusals and the timeline's pieces.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest

from companion.cli import main
from companion.logs.recorder import CAPTURES, META, TLOG, run_directory
from companion.logs.tables import read_table
from companion.replay import compare_decisions, find_run, load_recording, replay
from sitl.processes import (
    BIN,
    REPO,
    child_process,
    free_udp_port,
    stop_process,
    wait_until,
)
from tests.test_companion_logs import record_flight
from tests.test_companion_tier3 import (
    FLIGHT_TIMEOUT_S,
    START_TIMEOUT_S,
    _config,
    autopilot_command,
)

PAST_OBSTACLE_NORTH_M = 560.0  # well past the obstacle (300 m) and the hand-back


def _last_north(truth: Path) -> float:
    lines = truth.read_text().split("\n")[:-1] if truth.exists() else []
    return json.loads(lines[-1])["vehicle"]["north_m"] if lines else -math.inf


@pytest.mark.slow
def test_a_recorded_tier3_flight_replays_to_the_same_decisions_and_tracks(tmp_path):
    companion_port, gcs_port = free_udp_port(), free_udp_port()
    pty = tmp_path / "ttyLW20"
    cfg_path, cfg = _config(tmp_path, companion_port, pty)
    truth, logs = tmp_path / "truth.jsonl", tmp_path / "logs"
    comp_log, sitl_log = tmp_path / "companion.log", tmp_path / "sitl.log"
    with child_process([str(BIN / "companion"), "run", "--config", str(cfg_path),
                   "--log-dir", str(logs), "--capture"], comp_log) as comp:
        procs = {"companion": (comp, comp_log)}
        wait_until(lambda: "health" in comp_log.read_text(), START_TIMEOUT_S, procs,
                   "the companion")
        with child_process(autopilot_command(companion_port, gcs_port, truth, pty, cfg_path),
                      sitl_log) as sitl:
            procs["sitl"] = (sitl, sitl_log)
            wait_until(lambda: _last_north(truth) > PAST_OBSTACLE_NORTH_M,
                  START_TIMEOUT_S + FLIGHT_TIMEOUT_S, procs, "the flight past the obstacle")
            assert stop_process(comp) == 0, comp_log.read_text()[-3000:]

    run = find_run(logs)
    recorded = read_table(run / "decisions.csv")
    events = [r["event"] for r in recorded]
    assert events.count("engage") == 1 and events.count("hand_back") == 1, recorded
    assert (run / CAPTURES / "lw20.jsonl").stat().st_size > 0

    out = tmp_path / "replay"
    done = subprocess.run([str(BIN / "companion"), "replay", str(logs), "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "decisions reproduced" in done.stdout

    period = 1.0 / cfg.mavlink.guidance_rate_hz
    rec = load_recording(run)
    again = [(float(r["t_s"]), r["event"]) for r in read_table(out / "decisions.csv")
             if r["event"] in ("engage", "hand_back")]
    flown = [(t, e) for t, e in rec.decisions if e in ("engage", "hand_back")]
    assert [e for _, e in again] == [e for _, e in flown] == ["engage", "hand_back"]
    assert all(abs(ta - tb) <= period + 1e-6 for (ta, _), (tb, _) in zip(flown, again,
                                                                          strict=True))
    # the same tracks: the same rows at the same steps, the same positions to 1 mm (the
    # tlog keeps arrival times to 4 µs: the ego extrapolation moves by < 0.1 mm)
    flown_tracks = {(r["t_s"], r["track_id"]): r for r in read_table(run / "tracks.csv")}
    again_tracks = {(r["t_s"], r["track_id"]): r for r in read_table(out / "tracks.csv")}
    assert flown_tracks and flown_tracks.keys() == again_tracks.keys()
    for k, a in flown_tracks.items():
        b = again_tracks[k]
        assert a["sensors"] == b["sensors"] == "lw20"
        assert math.hypot(float(a["x_m"]) - float(b["x_m"]),
                          float(a["y_m"]) - float(b["y_m"])) < 1e-3, (a, b)
    # the tlog is pymavlink's: mavlogdump reads it
    dump = subprocess.run([str(BIN / "mavlogdump.py"), "--types", "HEARTBEAT",
                           str(run / TLOG)], capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0 and dump.stdout.count("HEARTBEAT") > 20, dump.stderr


def _tracks(path: Path) -> dict[tuple[str, str], tuple[float, float]]:
    return {(r["t_s"], r["track_id"]): (float(r["x_m"]), float(r["y_m"]))
            for r in read_table(path / "tracks.csv")}


@pytest.mark.slow
def test_an_in_process_recording_replays_to_the_same_decisions_and_tracks(tmp_path):
    run, cfg, _core = record_flight(tmp_path / "logs")
    rec = load_recording(tmp_path / "logs")
    assert rec.dir == run and len(rec.steps) == 200
    assert [e for _, e in rec.decisions][:2] == ["engage", "hand_back"]
    result = replay(rec, tmp_path / "replay")
    assert compare_decisions(rec.decisions, result.decisions,
                             1.0 / cfg.mavlink.guidance_rate_hz) == []
    assert result.measurements == len(read_capture_lines(run))
    flown, again = _tracks(run), _tracks(tmp_path / "replay")
    assert flown and flown.keys() == again.keys()
    assert max(math.dist(flown[k], again[k]) for k in flown) < 1e-3
    assert result.flight_s / result.wall_s > 1.0  # faster than real time


def read_capture_lines(run: Path) -> list[str]:
    return (run / CAPTURES / "lw20.jsonl").read_text().splitlines()


@pytest.mark.slow
def test_speed_paces_the_replay(tmp_path):
    record_flight(tmp_path / "logs", seconds=12.0)
    rec = load_recording(tmp_path / "logs")
    result = replay(rec, tmp_path / "replay", speed=10.0)
    assert result.wall_s >= 0.95 * result.flight_s / 10.0


def test_a_recording_without_its_capture_is_refused(tmp_path, capsys):
    run, _cfg, _core = record_flight(tmp_path / "logs", seconds=2.0)
    (run / CAPTURES / "lw20.jsonl").unlink()
    assert main(["replay", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no capture of driver lw20" in err and "--capture" in err


def test_bad_directories_are_one_line_and_exit_2(tmp_path, capsys):
    cases = {"missing": tmp_path / "nope", "empty": tmp_path / "empty"}
    cases["empty"].mkdir()
    no_tlog = run_directory(tmp_path / "logs")
    (no_tlog / META).write_text(json.dumps({"unix_offset_s": 0.0}))
    cases["no tlog"] = no_tlog
    for name, path in cases.items():
        assert main(["replay", str(path)]) == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("companion replay: error: "), err
        assert str(path) in err


def test_the_newest_run_of_a_log_dir_is_replayed(tmp_path):
    from datetime import UTC, datetime

    first = run_directory(tmp_path, datetime(2026, 1, 1, tzinfo=UTC))
    second = run_directory(tmp_path, datetime(2026, 1, 2, tzinfo=UTC))
    taken = run_directory(tmp_path, datetime(2026, 1, 2, tzinfo=UTC))
    for d in (first, second, taken):
        (d / META).write_text("{}")
    assert taken != second and taken.name.startswith(second.name)
    assert find_run(tmp_path) == taken
    assert find_run(first) == first


def test_decisions_compare_by_sequence_then_by_time():
    flown = [(10.0, "engage"), (20.0, "hand_back")]
    assert compare_decisions(flown, [(10.05, "engage"), (19.95, "hand_back")], 0.1) == []
    assert compare_decisions(flown, [(10.3, "engage"), (20.0, "hand_back")], 0.1)
    assert compare_decisions(flown, [(10.0, "engage")], 0.1)


def _scans(items) -> list[tuple]:
    """Scans as comparable tuples (a no-return NaN as None: NaN equals nothing)."""
    def plain(values) -> list[float | None]:
        return [None if math.isnan(v) else float(v) for v in values]
    return [(s.sensor_id, s.t, plain(s.ranges_m), plain(s.bearings_rad)) for s in items]


def test_a_t79_capture_decodes_through_the_replay_twin_to_the_flown_scans(tmp_path):
    from companion.drivers.capture import CaptureWriter, read_capture
    from companion.drivers.t79.driver import T79Driver
    from companion.replay import decode_capture
    from sitl.devices.t79_emulator import T79Emulator, TrueTarget
    from tests.can_helpers import LoopbackBus, radar_sensor

    sensors = [radar_sensor("t79-0", radar_id=0, protocol="t79")]
    path = tmp_path / "t79.jsonl"
    with LoopbackBus() as bus:
        bus.devices.append(T79Emulator(bus, lambda t: [TrueTarget(10.0 + t % 7, -0.3, -1.25)]))
        with CaptureWriter(path) as cap:
            live = T79Driver(sensors, bus=bus, clock=bus.clock, capture=cap)
            live.open()
            flown: list = []
            end = bus.clock() + 0.5
            while bus.clock() < end:
                flown += live.step(0.01)
    decoded = decode_capture(T79Driver.from_sensors(sensors), read_capture(path))
    assert len(flown) >= 9 and _scans(decoded) == _scans(flown)


def test_a_usharp_capture_decodes_through_the_replay_twin_to_the_flown_scans(tmp_path):
    from companion.drivers.capture import CaptureWriter, read_capture
    from companion.drivers.usharp.driver import UsharpDriver
    from companion.replay import decode_capture
    from sitl.devices.usharp_emulator import UsharpHubEmulator
    from tests.can_helpers import LoopbackBus, radar_sensor

    sensor = radar_sensor()
    path = tmp_path / "usharp.jsonl"
    with LoopbackBus() as bus:
        bus.devices.append(UsharpHubEmulator(bus, lambda t: {0: [12.0 + 5.0 * (t - 100.0)]},
                                             clock=bus.clock))
        with CaptureWriter(path) as cap:
            # as the app builds it (UsharpDriver.from_sensors), on the emulator's clock
            live = UsharpDriver(sensor, bus=bus, clock=bus.clock, capture=cap,
                                sleep=lambda _s: None)
            live.open()
            live.initialise()
            flown = [live.poll().scan for _ in range(5)]
    decoded = decode_capture(UsharpDriver.from_sensors([sensor]), read_capture(path))
    assert _scans(decoded[:5]) == _scans(flown)
    assert any(r is not None for s in _scans(flown) for r in s[2])  # targets, not only misses
