"""The child processes of a multi-process rig, and the companion's health lines they log.

The deployed rigs (tier 3, ``tests/test_companion_tier3.py``; the onboard benchmark,
``benchmarks/onboard.py``) run ``companion run`` and ``sitl autopilot`` as their own
processes, as on the bench, and watch them through their logs. WHY here: both need the
same start/stop discipline (a new session, so a signal reaches only the child; SIGTERM,
then SIGKILL if it hangs) and the same reading of the companion's ``health {json}`` lines
(companion/app.py), and a benchmark must not import from tests/.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent  # the console scripts, as a user runs them
LOG_TAIL = 3000  # characters of each log quoted when a wait fails


class RigError(RuntimeError):
    """A child process exited, or a wait timed out; the message quotes the logs' tails."""


def _stat_cpu_s(path: str) -> float:
    with open(path, encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` (all threads), from ``/proc/PID/stat``."""
    return _stat_cpu_s(f"/proc/{pid}/stat")


def main_thread_cpu_s(pid: int) -> float:
    """CPU seconds of ``pid``'s main thread (the asyncio loop), ``/proc/PID/task/PID/stat``;
    the rest of ``cpu_s`` is its other threads (the CAN driver's worker)."""
    return _stat_cpu_s(f"/proc/{pid}/task/{pid}/stat")


def rss_mb(pid: int) -> float:
    """Resident set of ``pid`` in MB (``VmRSS`` of ``/proc/PID/status``); NaN if absent."""
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def child_process(args: list[str], log: Path, cwd: Path = REPO
                  ) -> Iterator[subprocess.Popen]:
    """A child process logging to ``log`` (run in ``cwd``); SIGTERM on the way out,
    SIGKILL if it hangs."""
    with log.open("w") as out:
        proc = subprocess.Popen(args, cwd=cwd, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        yield proc
    finally:
        stop_process(proc)


def follower_command(gcs_port: int, layout: Path, device_dir: Path, companion_config: Path,
                     companion_port: int, truth: Path,
                     world: Path = REPO / "examples" / "follow" / "world.yaml") -> list[str]:
    """``sitl sensors --follow`` on a vehicle's GCS port (udpin ``gcs_port``): the layout's
    sensors served under ``device_dir``, the companion's config written for
    ``companion_port``, its truth log, one JSON summary on exit."""
    return [str(BIN / "sitl"), "sensors", "--follow", f"udpin:127.0.0.1:{gcs_port}",
            "--layout", str(layout), "--world", str(world), "--device-dir", str(device_dir),
            "--write-config", str(companion_config),
            "--companion-endpoint", f"udpin:127.0.0.1:{companion_port}",
            "--truth-log", str(truth), "--wait-s", "120", "--json"]


def stop_process(proc: subprocess.Popen) -> int:
    """SIGTERM (if still running), 15 s to exit, then SIGKILL; its return code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(15.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    return proc.returncode


def health_lines(log: Path) -> list[tuple[float, dict[str, Any]]]:
    """(wall time, health dict) of every complete health line the companion logged."""
    out = []
    for line in log.read_text().split("\n")[:-1]:  # complete lines only: it is being written
        stamp, sep, body = line.partition(" INFO health ")
        if sep:
            t = datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()
            out.append((t, json.loads(body)))
    return out


def wait_until(cond: Callable[[], Any], timeout_s: float,
               procs: Mapping[str, tuple[subprocess.Popen, Path]], what: str,
               poll_s: float = 0.1) -> None:
    """Poll ``cond`` until true; ``RigError`` if a process of ``procs`` (name -> process,
    log) exits first or ``timeout_s`` passes."""
    end = time.monotonic() + timeout_s
    while not cond():
        for name, (proc, log) in procs.items():
            if proc.poll() is not None:
                raise RigError(f"{name} exited ({proc.returncode}) waiting for {what}:\n"
                               + log.read_text()[-LOG_TAIL:])
        if time.monotonic() > end:
            raise RigError(f"timed out waiting for {what}:\n" + "\n".join(
                f"--- {n}\n{log.read_text()[-LOG_TAIL:]}" for n, (_, log) in procs.items()))
        time.sleep(poll_s)
