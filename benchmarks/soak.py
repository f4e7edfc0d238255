"""Soak: hours of tier-2 flight in fast time, an encounter every ~30 s, random faults.

Tier 2 (``sitl.inprocess.Flight``: JSBSim, the emulated ArduPlane, the device emulators
read by the companion's real drivers over in-memory transports, one simulated clock)
flies a square circuit of 2 km legs that a DO_JUMP repeats for ever. Every
``--encounter-s`` (30 s) of simulated time, on a straight leg, an obstacle is placed on
the path 170-260 m ahead of the aircraft: static, or (one in three) moving across the
path so that it reaches the path when the aircraft does. At random times (exponential
gaps, mean ``--fault-every-s`` 60 s, one fault at a time and 10 s to settle after it) a
fault of the fault matrix (``sitl.faults``, ``sitl faults``: sensor silent, stuck, noise
burst, serial garbage and unplug, CAN garbage and bus-off, MAVLink loss 2 s and 10 s,
autopilot reboot, GUIDED refused, a lost GUIDED ACK, a second vehicle) is injected with
``sitl.faults.inject`` for the table's duration, through the emulators, the link and the
emulated autopilot only. The pilot mode changes (``pilot_*``) are left out: the pilot's
mode stays, which would end the mission loop the soak needs.

Nothing escapes: every tick runs in ``try``; an exception is counted (``exceptions``,
with the first few in ``exception_samples``) and the soak goes on. A collision is an
encounter whose obstacle came within ``scoring.uav_half_span_m`` of the aircraft (the
true clearance, sampled every guidance tick); ``collisions_under_fault`` counts those
with a fault active during the encounter (a fault may leave no avoidance possible), and
``collision_samples`` lists each one (its start, moving or not, radius, clearance and the
faults active), so a collision without a fault can be looked at.

``rss_growth_mb``: resident set (``/proc/self/statm``) at the end minus after the warm-up
(the first 10 % of the run, at least one encounter). The harness's own records
(``Flight.outbox``, ``steps``, ``track``, the link tap's bytes, the emulators' ``sent``
logs) are trimmed every encounter, so the figure is the companion's, not the test
rig's. ``step_ms_p50/p99``: wall time of ``CompanionCore.step`` (perf_counter).

Usage: ``python benchmarks/soak.py [--hours 1] [--seed 1] [--fault-every-s 60] [--json]``;
``--hours 0.05`` is a quick run (3 simulated minutes). Tier 2 runs at ~5-12× real time
here (by the machine's load), so an hour takes 5-12 min of wall time.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav
from report import emit

from companion.config import Config, parse_config
from companion.link.frames import LocalFrame
from sitl.fastsim.world import Circle
from sitl.faults import FAULTS, applicable, inject
from sitl.inprocess import HOME, Flight, LW20Serial
from sitl.mavsim.missions import MissionItem, deg_e7, home_item

LEG_M = 2000.0
CIRCUIT = ((0.0, LEG_M), (LEG_M, LEG_M), (LEG_M, 0.0), (0.0, 0.0))  # (east, north) m
AHEAD_M = (170.0, 260.0)  # 11-17 s at 15 m/s: the radar (120 m) and R_a (60 m) have time
CLEAR_OF_CORNER_M = 450.0  # no encounter this close to the leg's end (the turn would miss it)
SLOTS = 2  # obstacle slots: this encounter's and the last one's (still behind us)
PARK = 1.0e6  # where an unused slot waits (invalid as well: no sensor sees it)
EXCEPTION_SAMPLES = 5
FAULT_SETTLE_S = 10.0  # after a fault ends, before the next may start

LAYOUT: dict[str, Any] = {
    # two LW20/C at +-10 deg and a forward T-79 radar, the onboard benchmark's sensors
    "airframe": {"speed_mps": 15, "max_yaw_rate_dps": 20, "max_roll_deg": 45},
    "sensors": [
        {"id": "laser_l", "kind": "laser", "mount_yaw_deg": 10, "range_m": 100},
        {"id": "laser_r", "kind": "laser", "mount_yaw_deg": -10, "range_m": 100},
        {"id": "radar", "kind": "radar", "range_m": 120, "fov_deg": 50, "accuracy_m": 0.22,
         "rate_hz": 20},
    ],
    "fusion": {"delete_after_s": 10},
    "avoidance": {"r_c_m": 8, "r_s_m": 15, "r_a_m": 60, "look_ahead_s": 10},
    "mavlink": {"guidance_rate_hz": 10, "hand_back_s": 3},
}


def circuit_mission() -> tuple[MissionItem, ...]:
    """Home, the four corners of the square, and a DO_JUMP back to the first for ever."""
    frame = LocalFrame(*HOME)
    items = [home_item(*HOME, 0.0)]
    for east, north in CIRCUIT:
        lat, lon = frame.ne_to_latlon(north, east)
        items.append(MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=deg_e7(lat),
                                 y=deg_e7(lon), z=100.0))
    items.append(MissionItem(command=mav.MAV_CMD_DO_JUMP, param1=1.0, param2=-1.0))
    return tuple(items)


def rss_mb() -> float:
    """This process's resident set in MB (``/proc/self/statm``, pages)."""
    with open("/proc/self/statm", encoding="ascii") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@dataclass
class Injected:
    """One injected fault: its matrix name and its window of simulated time."""

    kind: str
    start: float
    end: float


@dataclass
class Encounter:
    slot: int
    start: float
    moving: bool
    radius_m: float = 0.0
    min_clearance_m: float = math.inf
    under_fault: bool = False
    faults: set[str] = field(default_factory=set)


@dataclass
class Soak:
    """One soak: ``run()`` flies it and returns the figures."""

    sim_s: float
    seed: int = 1
    encounter_s: float = 30.0
    fault_every_s: float = 60.0  # mean gap between faults (exponential)
    cfg: Config = field(default_factory=lambda: parse_config(LAYOUT))
    faults: list[Injected] = field(default_factory=list)
    encounters: list[Encounter] = field(default_factory=list)
    exceptions: Counter[str] = field(default_factory=Counter)
    samples: list[str] = field(default_factory=list)
    step_s: list[float] = field(default_factory=list)
    fault_count: Counter[str] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        parked = tuple(Circle(PARK, PARK + 100.0 * k, 1.0) for k in range(SLOTS))
        self.flight = Flight(self.cfg, circuit_mission(), parked, seed=self.seed)
        self.world = self.flight.world
        self.world.valid[0, :] = False
        self.lw20s = [d for d in self.flight.devices if isinstance(d, LW20Serial)]
        self.names = [n for n, f in FAULTS.items()
                      if not n.startswith("pilot_") and applicable(self.flight, f)]
        core, timed = self.flight.core, self.flight.core.step

        def step(t: float) -> Any:
            t0 = time.perf_counter()
            out = timed(t)
            self.step_s.append(time.perf_counter() - t0)
            return out

        core.step = step  # type: ignore[method-assign]
        self.frame = LocalFrame(*HOME)
        self._next_encounter = min(self.encounter_s, 10.0)
        self._next_fault = self._fault_gap()
        self._slot = 0
        self._fault_end = -math.inf

    # ------------------------------------------------------------------ faults

    def _fault_gap(self) -> float:
        return float(self.rng.exponential(self.fault_every_s))

    def _inject(self, t: float) -> Injected:
        """One fault of the matrix, chosen at random, from ``t`` for the table's duration."""
        name = str(self.rng.choice(self.names))
        fault = inject(self.flight, name, t)
        self.fault_count[name] += 1
        f = Injected(name, t, t + fault.duration_s)
        self.faults.append(f)
        return f

    # ------------------------------------------------------------------ encounters

    def _leg_left_m(self) -> float | None:
        """Metres to the waypoint being flown, if in AUTO towards a corner; else None."""
        v = self.flight.sitl.vehicle
        if v.mode != mav.PLANE_MODE_AUTO or not 1 <= v.current_seq <= len(CIRCUIT):
            return None
        east, north = CIRCUIT[v.current_seq - 1]
        s = self.flight.sitl.state
        return math.hypot(east - s.east_m, north - s.north_m)

    def _place(self, t: float) -> bool:
        left = self._leg_left_m()
        if left is None or left < CLEAR_OF_CORNER_M:
            return False
        s, r = self.flight.sitl.state, self.rng
        v = self.flight.sitl.vehicle
        east, north = CIRCUIT[v.current_seq - 1]
        course = math.atan2(north - s.north_m, east - s.east_m)  # along the path, ENU
        d = r.uniform(*AHEAD_M)
        ahead = np.array([s.east_m, s.north_m]) + d * np.array([math.cos(course),
                                                                 math.sin(course)])
        ahead += r.uniform(-5.0, 5.0) * np.array([-math.sin(course), math.cos(course)])
        moving = bool(r.random() < 1.0 / 3.0)
        vel = np.zeros(2)
        if moving:  # across the path, there when the aircraft is
            side = r.choice((-1.0, 1.0))
            vel = side * r.uniform(1.0, 4.0) * np.array([-math.sin(course), math.cos(course)])
        arrive = t + d / max(s.groundspeed_mps, 1.0)
        k = self._slot
        w = self.world
        w.p0[0, k] = ahead - vel * arrive
        w.vel[0, k] = vel
        w.radius[0, k] = r.uniform(3.0, 10.0)
        w.valid[0, k] = True
        other = 1 - k  # the last encounter's obstacle is > 400 m behind: gone
        w.valid[0, other] = False
        w.p0[0, other] = (PARK, PARK)
        self.encounters.append(Encounter(k, t, moving, float(w.radius[0, k])))
        self._slot = other
        return True

    def _observe(self, t: float) -> None:
        if not self.encounters:
            return
        e = self.encounters[-1]
        s, w = self.flight.sitl.state, self.world
        c = w.p0[0, e.slot] + w.vel[0, e.slot] * t
        e.min_clearance_m = min(e.min_clearance_m, math.hypot(c[0] - s.east_m,
                                                              c[1] - s.north_m)
                                - float(w.radius[0, e.slot]))
        if t < self._fault_end:
            e.under_fault = True
            e.faults.add(self.faults[-1].kind)

    def _trim(self) -> None:
        """The rig's own records grow with time: keep them short (the figure is the
        companion's memory)."""
        f = self.flight
        f.outbox.clear()
        f.steps.clear()
        f.track.clear()
        f.tap.written.clear()
        f.client.received.clear()  # the in-memory MAVLink client keeps every message
        del f.modes[:-1]
        for d in self.lw20s:
            d.link.device.sent.clear()

    # ------------------------------------------------------------------ run

    def tick(self) -> None:
        f = self.flight
        t = f.sitl.t_s
        if t >= self._next_fault:  # one fault at a time, and it settles before the next
            self._fault_end = self._inject(t).end + FAULT_SETTLE_S
            self._next_fault = self._fault_end + self._fault_gap()
        if t >= self._next_encounter:
            placed = self._place(t)
            self._next_encounter = t + (self.encounter_s if placed else 2.0)
            if placed:
                self._trim()
        f.tick()
        self._observe(f.sitl.t_s)

    def run(self) -> dict[str, Any]:
        f = self.flight
        n = round(self.sim_s / f.period)
        warm_at = max(n // 10, round(min(self.encounter_s, 10.0) / f.period) + 1)
        rss0 = rss_mb()
        wall0 = time.perf_counter()
        crashed = False
        try:
            for i in range(n):
                if i == warm_at:
                    rss0 = rss_mb()
                    self.step_s.clear()
                try:
                    self.tick()
                except Exception as exc:  # counted, never fatal: that is the point
                    self.exceptions[type(exc).__name__] += 1
                    if len(self.samples) < EXCEPTION_SAMPLES:
                        self.samples.append("".join(traceback.format_exception_only(exc)).strip())
                if f.sitl.sim.crashed:
                    crashed = True
                    break
            rss1 = rss_mb()
        finally:
            f.close()
        half_span = self.cfg.scoring.uav_half_span_m
        hits = [e for e in self.encounters if e.min_clearance_m < half_span]
        steps = np.asarray(self.step_s) * 1e3
        health = f.core.health(f.sitl.t_s)
        return {
            "sim_hours": round(f.sitl.t_s / 3600.0, 4),
            "wall_s": round(time.perf_counter() - wall0, 1),
            "encounters": len(self.encounters),
            "moving_encounters": sum(e.moving for e in self.encounters),
            "collisions": len(hits),
            "collisions_under_fault": sum(e.under_fault for e in hits),
            "collision_samples": [
                {"t_s": round(e.start, 1), "moving": e.moving, "radius_m": round(e.radius_m, 2),
                 "clearance_m": round(e.min_clearance_m, 2), "faults": sorted(e.faults)}
                for e in hits],
            "min_clearance_m": round(min((e.min_clearance_m for e in self.encounters),
                                         default=math.inf), 2),
            "faults": dict(sorted(self.fault_count.items())),
            "exceptions": sum(self.exceptions.values()),
            "exception_samples": self.samples,
            "crashed": crashed,
            "engagements": health["engagements"],
            "rss_growth_mb": round(rss1 - rss0, 2),
            "rss_mb": round(rss1, 1),
            "step_ms_p50": round(float(np.percentile(steps, 50)), 3) if steps.size else None,
            "step_ms_p99": round(float(np.percentile(steps, 99)), 3) if steps.size else None,
            "steps": int(steps.size),
        }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0, help="simulated hours (default 1)")
    ap.add_argument("--seed", type=int, default=1, help="encounters, faults and sensor noise")
    ap.add_argument("--encounter-s", type=float, default=30.0, help="seconds between encounters")
    ap.add_argument("--fault-every-s", type=float, default=60.0,
                    help="mean seconds between faults (exponential gaps)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.hours) and args.hours > 0):
        print(f"soak: error: --hours must be > 0, got {args.hours}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.encounter_s) and args.encounter_s >= 5):
        print(f"soak: error: --encounter-s must be >= 5, got {args.encounter_s}",
              file=sys.stderr)
        return 2
    if not (math.isfinite(args.fault_every_s) and args.fault_every_s > 0):
        print(f"soak: error: --fault-every-s must be > 0, got {args.fault_every_s}",
              file=sys.stderr)
        return 2
    out = Soak(args.hours * 3600.0, seed=args.seed, encounter_s=args.encounter_s,
               fault_every_s=args.fault_every_s).run()
    emit(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
