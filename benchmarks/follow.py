"""The follower's cost and fidelity: ``sitl sensors --follow`` serving a layout to the app.

Three processes on the wall clock, as docs/follow.md runs them: ``sitl sensors --follow``
on ``sitl autopilot``'s GCS port (serving the layout on ptys / slcan ptys, the obstacle of
``examples/follow/world.yaml``), ``companion run`` on the follower's written config, and
``sitl autopilot`` flying the tier-3 mission (``examples/tier3/north.waypoints``) past the
obstacle for ``--seconds``. The default layout is ``benchmarks/onboard.py``'s sensors
(two LW20/C on LWNX streaming at 388 Hz, a T-79 at 90 Hz) with the tier-3 margins;
``--layout FILE`` takes any other.

Figures: the follower's own ``--json`` summary (pose rates achieved, the arrival spread
above the least-delayed message, the pose's carry-forward at the samples, each device's
sample rate, ``cpu_pct``), its CPU read from ``/proc`` as a check (``cpu_pct_proc``), the
companion's engagements and hand-backs, the modes seen and the closest approach in the
follower's truth log, and the load average.

Usage: ``python benchmarks/follow.py [--seconds 45] [--layout FILE] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml
from report import emit

from sitl.processes import (
    BIN,
    REPO,
    child_process,
    cpu_s,
    follower_command,
    free_udp_port,
    health_lines,
    wait_until,
)

HEAVY = {
    "airframe": {"speed_mps": 15, "max_yaw_rate_dps": 20, "max_roll_deg": 45},
    "sensors": [
        {"id": "laser_l", "kind": "laser", "mount_yaw_deg": 5, "range_m": 100, "rate_hz": 388,
         "transport": {"kind": "serial", "port": "-", "protocol": "lwnx"}},
        {"id": "laser_r", "kind": "laser", "mount_yaw_deg": -5, "range_m": 100,
         "rate_hz": 388, "transport": {"kind": "serial", "port": "-", "protocol": "lwnx"}},
        {"id": "radar", "kind": "radar", "range_m": 120, "fov_deg": 50, "accuracy_m": 0.22,
         "rate_hz": 90, "transport": {"kind": "can", "protocol": "t79"}},
    ],
    "fusion": {"delete_after_s": 10},
    "avoidance": {"r_c_m": 8, "r_s_m": 15, "r_a_m": 80, "look_ahead_s": 10},
    "mavlink": {"guidance_rate_hz": 10, "hand_back_s": 3},
}


def measure(seconds: float, layout: Path, tmp: Path) -> dict[str, Any]:
    companion_port, gcs_port = free_udp_port(), free_udp_port()
    comp_cfg, truth = tmp / "companion.yaml", tmp / "follow.jsonl"
    logs = {n: tmp / f"{n}.log" for n in ("follow", "companion", "sitl")}
    with child_process(follower_command(gcs_port, layout, tmp / "dev", comp_cfg, companion_port,
                                        truth), logs["follow"]) as follower:
        procs = {"follower": (follower, logs["follow"])}
        wait_until(comp_cfg.exists, 90.0, procs, "the follower's config")
        with child_process([str(BIN / "companion"), "run", "--config", str(comp_cfg)],
                           logs["companion"]) as comp:
            procs["companion"] = (comp, logs["companion"])
            wait_until(lambda: health_lines(logs["companion"]), 90.0, procs, "the companion")
            with child_process([str(BIN / "sitl"), "autopilot", "--mission",
                                str(REPO / "examples/tier3/north.waypoints"),
                                "--gcs", f"udp:127.0.0.1:{gcs_port}",
                                "--companion", f"udp:127.0.0.1:{companion_port}",
                                "--truth-log", str(tmp / "sitl.jsonl")], logs["sitl"]) as sitl:
                procs["sitl"] = (sitl, logs["sitl"])
                cpu0, wall0 = cpu_s(follower.pid), time.monotonic()
                end = wall0 + seconds
                wait_until(lambda: time.monotonic() > end, seconds + 5.0, procs, "the flight")
                cpu_pct_proc = 100.0 * (cpu_s(follower.pid) - cpu0) / (time.monotonic() - wall0)
                # the follower first: once the vehicle is gone its frozen pose would count
                follower.send_signal(signal.SIGTERM)
                follower.wait(15.0)
        health = health_lines(logs["companion"])[-1][1]
    summary = json.loads(logs["follow"].read_text().splitlines()[-1])
    records = [json.loads(line) for line in truth.read_text().splitlines()]
    modes = [r["vehicle"]["mode_name"] for r in records]
    summary.pop("link", None)
    return summary | {
        "cpu_pct_proc": round(cpu_pct_proc, 1),
        "modes": [m for i, m in enumerate(modes) if i == 0 or modes[i - 1] != m],
        "clearance_m": min(r["clearance_m"] for r in records),
        "engagements": health["engagements"], "hand_backs": health["hand_backs"],
        "load": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=45.0, help="flight time")
    p.add_argument("--layout", type=Path, help="layout (default: the onboard benchmark's)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-follow-") as d:
        tmp = Path(d)
        layout = args.layout
        if layout is None:
            layout = tmp / "layout.yaml"
            layout.write_text(yaml.safe_dump(HEAVY))
        out = measure(args.seconds, layout, tmp)
    emit(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
