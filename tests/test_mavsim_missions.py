"""Mission files: QGroundControl .plan and QGC WPL 110, and their errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sitl.mavsim.missions import MissionFileError, load_mission, parse_plan, parse_wpl

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "missions"


def test_example_plan_and_waypoint_file_describe_the_same_mission():
    plan = load_mission(EXAMPLES / "square.plan")
    wpl = load_mission(EXAMPLES / "square.waypoints")
    assert len(plan) == len(wpl) == 6
    for a, b in zip(plan, wpl, strict=True):
        assert (a.command, a.frame, a.x, a.y, a.z) == (b.command, b.frame, b.x, b.y, b.z)
    jump = plan[-1]
    assert jump.command == 177 and jump.param1 == 1.0  # doJumpId 1 -> seq 1


def test_plan_jump_targets_are_translated_from_do_jump_ids():
    doc = json.loads((EXAMPLES / "square.plan").read_text())
    items = doc["mission"]["items"]
    for i, it in enumerate(items[:-1]):
        it["doJumpId"] = 10 + i
    items[-1]["params"][0] = 12  # the third waypoint
    assert parse_plan(json.dumps(doc))[-1].param1 == 3.0


@pytest.mark.parametrize("text, fragment", [
    ("QGC WPL 120\n", "first line must be 'QGC WPL 110'"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\n", "expected 12 columns"),
    ("QGC WPL 110\n1\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", "sequence number 1, expected 0"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t95\t2\t3\t1\n", "latitude 95.0 outside"),
    ("QGC WPL 110\n0\t1\t0\t99999\t0\t0\t0\t0\t1\t2\t3\t1\n", "unknown MAV_CMD 99999"),
    ("QGC WPL 110\n0\t1\t0\t16\tx\t0\t0\t0\t1\t2\t3\t1\n", "line 2: expected a number"),
])
def test_bad_waypoint_files_fail_with_a_clear_message(text, fragment):
    with pytest.raises(MissionFileError, match=fragment.replace("(", r"\(")):
        parse_wpl(text, "m.waypoints")


@pytest.mark.parametrize("change, fragment", [
    (lambda d: d.update(fileType="Fence"), "fileType must be 'Plan'"),
    (lambda d: d["mission"].pop("plannedHomePosition"), "plannedHomePosition"),
    (lambda d: d["mission"]["items"][0].update(type="ComplexItem"), r"items\[0\]: type"),
    (lambda d: d["mission"]["items"][1]["params"].pop(), r"items\[1\]: params must be"),
    (lambda d: d["mission"]["items"][-1]["params"].__setitem__(0, 99), "doJumpId 99"),
])
def test_bad_plans_fail_with_a_clear_message(change, fragment):
    doc = json.loads((EXAMPLES / "square.plan").read_text())
    change(doc)
    with pytest.raises(MissionFileError, match=fragment):
        parse_plan(json.dumps(doc), "m.plan")


def test_unknown_file_kind_is_refused(tmp_path):
    p = tmp_path / "mission.txt"
    p.write_text("hello")
    with pytest.raises(MissionFileError, match="not a mission file"):
        load_mission(p)
    with pytest.raises(MissionFileError, match="cannot read"):
        load_mission(tmp_path / "missing.plan")


_coord = st.floats(-89.0, 89.0, allow_nan=False)
_param = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


@given(st.lists(st.tuples(_coord, _coord, _param, _param, st.sampled_from([16, 17, 19, 177])),
                min_size=1, max_size=8))
def test_waypoint_text_round_trips_to_deg_e7(rows):
    lines = ["QGC WPL 110"]
    for seq, (lat, lon, alt, p1, cmd) in enumerate(rows):
        lines.append(f"{seq}\t0\t3\t{cmd}\t{p1!r}\t0\t0\t0\t{lat!r}\t{lon!r}\t{alt!r}\t1")
    items = parse_wpl("\n".join(lines))
    assert len(items) == len(rows)
    for it, (lat, lon, alt, p1, cmd) in zip(items, rows, strict=True):
        assert it.command == cmd and it.param1 == p1 and it.z == alt
        assert abs(it.x - lat * 1e7) <= 0.5 and abs(it.y - lon * 1e7) <= 0.5
