"""``sitl fly``: one tier-2 flight from the command line, and its refusals of bad input."""

from __future__ import annotations

import json

import pytest

from sitl.cli import main
from sitl.fly import InputError, parse_obstacle

RESULT_KEYS = {"clearance_m", "engagements", "hand_backs", "modes", "collision", "layout",
               "seed", "wall_s", "sim_s"}


def _refused(capsys, argv: list[str]) -> str:
    assert main(["fly", *argv]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sitl fly: "), captured.err
    assert "Traceback" not in captured.err and captured.out == ""
    return lines[0]


def test_a_missing_layout_file_is_one_line(capsys, tmp_path):
    line = _refused(capsys, ["--layout", str(tmp_path / "nope.yaml"), "--out", str(tmp_path)])
    assert "no such file" in line and "nope.yaml" in line


@pytest.mark.parametrize("text", ["1,2", "a,b,c", "0,600,-1", "0,600,10,1", "0,nan,10", ""])
def test_a_malformed_obstacle_is_one_line(capsys, tmp_path, layouts, text):
    line = _refused(capsys, ["--layout", str(layouts / "tier2_radar.yaml"),
                             "--obstacle", text, "--out", str(tmp_path)])
    assert "--obstacle" in line and "E,N,R" in line


def test_obstacles_are_east_north_radius():
    c = parse_obstacle("30,600,10,1.5,-2")
    assert (c.x, c.y, c.radius, c.vx, c.vy) == (30.0, 600.0, 10.0, 1.5, -2.0)
    with pytest.raises(InputError):
        parse_obstacle("30,600,0")


@pytest.mark.parametrize(("sensors", "says"), [
    ("sensors: []\n", "no sensor"),
    ("sensors:\n  - {id: r, kind: radar, transport: {kind: serial, port: /dev/x}}\n",
     "cannot use protocol 'mmi'"),
    ("sensors:\n  - {id: r, kind: radar, transport: {kind: can, protocol: bogus}}\n",
     "no driver for protocol 'bogus'"),
])
def test_a_layout_without_a_sensor_it_can_fly_is_one_line(capsys, tmp_path, sensors, says):
    layout = tmp_path / "layout.yaml"
    layout.write_text(sensors, encoding="utf-8")
    line = _refused(capsys, ["--layout", str(layout), "--out", str(tmp_path)])
    assert says in line, line


def test_bad_yaml_mission_and_seconds_are_one_line(capsys, tmp_path, layouts):
    bad = tmp_path / "bad.yaml"
    bad.write_text("sensors: [\n", encoding="utf-8")
    assert "layout" in _refused(capsys, ["--layout", str(bad)])
    radar = str(layouts / "tier2_radar.yaml")
    assert "--mission" in _refused(capsys, ["--layout", radar, "--mission",
                                            str(tmp_path / "none.waypoints")])
    assert "--seconds" in _refused(capsys, ["--layout", radar, "--seconds", "-1"])


@pytest.mark.slow
def test_fly_the_tier2_layout_round_an_obstacle(capsys, tmp_path, layouts):
    out = tmp_path / "fly"
    layout = layouts / "tier2_radar.yaml"
    assert main(["fly", "--layout", str(layout), "--obstacle", "0,600,10", "--seconds", "60",
                 "--seed", "3", "--json", "--out", str(out)]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(result) == RESULT_KEYS
    assert result["modes"][:3] == ["AUTO", "GUIDED", "AUTO"]
    assert result["engagements"] == 1 and result["hand_backs"] == 1
    assert result["clearance_m"] > 15.0 and result["collision"] is False  # R_s of the layout
    assert result["seed"] == 3 and result["layout"] == str(layout)
    assert result["sim_s"] == pytest.approx(60.0) and 0 < result["wall_s"] < result["sim_s"]
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    records = [json.loads(line) for line in (out / "truth.jsonl").read_text().splitlines()]
    assert len(records) >= 480  # ~10 Hz on the 50 Hz autopilot ticks
    assert min(r["clearance_m"] for r in records) > 15.0
    assert records[-1]["vehicle"]["north_m"] > 700.0  # past the obstacle
