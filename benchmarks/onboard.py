"""Onboard cost: the deployed app (``companion run``) at its sensors' full rates, measured.

Four parts on the wall clock, as on the bench:

- ``companion run --config FILE``, its own process: the asyncio app, the real drivers;
- ``sitl autopilot``, its own process: JSBSim + the emulated ArduPlane (real time), flying
  a square circuit for ever (a DO_JUMP), MAVLink over UDP;
- this script: two LW20/C emulators (``LW20PtyEmulator``, LWNX streaming at 388 Hz, code
  8) on ptys and a T-79 emulator at 90 Hz (two targets, 100 and 110 m, outside R_a) behind
  an slcan adapter on a pty (``SlcanPtyEndpoint``; the driver opens it with python-can's
  real ``slcan`` interface). WHY slcan: python-can's ``virtual`` bus does not cross
  processes and socketcan ``vcan`` needs a kernel module a container lacks (``ip link add
  vcan0 type vcan``: "Unknown device type" here);
- and a UDP relay autopilot <-> companion that stamps every companion message on arrival
  (``time.monotonic``, the emulators' clock).

Figures, over ``--seconds`` (60) after the companion has the mission:

- ``cpu_pct``: the companion's CPU time (``/proc/PID/stat`` utime + stime, all its threads)
  over the wall time, % of one core; ``cpu_pct_main_thread`` the part of its main thread
  (the event loop: the LW20 drivers, the inbox, the step, MAVLink; the rest is the CAN
  driver's worker thread); ``rss_mb``: its VmRSS at the end.
- ``frames_processed_share``: the frames its drivers decoded (the health line's
  ``drivers.*.frames``) over the frames the emulators sent (LW20 distance packets, T-79
  SOF/target/EOF frames), both counted from the start until the emulators fall silent at
  the end and read off the next health line; 1.0 when nothing was lost.
- ``latency_ms_p50/p99``: obstacle onset to command. Every ``--cycle-s`` (once the vehicle
  is back in AUTO and flying straight, at a random phase of the guidance period), both
  lasers switch from "no return" to an obstacle 40 m ahead, closing at 15 m/s, for 1 s.
  The onset is the wall time the first such LWNX frame is written to its pty; the command
  is the companion's first DO_SET_MODE GUIDED after it, stamped when the relay receives
  it. The benchmark's config confirms a track on its first look (``fusion.confirm_m =
  confirm_n = 1``), so that first frame is the frame that changes the command: the
  figure is the time from a frame's arrival to the command it changes (decode, the wait
  for the next guidance tick, the step, the UDP hop), which is at most one guidance
  period + the tick's offset after the serial read instant (2 ms) + the step. With the
  default 2-of-3 confirmation add one guidance period (the second look), by design.
- ``loop_jitter_ms_p99``: the worst, over the health windows, of the tick period's p99
  minus the nominal period (the health line's ``loop.period_ms_p99``);
  ``step_ms_p50/p99``: the median of the windows' ``loop.step_ms_p50`` and the worst
  ``step_ms_p99``.

Usage: ``python benchmarks/onboard.py [--seconds 60] [--rate-hz 10] [--json]``. The
machine is shared: the figures include whatever else runs (``load`` in the output).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pymavlink.dialects.v20 import ardupilotmega as mav
from report import emit

from sitl.devices.can_emulator import serve
from sitl.devices.lw20_emulator import LW20Device, LW20PtyEmulator
from sitl.devices.slcan_pty import SlcanPtyEndpoint
from sitl.devices.t79_emulator import T79Emulator, TrueTarget
from sitl.mavsim.missions import MissionItem
from sitl.mavsim.relay import MavlinkRelay
from sitl.processes import (
    BIN,
    child_process,
    cpu_s,
    free_udp_port,
    health_lines,
    main_thread_cpu_s,
    rss_mb,
    wait_until,
)

GUIDED, AUTO = mav.PLANE_MODE_GUIDED, mav.PLANE_MODE_AUTO
OBSTACLE_M, CLOSING_MPS, OBSTACLE_S = 40.0, 15.0, 1.0
RADAR_TARGETS = (TrueTarget(100.0, 0.1, 0.0), TrueTarget(110.0, -0.2, 0.0))
START_TIMEOUT_S = 90.0  # a loaded 2-core machine imports numpy/pymavlink/JSBSim slowly
COMMAND_TIMEOUT_S = 1.0  # an onset without a GUIDED command this soon is "missed"
# onsets only on a straight leg: in a turn the beams sweep and the first return need not
# be a threat on the current course, so it need not be the frame that changes the command
STRAIGHT_YAW_RATE = math.radians(2.0)


def write_wpl(path: Path, items: tuple[MissionItem, ...]) -> None:
    """A QGC WPL 110 file of ``items`` (``sitl autopilot --mission`` reads it)."""
    lines = ["QGC WPL 110"]
    for seq, m in enumerate(items):
        nav = m.command == mav.MAV_CMD_NAV_WAYPOINT or seq == 0
        lat, lon = (m.x / 1e7, m.y / 1e7) if nav else (0.0, 0.0)
        lines.append("\t".join(str(v) for v in (
            seq, int(seq == 0), m.frame, m.command, m.param1, m.param2, m.param3, m.param4,
            f"{lat:.7f}", f"{lon:.7f}", m.z, m.autocontinue)))
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------- the devices

@dataclass
class Obstacle:
    """What both lasers see: nothing, or from ``start`` for ``OBSTACLE_S`` a closing target."""

    start: float = -math.inf
    onsets: list[float] = field(default_factory=list)  # wall time of each first frame

    def range_at(self, t: float) -> float | None:
        dt = t - self.start
        return OBSTACLE_M - CLOSING_MPS * dt if 0.0 <= dt < OBSTACLE_S else None


class Lasers:
    """Two LW20/C emulators on ptys; a flag ``silent`` stops their streams (no frames)."""

    def __init__(self, tmp: Path, obstacle: Obstacle) -> None:
        self.obstacle = obstacle
        self.silent = False
        self.links = [tmp / "lw20_l", tmp / "lw20_r"]
        self.emulators = [LW20PtyEmulator(link, self._device()) for link in self.links]
        self._lock = threading.Lock()

    def _device(self) -> LW20Device:
        device = LW20Device(lambda t, _b: self.obstacle.range_at(t))
        tick = device.tick

        def streaming(t: float) -> bytes:
            if self.silent:
                device._next_t = None  # its schedule restarts when resumed
                return b""
            out = tick(t)
            if out and device.sent and device.sent[-1][2] is not None:
                start = self.obstacle.start
                with self._lock:  # the first obstacle frame of either laser: the onset
                    if not self.obstacle.onsets or self.obstacle.onsets[-1] < start:
                        self.obstacle.onsets.append(time.monotonic())
            return out

        device.tick = streaming  # type: ignore[method-assign]
        return device

    def start(self) -> None:
        for e in self.emulators:
            e.start()

    @property
    def sent(self) -> int:
        """Distance frames put on the wire so far (both lasers)."""
        return sum(len(e.device.sent) for e in self.emulators)

    def stop(self) -> None:
        for e in self.emulators:
            e.stop()


class Radar:
    """A T-79 emulator at ``rate_hz`` behind an slcan pty, served from a thread."""

    def __init__(self, rate_hz: float) -> None:
        self.endpoint = SlcanPtyEndpoint()
        self.emulator = T79Emulator(self.endpoint, lambda _t: RADAR_TARGETS, rate_hz=rate_hz)
        self.silent = False
        self.sent = 0  # SOF, target and EOF frames of the scans
        scan = self.emulator.scan_frames
        tick = self.emulator.tick

        def counted(now: float) -> list:
            frames = scan(now)
            self.sent += len(frames)
            return frames

        self.emulator.scan_frames = counted  # type: ignore[method-assign]
        self.emulator.tick = lambda now: [] if self.silent else tick(now)  # type: ignore[method-assign]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=serve, args=(self.endpoint, [self.emulator],
                                                            self._stop), daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.endpoint.shutdown()


# ---------------------------------------------------------------------------- the link

class Relay(MavlinkRelay):
    """The relay (sitl/mavsim/relay.py), keeping the time of each mode command."""

    def __init__(self, listen_port: int, companion_port: int) -> None:
        self.guided: list[float] = []  # monotonic time of each DO_SET_MODE GUIDED
        self.last_mode_cmd: tuple[int, float] | None = None  # (mode, t) the companion set
        self.vehicle_mode: int | None = None
        self.yaw_rate: float | None = None  # rad/s, the vehicle's ATTITUDE.yawspeed
        super().__init__(listen_port, companion_port)

    def on_message(self, downlink: bool, m: mav.MAVLink_message, t: float) -> None:
        kind = m.get_type()
        if downlink and kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            self.vehicle_mode = m.custom_mode
        elif downlink and kind == "ATTITUDE":
            self.yaw_rate = m.yawspeed
        elif (not downlink and kind == "COMMAND_LONG"
              and m.command == mav.MAV_CMD_DO_SET_MODE):
            self.last_mode_cmd = (int(m.param2), t)
            if int(m.param2) == GUIDED:
                self.guided.append(t)

    def idle(self, now: float) -> bool:
        """In AUTO, flying straight, and the companion's last mode command (if any) was
        AUTO >= 1 s ago."""
        last = self.last_mode_cmd
        straight = self.yaw_rate is None or abs(self.yaw_rate) < STRAIGHT_YAW_RATE
        return self.vehicle_mode == AUTO and straight and (
            last is None or (last[0] == AUTO and now - last[1] >= 1.0))


# ---------------------------------------------------------------------------- processes


def _config(tmp: Path, lasers: Lasers, radar: Radar, port: int, rate_hz: float) -> Path:
    doc = {
        "airframe": {"speed_mps": 15, "max_yaw_rate_dps": 20, "max_roll_deg": 45},
        "sensors": [
            {"id": "laser_l", "kind": "laser", "mount_yaw_deg": 5, "range_m": 100,
             "rate_hz": 388, "transport": {"kind": "serial", "port": str(lasers.links[0]),
                                           "protocol": "lwnx"}},
            {"id": "laser_r", "kind": "laser", "mount_yaw_deg": -5, "range_m": 100,
             "rate_hz": 388, "transport": {"kind": "serial", "port": str(lasers.links[1]),
                                           "protocol": "lwnx"}},
            {"id": "radar", "kind": "radar", "range_m": 120, "fov_deg": 50,
             "accuracy_m": 0.22, "rate_hz": 90,
             "transport": {"kind": "can", "protocol": "t79", "interface": "slcan",
                           "channel": radar.endpoint.slave_path, "radar_id": 0}},
        ],
        # confirm on the first look: the onset frame is the one that changes the command
        "fusion": {"delete_after_s": 0.5, "confirm_m": 1, "confirm_n": 1},
        "avoidance": {"r_c_m": 8, "r_s_m": 15, "r_a_m": 60, "look_ahead_s": 10},
        "mavlink": {"endpoint": f"udpin:127.0.0.1:{port}", "guidance_rate_hz": rate_hz,
                    "hand_back_s": 0.5},
    }
    path = tmp / "companion.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _frames(health: dict[str, Any]) -> tuple[int, dict[str, int]]:
    """Frames the drivers decoded (sum), and malformed/dropped over every driver."""
    total, bad = 0, {"malformed": 0, "dropped": 0}
    for per_sensor in health["drivers"].values():
        for c in per_sensor.values():
            total += c["frames"]
            for k in bad:
                bad[k] += c.get(k, 0)
    return total, bad


def measure(seconds: float, rate_hz: float, cycle_s: float, out: Path,
            profile: bool = False, seed: int = 0) -> dict[str, Any]:
    from benchmarks.soak import circuit_mission  # the soak's circuit, for ever

    obstacle = Obstacle()
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out  # the logs, the config and the pty links stay there to read
    lasers, radar = Lasers(tmp, obstacle), Radar(90.0)
    lasers.start()
    radar.start()
    mission = tmp / "circuit.waypoints"
    write_wpl(mission, circuit_mission())
    cport, tport, gport = free_udp_port(), free_udp_port(), free_udp_port()
    cfg = _config(tmp, lasers, radar, cport, rate_hz)
    comp_log, sitl_log = tmp / "companion.log", tmp / "sitl.log"
    relay = Relay(tport, cport)
    try:
        prof = ([sys.executable, "-m", "cProfile", "-o", str(tmp / "companion.prof")]
                if profile else [])
        with child_process([*prof, str(BIN / "companion"), "run", "--config", str(cfg)],
                      comp_log) as comp, \
             child_process([str(BIN / "sitl"), "autopilot", "--mission", str(mission),
                       "--companion", f"udp:127.0.0.1:{tport}",
                       "--gcs", f"udp:127.0.0.1:{gport}",
                       "--truth-log", str(tmp / "truth.jsonl")], sitl_log) as sitl:
            procs = {"companion": (comp, comp_log), "sitl": (sitl, sitl_log)}
            wait_until(lambda: any(h["mission"]["downloads"] >= 1 and h["phase"] != "failsafe"
                              for _, h in health_lines(comp_log)),
                  START_TIMEOUT_S, procs, "the companion to have the mission")
            cpu0, wall0, t0 = cpu_s(comp.pid), time.monotonic(), time.time()
            main0 = main_thread_cpu_s(comp.pid)
            end = wall0 + seconds
            next_onset = wall0 + 1.0
            while time.monotonic() < end:
                now = time.monotonic()
                quiet = relay.idle(now) and now > obstacle.start + OBSTACLE_S + 0.5
                if now >= next_onset and quiet:
                    # at a random phase of the guidance period: this loop's 20 ms polls
                    # and the companion's ticks would otherwise lock it to one phase
                    obstacle.start = now + 0.01 + rng.uniform(0.0, 1.0 / rate_hz)
                    next_onset = now + cycle_s
                time.sleep(0.02)
            cpu1, wall1, t1 = cpu_s(comp.pid), time.monotonic(), time.time()
            main1 = main_thread_cpu_s(comp.pid)
            rss = rss_mb(comp.pid)
            time.sleep(0.5)
            lasers.silent = radar.silent = True
            time.sleep(0.3)  # what was written is read
            sent = lasers.sent + radar.sent
            silent_at = time.time()
            wait_until(lambda: any(t > silent_at for t, _ in health_lines(comp_log)),
                  HEALTH_WAIT_S, procs, "a health line after the emulators stopped")
            after = next(h for t, h in health_lines(comp_log) if t > silent_at)
            window = [h for t, h in health_lines(comp_log) if t0 + 1.0 < t <= t1 + 0.5]
    finally:
        relay.close()
        lasers.stop()
        radar.stop()
    latencies, missed = [], 0
    for onset in obstacle.onsets:
        cmds = [t for t in relay.guided if onset <= t <= onset + COMMAND_TIMEOUT_S]
        if cmds:
            latencies.append((cmds[0] - onset) * 1e3)
        else:
            missed += 1
    decoded, bad = _frames(after)
    period_ms = 1e3 / rate_hz
    loops = [h["loop"] for h in window if h["loop"]["period_ms_p99"] is not None]
    lat = np.asarray(latencies)

    def pct(q: float) -> float | None:
        return round(float(np.percentile(lat, q)), 2) if lat.size else None

    return {
        "seconds": round(wall1 - wall0, 1),
        "guidance_rate_hz": rate_hz,
        "cpu_pct": round(100.0 * (cpu1 - cpu0) / (wall1 - wall0), 2),
        "cpu_pct_main_thread": round(100.0 * (main1 - main0) / (wall1 - wall0), 2),
        "rss_mb": round(rss, 1),
        "frames_sent": sent, "frames_decoded": decoded,
        "frames_processed_share": round(decoded / sent, 5) if sent else None,
        **bad,
        "latency_ms_p50": pct(50), "latency_ms_p99": pct(99),
        "latency_ms_max": round(float(lat.max()), 2) if lat.size else None,
        "onsets": len(obstacle.onsets), "missed": missed,
        "latencies_ms": [round(v, 1) for v in latencies],
        "loop_jitter_ms_p99": round(max(lp["period_ms_p99"] - period_ms for lp in loops), 3)
        if loops else None,
        "step_ms_p50": float(np.median([lp["step_ms_p50"] for lp in loops])) if loops else None,
        "step_ms_p99": max(lp["step_ms_p99"] for lp in loops) if loops else None,
        "loop_overruns": after["loop_overruns"],
        "load": round(os.getloadavg()[0], 2), "vehicle_mode": relay.vehicle_mode,
    }


HEALTH_WAIT_S = 15.0  # health lines come every 5 s (companion/app.py HEALTH_PERIOD_S)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="measured wall seconds")
    ap.add_argument("--rate-hz", type=float, default=10.0, help="mavlink.guidance_rate_hz")
    ap.add_argument("--cycle-s", type=float, default=3.0, help="seconds between obstacle onsets")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--out", type=Path, default=Path("out/onboard"), metavar="DIR",
                    help="the companion's and the autopilot's logs, the config, the ptys")
    ap.add_argument("--profile", action="store_true",
                    help="run the companion under cProfile (its main thread) into "
                    "DIR/companion.prof; the figures then include the profiler's cost")
    args = ap.parse_args(argv)
    for name in ("seconds", "rate_hz", "cycle_s"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            print(f"onboard: error: --{name.replace('_', '-')} must be > 0, got {v}",
                  file=sys.stderr)
            return 2
    try:
        out = measure(args.seconds, args.rate_hz, args.cycle_s, args.out, args.profile)
    except RuntimeError as exc:
        print("onboard: error: " + " ".join(str(exc).split())[:400], file=sys.stderr)
        return 1
    emit(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
