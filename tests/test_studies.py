"""The studies over seeds (sitl/studies/): row keys, the majority rule, seeds batched as
lanes equal per-seed runs, the per-lane ω of E1, the profile, and the calibration's fit."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import load_config
from companion.errors import ConfigError
from sitl.cli import main
from sitl.fastsim.loop import SimSettings, run
from sitl.fastsim.world import build_world
from sitl.studies import calibrate as cal
from sitl.studies import e1_yaw_rate as e1
from sitl.studies.encounter import (
    encounter,
    fly,
    load_profile,
    outcome,
    seed_keys,
    study_config,
)

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "examples" / "study" / "profile.yaml"
OUTCOME_KEYS = {"d_min_m", "breach", "collision", "seeds", "breaches", "collisions"}


@pytest.fixture(scope="module")
def profile():
    return load_profile(PROFILE)


@settings(max_examples=40)
@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=15))
def test_outcome_counts_and_takes_the_majority(d):
    row = outcome(np.array(d), r_s=4.0, r_c=2.0)
    assert set(row) == OUTCOME_KEYS
    assert row["seeds"] == len(d)
    assert row["breaches"] == sum(x < 4.0 for x in d)
    assert row["collisions"] == sum(x < 2.0 for x in d)
    assert row["breach"] == (row["breaches"] > len(d) / 2)
    assert row["collision"] == (row["collisions"] > len(d) / 2)
    assert row["d_min_m"] == round(float(np.median(d)), 3)


def test_a_tie_is_no_majority():
    row = outcome(np.array([1.0, 1.0, 5.0, 5.0]), r_s=4.0, r_c=2.0)
    assert (row["breaches"], row["breach"], row["collisions"], row["collision"]) == \
        (2, False, 2, False)
    assert outcome(np.array([1.0, 1.0, 5.0]), 4.0, 2.0)["collision"] is True


def test_the_profile_holds_the_studys_given_values(profile):
    assert math.degrees(profile.airframe.max_yaw_rate_rad_s) == pytest.approx(168.0)
    assert profile.avoidance.alpha_pf == 0.7
    assert (profile.avoidance.r_c_m, profile.avoidance.r_s_m) == (0.0, 2.0)
    assert (profile.scoring.safety_margin_m, profile.scoring.uav_half_span_m) == (2.0, 0.0)
    cfg = study_config(profile, "e3_radar", speed=8.0, range_m=15.0)
    assert [s.id for s in cfg.sensors] == ["e3_radar"]
    assert cfg.sensors[0].range_m == 15.0 and cfg.airframe.speed_mps == 8.0
    # every comment line of a value says where it comes from
    text = PROFILE.read_text(encoding="utf-8")
    for line in text.splitlines():
        if ":" in line and not line.lstrip().startswith(("#", "-", "sensors", "airframe",
                                                          "avoidance", "fusion", "scoring",
                                                          "angular_step")):
            assert any(w in line for w in ("# given", "# calibrated", "# chosen")), line


def test_a_profile_without_the_studys_sensor_is_a_config_error(profile):
    with pytest.raises(ConfigError, match="a sensor with id e9_radar"):
        study_config(profile, "e9_radar")


def test_seeds_as_lanes_equal_per_seed_runs(profile):
    """Lane k of a batch of seeds is bit for bit the run of seed k alone."""
    cfg = study_config(profile, "e3_radar", speed=8.0, range_m=12.0)
    lane, t_max = encounter(8.0, 10.0, 0.0, 12.0)
    _, batch = fly(cfg, lane, t_max, 0.05, seed=3, seeds=2)
    keys = seed_keys(3, 2)
    for k in range(2):
        alone = run(build_world([lane]), cfg, [keys[k]], settings=SimSettings(t_max=t_max))
        assert alone.d_min[0, 0] == batch.d_min[k, 0]
    assert len(set(batch.d_min[:, 0].tolist())) > 1  # the seeds do differ


def test_e1_per_lane_yaw_rates_equal_runs_at_one_yaw_rate(profile):
    """E1 flies every speed at its own ω in one batch: each lane equals a run of that
    speed with ω_max set in the config."""
    cfg = study_config(profile, e1.SENSOR, range_m=15.0)  # a short encounter
    speeds, omegas = np.array([8.0, 15.0]), np.array([60.0, 200.0])
    probe = e1._fly(cfg, speeds, omegas, seed=1, seeds=1)
    t_max = max(encounter(float(v), float(v), 0.0, 15.0)[1] for v in speeds)
    for i, (v, w) in enumerate(zip(speeds, omegas, strict=True)):
        lane, _ = encounter(float(v), float(v), 0.0, 15.0)
        alone = run(build_world([lane]),
                    study_config(profile, e1.SENSOR, omega_dps=float(w), range_m=15.0),
                    seed_keys(1, 1), settings=SimSettings(dt=e1.DT, t_max=t_max))
        assert alone.d_min[0, 0] == probe.d_min[i, 0]
    assert probe.d_min[0, 0] != probe.d_min[1, 0]


class _Rates:
    """A fake E1: ω_min(V) = g(R_a, S_m) · V, NaN (R_s not kept) where g is None."""

    def __init__(self, table):
        self.table = table
        self.calls = 0

    def __call__(self, cfg, speeds, seeds, seed, tol):
        self.calls += 1
        g = self.table[(cfg.avoidance.r_a_m, cfg.avoidance.swirl_gain)]
        v = np.asarray(speeds, dtype=float)
        w = np.full(v.size, np.nan) if g is None else g * v
        return e1.YawRates(v, w, np.full(v.size, 5.0), 1)


def test_calibration_picks_the_grid_point_nearest_the_study(profile):
    fake = _Rates({(12.0, 4.0): 14.0, (12.0, 8.0): None, (14.0, 4.0): 10.5,
                   (14.0, 8.0): 8.0})
    points = cal.calibrate(profile, (8.0, 15.0), (12.0, 14.0), (4.0, 8.0), (90.0,), seeds=2,
                           evaluate=fake)
    assert fake.calls == 4
    assert (points[0].r_a_m, points[0].swirl_gain) == (14.0, 4.0)  # 10.5 is nearest 11
    assert points[-1].sse == math.inf  # a field that breaches at any ω is never the fit
    rep = cal.report(points, (8.0, 15.0), 2, cal.TARGET_SLOPE)
    assert rep["slope_dps_per_mps"] == pytest.approx(10.5)
    assert rep["intercept_dps"] == pytest.approx(0.0, abs=1e-9)
    assert [r["residual_dps"] for r in rep["rows"]] == [-4.0, -7.5]


def test_calibrate_command_writes_a_profile_with_the_fit(capsys, tmp_path, monkeypatch):
    fake = _Rates({(12.0, 8.0): 9.0, (13.0, 8.0): 11.2, (20.0, 8.0): 4.0})
    monkeypatch.setattr(e1, "min_yaw_rates", fake)
    monkeypatch.setattr(cal, "save_e1", lambda *a, **k: None)
    argv = ["calibrate", "e1", "--profile", str(PROFILE), "--r-a", "12,13,20", "--swirl", "8",
            "--speeds", "8,15", "--json", "--out", str(tmp_path)]
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert (d["profile"], d["seed"]) == (str(PROFILE), 1)
    assert d["fitted"] == {"r_a_m": 13.0, "swirl_gain": 8.0, "cutoff_deg": 90.0}
    assert len(d["grid"]) == 3 and d["grid"][0]["sse"] <= d["grid"][1]["sse"]
    written = load_config(tmp_path / "e1" / "profile.yaml")
    assert (written.avoidance.r_a_m, written.avoidance.swirl_gain) == (13.0, 8.0)
    assert json.loads((tmp_path / "e1" / "calibration.json").read_text())["fitted"] == \
        d["fitted"]


def test_calibrate_command_fails_when_no_grid_point_keeps_r_s(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(e1, "min_yaw_rates", _Rates({(5.0, 8.0): None}))
    assert main(["calibrate", "e1", "--profile", str(PROFILE), "--r-a", "5", "--swirl", "8",
                 "--out", str(tmp_path)]) == 1
    assert not (tmp_path / "e1" / "profile.yaml").exists()


def test_e3_rows_over_seeds(capsys, tmp_path):
    assert main(["study", "e3", "--profile", str(PROFILE), "--ranges", "10", "--seeds", "2",
                 "--json", "--out", str(tmp_path)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert (d["profile"], d["seed"], d["seeds"]) == (str(PROFILE), 3, 2)
    (row,) = d["rows"]
    assert set(row) == {"range_m", *OUTCOME_KEYS} and row["seeds"] == 2
    assert (tmp_path / "e3" / "e3_range.png").stat().st_size > 0


@pytest.mark.slow
def test_e1_e4_rows_over_seeds(capsys, tmp_path):
    assert main(["study", "e1", "--profile", str(PROFILE), "--speeds", "8,15", "--tol", "40",
                 "--seeds", "3", "--json", "--out", str(tmp_path)]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert all(set(r) == {"speed_mps", "min_yaw_rate_dps", "roll_deg", *OUTCOME_KEYS}
               for r in rows)
    assert all(r["breach"] is False for r in rows if math.isfinite(r["min_yaw_rate_dps"]))
    assert (tmp_path / "e1" / "e1_yaw_rate.png").stat().st_size > 0
    assert main(["study", "e4", "--profile", str(PROFILE), "--fovs", "0,70", "--seeds", "2",
                 "--json", "--out", str(tmp_path)]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["fov_deg"] for r in rows] == [0.0, 70.0]
    assert all(set(r) == {"fov_deg", *OUTCOME_KEYS} for r in rows)


@pytest.mark.slow
def test_e2_reports_both_readings_per_conversion(capsys, tmp_path):
    assert main(["study", "e2", "--profile", str(PROFILE), "--runs", "4", "--scans", "30",
                 "--json", "--out", str(tmp_path)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [r["matrix"] for r in d["rows"]] == ["unbiased", "standard", "debiased", "identity"]
    assert d["sigma_bearing_deg"] == pytest.approx(math.degrees(math.atan(0.22 / 50) / 3),
                                                   abs=1e-5)
    for r in d["rows"]:
        # the error averaged over runs cannot exceed the RMS over runs × scans
        assert 0.0 <= r["rms_x_avg_m"] <= r["rms_x_m"] + 1e-12
        assert 0.0 <= r["rms_y_avg_m"] <= r["rms_y_m"] + 1e-12


@pytest.mark.slow
def test_calibration_on_a_tiny_real_grid_fits_the_best_point(profile):
    """A real E1 on two grid points: the one the study's 11 °/s per m/s picks is the one
    with the smaller SSE of its own ω_min, and the R_a = 20 m, S_m = 2 field is not it."""
    points = cal.calibrate(profile, (8.0, 15.0), (13.0, 20.0), (2.0, 12.0), (90.0,),
                           seeds=2, tol_dps=8.0)
    v = np.array([8.0, 15.0])
    for p in points:
        assert p.sse == cal.sse(v, np.array(p.omega_min_dps), cal.TARGET_SLOPE)
    assert points[0].sse == min(p.sse for p in points)
    assert (points[0].r_a_m, points[0].swirl_gain) != (20.0, 2.0)
