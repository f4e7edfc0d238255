"""``sitl plot``: a flight from a truth log or a companion log, in the shared plan view."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.cli import main
from sitl.plot import load_log, load_truth, mode_name
from tests.test_companion_logs import OBSTACLE_NORTH_M, record_flight

PNG = b"\x89PNG\r\n\x1a\n"
AUTO, GUIDED = mav.PLANE_MODE_AUTO, mav.PLANE_MODE_GUIDED


def _truth(path: Path) -> Path:
    """A truth log: north at 15 m/s, GUIDED from 10 s to 20 s, jinking east past a 10 m
    obstacle at 300 m north, whose clearance is least at 20 s."""
    with path.open("w") as fh:
        for k in range(300):
            t = 0.1 * k
            north, east = 15.0 * t, 20.0 * np.sin(np.pi * (t - 10.0) / 20.0) if 10 < t < 30 else 0.0
            clearance = float(np.hypot(east, north - 300.0) - 10.0)
            fh.write(json.dumps({
                "t": t, "vehicle": {"north_m": north, "east_m": east,
                                    "mode": GUIDED if 10.0 <= t < 20.0 else AUTO},
                "obstacles": [{"id": 0, "north_m": 300.0, "east_m": 0.0, "radius_m": 10.0}],
                "clearance_m": clearance}) + "\n")
    return path


def test_a_truth_log_is_drawn_with_its_modes_and_obstacle(tmp_path, capsys):
    truth = _truth(tmp_path / "truth.jsonl")
    flight = load_truth(truth)
    assert flight.modes[0] == "AUTO" and flight.modes[150] == "GUIDED"
    assert [m for i, m in enumerate(flight.modes) if i == 0 or flight.modes[i - 1] != m] \
        == ["AUTO", "GUIDED", "AUTO"]
    assert flight.obstacles == [(0.0, 300.0, 10.0, "obstacle 0")]
    out = tmp_path / "fig.png"
    assert main(["plot", str(truth), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert out.read_bytes()[:8] == PNG


@pytest.mark.slow
def test_a_companion_log_is_drawn_with_its_tracks_and_commanded_course(tmp_path):
    run, _cfg, _core = record_flight(tmp_path / "logs")
    flight = load_log(tmp_path / "logs")  # the newest run of a --log-dir
    assert flight.title == run.name and len(flight.east) > 100
    assert "GUIDED" in flight.modes and flight.modes[-1] == "AUTO"
    assert any(abs(n - OBSTACLE_NORTH_M) < 10.0 for _e, n, _r, _l in flight.obstacles)
    _east, north, course = flight.cmd
    assert course.size >= 1 and np.all((course >= 0.0) & (course < 360.0))
    # one arrow a second at most, each where the companion believed it was
    assert np.all(np.isin(north, np.asarray(flight.north)))
    out = tmp_path / "log.png"
    assert main(["plot", str(run), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG
    both = tmp_path / "both.png"
    assert main(["plot", str(_truth(tmp_path / "t.jsonl")), "--log", str(run),
                 "--out", str(both)]) == 0
    assert both.read_bytes()[:8] == PNG


def test_mode_names_are_arduplanes():
    assert (mode_name(AUTO), mode_name(GUIDED), mode_name(None)) == ("AUTO", "GUIDED",
                                                                      "unknown")


def test_bad_sources_are_one_line_and_exit_2(tmp_path, capsys):
    junk = tmp_path / "junk.jsonl"
    junk.write_text("{not json\n")
    empty_dir = tmp_path / "empty"
    empty_dir.mkdir()
    for source in (tmp_path / "nope.jsonl", junk, empty_dir):
        assert main(["plot", str(source), "--out", str(tmp_path / "x.png")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("sitl plot: error: "), err
        assert str(source) in err
    assert not (tmp_path / "x.png").exists()
