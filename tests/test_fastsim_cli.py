"""The ``sitl`` fast-time commands, each run with reduced sizes: JSON keys, sane values,
figures written, bad input refused."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from companion.geometry import G
from sitl.cli import main
from sitl.studies.encounter import DEFAULT_PROFILE


def _json(capsys, argv):
    return _json_and_progress(capsys, argv)[0]


def _json_and_progress(capsys, argv):
    """The one JSON object on stdout, and the progress lines on stderr."""
    assert main(argv) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err.splitlines()


OUTCOME_KEYS = {"d_min_m", "breach", "collision", "seeds", "breaches", "collisions"}


def _outcome_rows_are_consistent(rows):
    """With an odd number of seeds the median run decides the majority."""
    for r in rows:
        assert r["d_min_m"] >= 0.0
        assert r["breach"] == (r["d_min_m"] < 4.0)  # R_s = 2 m radius + 2 m margin
        assert r["collision"] == (r["d_min_m"] < 2.0)


@pytest.mark.slow
def test_scenarios_json_and_plots(capsys, tmp_path, layouts):
    argv = ["scenarios", "--layout", str(layouts / "set_c.yaml"), "--n", "3", "--seed", "4",
            "--json", "--plot", str(tmp_path)]
    d = _json(capsys, argv)
    assert set(d) == {"layout", "seed", "placement", "metric", "failures", "close_calls", "n",
                      "success_rate"}
    assert (d["layout"], d["seed"], d["placement"]) == (argv[2], 4, "on_path")
    assert d["n"] == 3 and 0 <= d["failures"] <= d["close_calls"] <= 3
    assert d["success_rate"] == 1.0 - d["failures"] / 3
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "scenario_000.png", "scenario_001.png", "scenario_002.png"]
    assert _json(capsys, argv[:-2])["metric"] == d["metric"]  # same seed, same metric


def test_scenarios_refuses_a_bad_layout(capsys, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("sensors: [{kind: laser, range_m: -3}]\n")
    assert main(["scenarios", "--layout", str(bad), "--n", "2"]) == 2
    assert "sensors[0].range_m" in capsys.readouterr().err
    assert main(["scenarios", "--layout", str(tmp_path / "missing.yaml")]) == 2


@pytest.mark.slow
def test_study_e1_reduced(capsys, tmp_path):
    d, progress = _json_and_progress(capsys, ["study", "e1", "--speeds", "8,15", "--tol", "40",
                                              "--seeds", "3", "--json", "--out", str(tmp_path)])
    assert progress[0].startswith("sitl study e1: probe 2: 2 of 2 speeds, ω band ")
    assert progress[-1].startswith("sitl study e1: bisection done after ")
    rows = d["rows"]
    assert (d["profile"], d["seed"], d["seeds"]) == (str(DEFAULT_PROFILE), 1, 3)
    assert [r["speed_mps"] for r in rows] == [8.0, 15.0]
    for r in rows:
        assert set(r) == {"speed_mps", "min_yaw_rate_dps", "roll_deg", *OUTCOME_KEYS}
        w = math.radians(r["min_yaw_rate_dps"])
        assert 5.0 <= r["min_yaw_rate_dps"] <= 360.0
        assert r["roll_deg"] == round(math.degrees(math.atan(w * r["speed_mps"] / G)), 2)
    assert (tmp_path / "e1" / "e1_yaw_rate.png").stat().st_size > 0


@pytest.mark.slow
def test_study_e2_reduced(capsys, tmp_path):
    d = _json(capsys, ["study", "e2", "--runs", "6", "--scans", "40", "--json",
                       "--out", str(tmp_path)])
    assert (d["profile"], d["seed"]) == (str(DEFAULT_PROFILE), 2)
    rows = d["rows"]
    assert [r["matrix"] for r in rows] == ["unbiased", "standard", "debiased", "identity"]
    for r in rows:
        assert 0.0 < r["rms_x_m"] < 2.0 and 0.0 < r["rms_y_m"] < 2.0
    assert (tmp_path / "e2" / "e2_conversion.png").exists()


@pytest.mark.parametrize(("name", "flag", "key", "values", "figure"), [
    ("e3", "--ranges", "range_m", "8,120", "e3_range.png"),
    ("e4", "--fovs", "fov_deg", "0,70", "e4_fov.png"),
])
@pytest.mark.slow
def test_study_e3_e4_reduced(capsys, tmp_path, name, flag, key, values, figure):
    d = _json(capsys, ["study", name, flag, values, "--seeds", "3", "--json",
                       "--out", str(tmp_path)])
    assert d["profile"] == str(DEFAULT_PROFILE) and isinstance(d["seed"], int)
    rows = d["rows"]
    assert [r[key] for r in rows] == [float(v) for v in values.split(",")]
    assert all(set(r) == {key, *OUTCOME_KEYS} for r in rows)
    _outcome_rows_are_consistent(rows)
    # E3: seeing further never hurts here; E4: the wide LIDAR sees the crossing sooner.
    assert rows[1]["d_min_m"] > rows[0]["d_min_m"]
    assert (tmp_path / name / figure).exists()


@pytest.mark.slow
def test_landscape_reduced(capsys, tmp_path, layouts):
    d, progress = _json_and_progress(capsys, [
        "landscape", "--set", "a", "--layouts", str(layouts), "--n", "4", "--step", "35",
        "--json", "--out", str(tmp_path)])
    assert progress[0].startswith("sitl landscape: flying 3 β × 4 scenarios = 12 lanes")
    assert (d["layout"], d["seed"]) == (str(layouts / "set_a.yaml"), 1)
    assert [r["beta_deg"] for r in d["rows"]] == [0.0, 35.0, 70.0]
    assert all(r["n"] == 4 for r in d["rows"])
    assert len({r["metric"] for r in d["rows"]}) > 1  # β changes what the lasers see
    assert (tmp_path / "landscape_a.png").exists()


def test_landscape_reads_the_set_from_the_layouts_folder_it_is_given(capsys, tmp_path):
    """No layout is looked up inside the package: a folder without set_b.yaml is a
    one-line error (exit 2) naming the file it tried."""
    assert main(["landscape", "--set", "b", "--layouts", str(tmp_path), "--n", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sitl landscape: ") and "set_b.yaml" in err and err[-1] == "\n"


@pytest.mark.parametrize("missing", ["jsbsim", "matplotlib"])
def test_without_the_sitl_extra_the_command_says_so_in_one_line(missing):
    """The aircraft's base install has no JSBSim or matplotlib: ``sitl`` names the extra."""
    code = (f"import sys; sys.modules[{missing!r}] = None\n"
            "from sitl.cli import main; raise SystemExit(main(['scenarios', '--help']))")
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr == (f"sitl: {missing} is not installed; the simulator needs the [sitl] "
                           "extra (pip install 'fixedwing-avoid[sitl]')\n")
