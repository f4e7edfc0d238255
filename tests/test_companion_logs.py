"""The flight logs of ``companion run --log-dir``: tlog, steps, tracks, decisions, health.

An in-process flight (``record_flight``: the scripted ArduPlane of
tests/companion_helpers.py flying north at 12 m/s at an obstacle the LW20/C sees, its
readings decoded from a raw capture by the real driver) is recorded the way the app
records it: each message in and out, each step. tests/test_companion_replay.py replays
the same flight.
"""

from __future__ import annotations

import json
import logging
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.app import CompanionApp, health_line
from companion.cli import main
from companion.config import Config, parse_config
from companion.core import CompanionCore
from companion.drivers.capture import CaptureWriter, read_capture
from companion.link.gcs import Events, TextQueue
from companion.logs.recorder import (
    CAPTURES,
    DECISIONS,
    STEPS,
    TLOG,
    TRACKS,
    Recorder,
    event_of,
    run_directory,
)
from companion.logs.tables import DECISION_COLUMNS, STEP_COLUMNS, TRACK_COLUMNS, cell, read_table
from companion.logs.tlog import RECEIVED, SENT, TlogWriter, read_tlog
from companion.replay import DECISIONS_COMPARED, decode_capture
from tests.companion_helpers import AP, ArduPilotLike, engaging, fly, items

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
OFFSET = 1.7e9  # a tlog's clock: the monotonic one shifted to the Unix epoch
LAYOUT = {"sensors": [{"id": "lw20", "kind": "laser", "range_m": 100.0, "rate_hz": 10.0,
                       "transport": {"kind": "serial", "port": "/dev/ttyLW20",
                                     "protocol": "mmi"}}],
          "avoidance": {"r_c_m": 8.0, "r_s_m": 15.0, "r_a_m": 80.0, "look_ahead_s": 10.0},
          "mavlink": {"hand_back_s": 3.0}}  # the zones of examples/tier3: a laser sees late
OBSTACLE_NORTH_M, OBSTACLE_R_M = 150.0, 5.0
SPEED_MPS = 12.0  # ArduPilotLike's
TURN_S = 1e-3  # a request's answer arrives this much later


def _packed(m: mav.MAVLink_message) -> mav.MAVLink_message:
    """``m`` with its wire bytes, as the link hands a received message over."""
    m.pack(mav.MAVLink(None, srcSystem=m.get_srcSystem(), srcComponent=m.get_srcComponent()))
    return m


def lw20_capture(path: Path, seconds: float) -> None:
    """The LW20/C's legacy replies (a bare number, 0.00 = no return) at 10 Hz while the
    aircraft flies north at 12 m/s at a round obstacle, as its driver would record them."""
    with CaptureWriter(path) as cap:
        for k in range(int(seconds * 10)):
            t = 0.05 + 0.1 * k
            gap = OBSTACLE_NORTH_M - SPEED_MPS * t - OBSTACLE_R_M
            value = gap + 0.01 * (k % 3) if 0.5 < gap < 100.0 else 0.0
            cap.serial(t, "rx", f"{value:.2f}\r\n".encode())


def record_flight(parent: Path, seconds: float = 20.0) -> tuple[Path, Config, CompanionCore]:
    """Record the module docstring's flight into a run directory under ``parent``."""
    cfg = parse_config(LAYOUT)
    run = run_directory(parent)
    lw20_capture(run / CAPTURES / "lw20.jsonl", seconds)
    from companion.app import build_drivers

    (driver,) = build_drivers(cfg).values()
    measurements = decode_capture(driver, read_capture(run / CAPTURES / "lw20.jsonl"))
    core = CompanionCore(cfg)
    rec = Recorder(run, core, yaml.safe_dump(LAYOUT), capture=True, unix_offset_s=OFFSET)
    ap = ArduPilotLike(items((150.0, 600.0, 900.0)))

    def deliver(msgs: list[mav.MAVLink_message], t: float) -> None:
        while msgs:  # each turn-around takes the link TURN_S, as no real link is instant
            replies = []
            for m in msgs:
                rec.received(_packed(m), t)
                out = core.on_message(m, t)
                for r in out:
                    rec.sent(r, t)
                replies += ap.answer(out)
            msgs, t = replies, t + TURN_S

    t, i = 0.0, 0
    while t < seconds - 1e-9:
        deliver(ap.telemetry(t), t)
        while i < len(measurements) and measurements[i].t <= t:
            core.on_measurement(measurements[i], measurements[i].t)
            i += 1
        out = core.step(t)
        for m in out:
            rec.sent(m, t)
        rec.step(t)
        deliver(ap.answer(out), t + TURN_S)
        t = round(t + 0.1, 9)
    rec.close()
    return run, cfg, core


def test_a_recorded_flight_logs_every_step_track_and_decision(tmp_path):
    run, cfg, core = record_flight(tmp_path)
    steps = read_table(run / STEPS)
    assert len(steps) == 200 and list(steps[0]) == [*STEP_COLUMNS, "looks_lw20"]
    looks = [int(r["looks_lw20"]) for r in steps]  # the 10 Hz laser, one look per step
    assert looks == sorted(looks) and looks[-1] == core.inbox.looks()["lw20"] == 199  # to 19.9 s
    phases = [r["phase"] for r in steps]
    assert "engaged" in phases and phases[-1] == "monitor"
    # each engagement and hand-back the core counted is one decision row, at its step
    decisions = read_table(run / DECISIONS)
    assert list(decisions[0]) == list(DECISION_COLUMNS)
    events = [r["event"] for r in decisions]
    assert events.count("engage") == core.counts["engagements"] >= 1
    assert events.count("hand_back") == core.counts["hand_backs"] >= 1
    engage = next(r for r in decisions if r["event"] == "engage")
    assert engage["text"].startswith("engage trk ") and engage["phase"] == "engaging"
    step_times = {r["t_s"] for r in steps}
    assert all(r["t_s"] in step_times for r in decisions)
    # the tracks: the obstacle, seen by the laser, where it stands (east 0, its surface)
    tracks = read_table(run / TRACKS)
    assert tracks and list(tracks[0]) == list(TRACK_COLUMNS)
    assert {r["sensors"] for r in tracks} == {"lw20"}
    north = np.array([float(r["y_m"]) for r in tracks])
    assert abs(np.median(north) - OBSTACLE_NORTH_M) < OBSTACLE_R_M
    assert all(float(r[c]) > 0.0 for r in tracks for c in ("var_x_m2", "var_y_m2"))
    counted = sum(int(r["tracks"]) for r in steps)
    assert counted == len(tracks)
    # the tlog: both directions, each at a step's or an arrival's time
    entries = read_tlog(run / TLOG, OFFSET)
    received = [e for e in entries if e.link == RECEIVED]
    sent = [e for e in entries if e.link == SENT]
    assert {e.msg.get_type() for e in received} >= {"HEARTBEAT", "GLOBAL_POSITION_INT",
                                                    "MISSION_ITEM_INT", "COMMAND_ACK"}
    modes = [int(e.msg.param2) for e in sent if e.msg.get_type() == "COMMAND_LONG"
             and e.msg.command == mav.MAV_CMD_DO_SET_MODE]
    assert modes[:2] == [mav.PLANE_MODE_GUIDED, mav.PLANE_MODE_AUTO]
    assert all(e.msg.get_srcSystem() == cfg.mavlink.source_system for e in sent)
    assert all(e.msg.get_srcSystem() == AP[0] for e in received)


def test_mavlogdump_reads_the_tlog_and_its_link_bits_split_the_directions(tmp_path):
    path = tmp_path / "x.tlog"
    w = TlogWriter(path, OFFSET)
    packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING,
                                       mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 10, 4, 3)
    text = mav.MAVLink_statustext_message(4, b"CA: engage")
    w.write(10.0, hb.pack(packer), RECEIVED)
    w.write(10.5, text.pack(packer), SENT)
    w.close()
    dump = subprocess.run([str(BIN / "mavlogdump.py"), "--link", str(SENT), str(path)],
                          capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0, dump.stderr
    assert "STATUSTEXT" in dump.stdout and "HEARTBEAT" not in dump.stdout
    stamp = dump.stdout.split(": STATUSTEXT")[0].strip().splitlines()[-1]
    assert stamp.startswith("2023-11-14")  # 1.7e9 + 10.5 s, local time of a UTC-ish date


def test_signed_frames_are_logged_whole_and_read_back(tmp_path):
    signer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key, signer.signing.sign_outgoing = bytes(range(32)), True
    signer.signing.timestamp = 1
    frame = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING,
                                          mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 10, 4, 3
                                          ).pack(signer)
    assert frame[2] & mav.MAVLINK_IFLAG_SIGNED  # the signature is part of what is logged
    w = TlogWriter(tmp_path / "s.tlog", OFFSET)
    w.write(1.0, frame, RECEIVED)
    w.close()
    (entry,) = read_tlog(tmp_path / "s.tlog", OFFSET)
    assert entry.msg.get_type() == "HEARTBEAT" and bytes(entry.msg.get_msgbuf()) == frame


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 1e6), min_size=1, max_size=20),
       st.floats(1.0e9, 2.0e9), st.sampled_from([RECEIVED, SENT]))
def test_tlog_times_come_back_on_the_monotonic_clock_to_4_us(tmp_path_factory, times,
                                                              offset, link):
    path = tmp_path_factory.mktemp("tlog") / "t.tlog"
    w = TlogWriter(path, offset)
    packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    for t in times:
        w.write(t, mav.MAVLink_system_time_message(0, 0).pack(packer), link)
    w.close()
    back = read_tlog(path, offset)
    assert [e.link for e in back] == [link] * len(times)
    assert all(abs(e.t - t) <= 4.5e-6 for e, t in zip(back, times, strict=True))


def test_each_decision_text_of_the_events_has_its_event():
    queue = TextQueue(per_s=100.0, burst=16)
    heard: list[tuple[int, str]] = []
    queue.listener = lambda sev, text: heard.append((sev, text))
    ev = Events()
    counts = dict.fromkeys(("engagements", "hand_backs", "failsafe_hand_backs", "overridden",
                            "engage_give_ups"), 0)
    expected = {"engagements": "engage", "hand_backs": "hand_back",
                "failsafe_hand_backs": "failsafe_hand_back", "overridden": "declined",
                "engage_give_ups": "give_up"}
    ev.observe(queue, 0.0, sensors=1, reasons=[], suspect=[], counts=counts, refused={},
               threat=None)
    for t, (name, event) in enumerate(expected.items(), start=1):
        counts = {**counts, name: counts[name] + 1}
        if name == "failsafe_hand_backs":
            counts["hand_backs"] += 1  # a failsafe hand-back is a hand-back too
        reasons = ["no ego state"] if name == "failsafe_hand_backs" else []
        heard.clear()
        ev.observe(queue, float(t), sensors=1, reasons=reasons, suspect=[], counts=counts,
                   refused={}, threat=None)
        got = [event_of(sev, text, reasons, []) for sev, text in heard]
        assert event in got, (name, heard)
        assert "hand_back" not in got or name == "hand_backs", (name, heard)


def test_csv_cells_write_unknown_as_empty_and_flags_as_digits():
    assert [cell(v) for v in (None, math.nan, math.inf, True, False, 1.23456789, "a", 3)] \
        == ["", "", "", 1, 0, 1.234568, "a", 3]


def test_a_failing_log_never_stops_the_companion(tmp_path, caplog):
    core = CompanionCore(parse_config(LAYOUT))
    rec = Recorder(tmp_path / "run", core, "{}\n")
    rec.tlog.close()  # the card pulled: every write fails from now on
    hb = _packed(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING,
                                               mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 10, 4, 3))
    with caplog.at_level(logging.ERROR, logger="companion.logs"):
        rec.received(hb, 1.0)
        for msg in core.step(1.0):
            rec.sent(msg, 1.0)
        rec.step(1.0)
    assert rec.failed
    assert len([r for r in caplog.records if "recording stopped" in r.getMessage()]) == 1


def test_every_health_line_key_is_documented_in_docs_logs():
    doc = (REPO / "docs" / "logs.md").read_text()
    section = doc.split("## Health lines", 1)[1].split("\n## ", 1)[0]
    documented = set(re.findall(r"^\| `([a-z_0-9]+)`", section, flags=re.M))
    app = CompanionApp(parse_config(LAYOUT), drivers={})
    line = health_line(app.health(5.0))
    health = json.loads(line.partition(" ")[2],
                        parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    assert set(health) <= documented, sorted(set(health) - documented)
    assert documented - set(health) <= {"link"}  # only once the link runs


def test_capture_without_a_log_dir_is_refused_in_one_line(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(LAYOUT))
    assert main(["run", "--config", str(cfg), "--capture"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--log-dir" in err


def test_run_with_capture_attaches_a_capture_to_every_driver(tmp_path):
    from companion.app import start_recorder

    layout = {**LAYOUT, "sensors": [*LAYOUT["sensors"], {
        "id": "t79-0", "kind": "radar", "transport": {
            "kind": "can", "protocol": "t79", "interface": "virtual", "channel": "x",
            "radar_id": 0}}]}
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text(yaml.safe_dump(layout))
    app = CompanionApp(parse_config(layout))
    rec = start_recorder(app, str(tmp_path / "logs"), str(cfg_file), capture=True)
    laser, radar = app.drivers["lw20"], app.drivers["t79@virtual:x"]
    assert laser.capture is not None and radar.link.capture is not None
    laser.capture.serial(1.0, "rx", b"1.00\r\n")
    rec.close()
    assert (rec.dir / "config.yaml").read_text() == cfg_file.read_text()
    assert json.loads((rec.dir / "meta.json").read_text())["captures"] is True
    assert [r.data for r in read_capture(rec.dir / CAPTURES / "lw20.jsonl")] == [b"1.00\r\n"]
    assert (rec.dir / CAPTURES / "t79@virtual:x.jsonl").exists()


def test_a_stop_while_engaged_is_a_decision_of_its_own(tmp_path, monkeypatch):
    """The hand-back a clean stop sends (``CompanionCore.shutdown``) comes after the last
    step; ``texts_at`` writes it, as ``stop_hand_back``, which replay does not compare."""
    _threat, ap, core, t = engaging(monkeypatch)
    rec = Recorder(tmp_path / "run", core, "{}\n")
    t = fly(ap, core, t, t + 2.0)
    rec.step(t)
    ap.answer(core.shutdown(t + 0.05))
    rec.texts_at(t + 0.05)
    rec.close()
    rows = read_table(tmp_path / "run" / DECISIONS)
    assert rows[-1]["event"] == "stop_hand_back" and float(rows[-1]["t_s"]) == t + 0.05
    assert "stop_hand_back" not in DECISIONS_COMPARED
