"""Real-time factor of the fast-time (tier-2) SITL: JSBSim + autopilot at 50 Hz + MAVLink.

Flies the example square mission in AUTO with a ground station and a companion attached
on in-memory links at the default telemetry rates; both links are drained every simulated
second, so the figure includes encoding and transport of every message. ``--decode`` also
parses everything on the client side (the clients' cost, not the vehicle's).

    python benchmarks/sitl_speed.py [--seconds 120] [--repeats 5] [--decode] [--json]

The machine is shared and noisy, so the flight is repeated and the median reported
(``realtime_factor``), with every run's figure in ``runs``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from report import emit

from sitl.mavsim.harness import Sitl, SitlConfig
from sitl.mavsim.missions import load_mission

PLAN = Path(__file__).resolve().parent.parent / "examples" / "missions" / "square.plan"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="simulated flight time")
    ap.add_argument("--decode", action="store_true", help="clients parse what they receive")
    ap.add_argument("--repeats", type=int, default=5, help="flights; the median is reported")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    runs = [_fly(args.seconds, args.decode) for _ in range(max(args.repeats, 1))]
    factors = [float(r["realtime_factor"]) for r in runs]
    median_run = sorted(runs, key=lambda r: float(r["realtime_factor"]))[len(runs) // 2]
    result = {**median_run, "runs": factors}
    emit(result, args.json)
    return 0


def _fly(seconds: float, decode: bool) -> dict[str, object]:
    """One flight of ``seconds`` simulated time; its real-time factor and traffic."""
    sitl = Sitl(SitlConfig(mission=tuple(load_mission(PLAN)), autopilot_hz=50.0))
    clients = [sitl.connect("gcs"), sitl.connect("companion")]
    chunk = 1.0
    received = n_bytes = 0
    wall0 = time.perf_counter()
    while sitl.t_s < seconds:
        sitl.advance(chunk)
        for c in clients:
            if decode:
                received += len(c.poll())
            else:
                n_bytes += len(c.transport.read())
    wall = time.perf_counter() - wall0
    return {"realtime_factor": round(sitl.t_s / wall, 1), "sim_seconds": round(sitl.t_s, 2),
            "wall_seconds": round(wall, 3), "bytes_sent": n_bytes,
            "messages_decoded": received,
            "autopilot_hz": 50.0, "physics_hz": sitl.config.physics_hz}


if __name__ == "__main__":
    raise SystemExit(main())
