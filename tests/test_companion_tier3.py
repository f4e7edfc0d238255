"""Tier 3: the companion as deployed, its LW20/C driver on a pty, flying the real-time SITL.

Three parts, as on the bench (docs/companion.md "Tier 3"): ``sitl autopilot`` (its own
process: JSBSim + the emulated ArduPlane on the wall clock, hosting the LW20/C emulator
whose ranges are ray-cast from the vehicle's true pose, ``sitl/mavsim/lw20_truth.py``),
``companion run --config FILE`` (its own process: the asyncio app with the real LW20
driver on that pty and MAVLink over UDP), and this test between them as a UDP relay
that parses every byte either way. The flight is the straight AUTO mission of
``examples/tier3`` with a 10 m obstacle on its second leg, about 45 s at real time.

Why not ``--speedup``: the emulator could follow any clock, but the companion runs on
its own wall clock (guidance dt, the turn-rate limit, ego extrapolation), so a faster
vehicle would not be the aircraft it thinks it steers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.config import Config, load_config
from companion.drivers.lw20.driver import LW20Settings
from companion.link.commands import AUTO, GUIDED
from sitl.mavsim.relay import MavlinkRelay
from sitl.processes import (
    BIN,
    REPO,
    child_process,
    free_udp_port,
    health_lines,
    stop_process,
    wait_until,
)

EXAMPLES = REPO / "examples" / "tier3"
OBSTACLE = "300,0,10"  # N,E,R m: on the 150 -> 600 m leg of north.waypoints
NEXT_WP_SEQ = 3  # MISSION_CURRENT once waypoint 2 (600 m north, past the obstacle) is reached
START_TIMEOUT_S = 60.0  # a loaded 2-core machine imports numpy/pymavlink/JSBSim slowly
FLIGHT_TIMEOUT_S = 120.0  # the flight itself takes ~40 s (both within pytest's 300 s)


class MavlinkTap(MavlinkRelay):
    """The relay (sitl/mavsim/relay.py), keeping what the companion sent and the vehicle's
    MISSION_CURRENT sequence."""

    def __init__(self, listen_port: int, companion_port: int) -> None:
        self.sent: list[mav.MAVLink_message] = []  # every message the companion sent
        self.bad_up = 0
        self.mission_seqs: list[int] = []  # the vehicle's MISSION_CURRENT.seq, on change
        super().__init__(listen_port, companion_port)

    def on_message(self, downlink: bool, m: mav.MAVLink_message, t: float) -> None:
        if downlink:
            if m.get_type() == "MISSION_CURRENT" and (
                    not self.mission_seqs or self.mission_seqs[-1] != m.seq):
                self.mission_seqs.append(m.seq)
        elif m.get_type() == "BAD_DATA":
            self.bad_up += 1
        else:
            self.sent.append(m)


def _collapse(values: list[int]) -> list[int]:
    return [v for i, v in enumerate(values) if i == 0 or values[i - 1] != v]


def autopilot_command(companion_port: int, gcs_port: int, truth: Path, pty: Path,
                      layout: Path) -> list[str]:
    """``sitl autopilot`` flying the example mission at OBSTACLE, its LW20/C on ``pty``."""
    return [str(BIN / "sitl"), "autopilot", "--mission", str(EXAMPLES / "north.waypoints"),
            "--companion", f"udp:127.0.0.1:{companion_port}",
            "--gcs", f"udp:127.0.0.1:{gcs_port}", "--obstacle", OBSTACLE,
            "--truth-log", str(truth), "--lw20-pty", str(pty), "--layout", str(layout)]


def _config(tmp_path: Path, companion_port: int, pty: Path) -> tuple[Path, Config]:
    """The example config with this run's pty and UDP port."""
    doc = yaml.safe_load((EXAMPLES / "companion_lw20.yaml").read_text())
    doc["sensors"][0]["transport"]["port"] = str(pty)
    doc["mavlink"]["endpoint"] = f"udpin:127.0.0.1:{companion_port}"
    path = tmp_path / "companion.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path, load_config(path)


@pytest.mark.slow
def test_deployed_companion_with_its_lw20_driver_avoids_the_obstacle_in_real_time(tmp_path):
    companion_port, tap_port, gcs_port = free_udp_port(), free_udp_port(), free_udp_port()
    pty = tmp_path / "ttyLW20"
    cfg_path, cfg = _config(tmp_path, companion_port, pty)
    truth = tmp_path / "truth.jsonl"
    comp_log, sitl_log = tmp_path / "companion.log", tmp_path / "sitl.log"
    tap = MavlinkTap(tap_port, companion_port)
    try:
        with child_process([str(BIN / "companion"), "run", "--config", str(cfg_path)],
                      comp_log) as comp:
            procs = {"companion": (comp, comp_log)}
            wait_until(lambda: health_lines(comp_log), START_TIMEOUT_S, procs, "the companion")
            with child_process(autopilot_command(tap_port, gcs_port, truth, pty, cfg_path),
                               sitl_log) as sitl:
                procs["sitl"] = (sitl, sitl_log)
                wait_until(lambda: tap.mission_seqs and tap.mission_seqs[-1] >= NEXT_WP_SEQ,
                      START_TIMEOUT_S + FLIGHT_TIMEOUT_S, procs, "the next waypoint")
                assert stop_process(comp) == 0, comp_log.read_text()[-3000:]
            assert sitl.returncode == 0 and "stopped at" in sitl_log.read_text()
    finally:
        tap.close()
    assert not pty.exists()  # the emulator removed its link

    # the vehicle's truth: AUTO -> GUIDED -> AUTO, clear of the obstacle by more than R_s
    records = [json.loads(line) for line in truth.read_text().splitlines()]
    assert _collapse([r["vehicle"]["mode"] for r in records]) == [AUTO, GUIDED, AUTO]
    clearance = min(r["clearance_m"] for r in records)
    assert clearance > cfg.avoidance.r_s_m, clearance
    assert tap.mission_seqs[-1] == NEXT_WP_SEQ and records[-1]["vehicle"]["north_m"] > 500.0

    # on the wire: GUIDED then AUTO asked for, courses in range, nothing non-finite
    assert tap.bad_up == 0
    heartbeats = [m for m in tap.sent if m.get_type() == "HEARTBEAT"]
    assert len(heartbeats) >= 0.8 * records[-1]["t"]  # 1 Hz for the whole flight
    for m in tap.sent:
        for name in m.get_fieldnames():
            v = getattr(m, name)
            for x in (v if isinstance(v, list) else [v]):
                assert not (isinstance(x, float) and not math.isfinite(x)), (m, name)
    commands = [m for m in tap.sent if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")]
    set_modes = [int(m.param2) for m in commands if m.command == mav.MAV_CMD_DO_SET_MODE]
    assert _collapse(set_modes) == [GUIDED, AUTO]
    heads = [m for m in commands if m.command == mav.MAV_CMD_GUIDED_CHANGE_HEADING]
    assert heads and all(0.0 <= m.param2 < 360.0 and m.param1 == 0 for m in heads)

    # the companion's own account: one engagement, one hand-back, the driver healthy
    lines = health_lines(comp_log)
    last = lines[-1][1]
    assert last["engagements"] == 1 and last["hand_backs"] == 1, last
    assert last["bad_guidance_records"] == 0 and last["refusals"] == {}
    assert any(h["phase"] == "engaged" and h["failsafe"] == [] for _, h in lines)
    lw20 = last["drivers"]["lw20"]["lw20"]  # {driver: {sensor id: counters}}
    assert lw20["malformed"] == 0 and lw20["dropped"] == 0 and lw20["reconnects"] == 0, lw20
    assert lw20["out_of_range"] == 0
    assert 0 < lw20["no_return"] < lw20["frames"]  # open sky, and the obstacle in the beam
    settings = LW20Settings.from_sensor(cfg.sensors[0])
    assert settings.mmi_mode == "legacy"  # polled with `d`, as ArduPilot does: poll_hz
    active = [(t, h["drivers"]["lw20"]["lw20"]) for t, h in lines
              if h["drivers"]["lw20"]["lw20"]["frames"]]
    (t0, first), (t1, final) = active[0], active[-1]
    assert t1 - t0 > 30.0
    mean_rate = (final["frames"] - first["frames"]) / (t1 - t0)
    assert 0.8 * settings.poll_hz <= mean_rate <= 1.05 * settings.poll_hz, mean_rate
    assert all(d["rate_hz"] >= 0.6 * settings.poll_hz for _, d in active[1:]), active
