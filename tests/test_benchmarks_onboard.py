"""benchmarks/onboard.py: its parts, and a short end-to-end run of the deployed app.

The 60 s figures are a benchmark (docs/companion.md "Onboard cost"); here a few seconds
check that every frame the emulators send is decoded, that an obstacle onset produces a
GUIDED command, and that the JSON has its keys.
"""

from __future__ import annotations

import os

import pytest

from benchmarks.onboard import (
    CLOSING_MPS,
    OBSTACLE_M,
    OBSTACLE_S,
    Obstacle,
    main,
    measure,
    write_wpl,
)
from benchmarks.soak import circuit_mission
from sitl.mavsim.missions import load_mission
from sitl.processes import cpu_s, rss_mb

KEYS = {"cpu_pct", "rss_mb", "frames_processed_share", "latency_ms_p50", "latency_ms_p99",
        "loop_jitter_ms_p99"}


def test_the_circuit_file_reads_back_as_the_mission(tmp_path):
    path = tmp_path / "c.waypoints"
    items = circuit_mission()
    write_wpl(path, items)
    back = load_mission(path)
    assert [m.command for m in back] == [m.command for m in items]
    assert [(m.x, m.y) for m in back[1:-1]] == [(m.x, m.y) for m in items[1:-1]]
    assert back[-1].param1 == 1 and back[-1].param2 == -1


def test_the_obstacle_appears_closes_and_goes():
    o = Obstacle(start=10.0)
    assert o.range_at(9.99) is None and o.range_at(10.0 + OBSTACLE_S) is None
    assert o.range_at(10.0) == OBSTACLE_M
    assert o.range_at(10.5) == pytest.approx(OBSTACLE_M - 0.5 * CLOSING_MPS)


def test_cpu_and_rss_of_this_process_are_read_from_proc():
    before = cpu_s(os.getpid())
    sum(i * i for i in range(200_000))
    assert cpu_s(os.getpid()) > before
    assert 10.0 < rss_mb(os.getpid()) < 10_000.0


def test_a_bad_duration_is_one_line_and_exit_2(capsys):
    assert main(["--seconds", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seconds" in err


@pytest.mark.slow
def test_the_deployed_app_decodes_every_frame_and_commands_on_an_onset(tmp_path):
    out = measure(12.0, 10.0, 3.0, tmp_path)
    assert out.keys() >= KEYS
    assert out["frames_processed_share"] == 1.0 and out["malformed"] == 0, out
    assert out["frames_sent"] > 12 * (2 * 388 + 90) * 0.5, out  # all three streamed
    assert out["onsets"] >= 1 and out["latency_ms_p50"] is not None, out
    assert 0.0 < out["cpu_pct"] < 200.0
