"""``python -m tools.results``: the studies' block of docs/results.md is replaced in place,
the rest of the file kept, and the calibration section says whether the committed
profile holds the fit."""

from __future__ import annotations

from pathlib import Path

from tools import results


def _cal(r_a: float) -> dict:
    return {"target_slope_dps_per_mps": 11.0, "speeds_mps": [8.0, 15.0], "seeds": 2,
            "fitted": {"r_a_m": r_a, "swirl_gain": 12.0, "cutoff_deg": 90.0}, "sse": 5.0,
            "rms_residual_dps": 1.58, "slope_dps_per_mps": 11.1, "intercept_dps": -0.5,
            "slope_through_origin_dps_per_mps": 11.0,
            "rows": [{"speed_mps": 8.0, "min_yaw_rate_dps": 87.0, "target_dps": 88.0,
                      "residual_dps": -1.0, "residual_fit_dps": 0.0, "d_free_m": 5.1}],
            "grid": [{"r_a_m": r_a, "swirl_gain": 12.0, "cutoff_deg": 90.0, "sse": 5.0},
                     {"r_a_m": 20.0, "swirl_gain": 12.0, "cutoff_deg": 90.0,
                      "sse": float("inf")}]}


def test_the_calibration_section_says_whether_the_profile_holds_the_fit():
    profile = {"avoidance": {"r_a_m": 13.0, "swirl_gain": 12.0, "cutoff_deg": 90.0}}
    held = "\n".join(results.calibration_md(_cal(13.0), "`cmd`", profile))
    assert "the committed profile holds these values" in held
    assert "| 20 | ∞ |" in held  # a grid point that breaches R_s at 360 °/s
    stale = "\n".join(results.calibration_md(_cal(14.0), "`cmd`", profile))
    assert "not the fit printed here" in stale


def test_write_replaces_only_the_block(tmp_path, monkeypatch, capsys):
    doc = tmp_path / "results.md"
    doc.write_text(f"# head\nkeep me\n{results.BEGIN}\nold\n{results.END}\ntail\n",
                   encoding="utf-8")
    monkeypatch.setattr(results, "markdown", lambda *a: f"{results.BEGIN}\nnew\n{results.END}\n")
    assert results.main(["--write", str(doc), "--only", "studies"]) == 0
    assert doc.read_text(encoding="utf-8") == \
        f"# head\nkeep me\n{results.BEGIN}\nnew\n{results.END}\ntail\n"
    plain = tmp_path / "plain.md"
    plain.write_text("# no block\n", encoding="utf-8")
    assert results.main(["--write", str(plain), "--only", "studies"]) == 2
    assert "has no" in capsys.readouterr().err
    assert plain.read_text(encoding="utf-8") == "# no block\n"


def test_both_blocks_are_replaced_and_the_text_between_kept(tmp_path, monkeypatch):
    doc = tmp_path / "results.md"
    doc.write_text(f"{results.BEGIN}\nold\n{results.END}\nmiddle\n{results.OPT_BEGIN}\n"
                   f"old\n{results.OPT_END}\n", encoding="utf-8")
    monkeypatch.setattr(results, "markdown", lambda *a: f"{results.BEGIN}\ns\n{results.END}\n")
    monkeypatch.setattr(results, "optimiser_markdown",
                        lambda *a: f"{results.OPT_BEGIN}\no\n{results.OPT_END}\n")
    assert results.main(["--write", str(doc)]) == 0
    assert doc.read_text(encoding="utf-8") == (f"{results.BEGIN}\ns\n{results.END}\nmiddle\n"
                                               f"{results.OPT_BEGIN}\no\n{results.OPT_END}\n")


def test_the_page_shows_each_figure_the_command_drew_linked_from_the_page(tmp_path: Path) -> None:
    figures = tmp_path / "out" / "study" / "e1"
    figures.mkdir(parents=True)
    for name in ("e1_yaw_rate.png", "e1_trajectories.png", "notes.txt"):
        (figures / name).write_bytes(b"")
    docs = tmp_path / "docs"
    docs.mkdir()
    assert results.figures_md(figures, docs) == [
        "![e1 trajectories](../out/study/e1/e1_trajectories.png) "
        "![e1 yaw rate](../out/study/e1/e1_yaw_rate.png)", ""]
    assert results.figures_md(tmp_path / "none", docs) == []
