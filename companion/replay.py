"""``companion replay DIR``: fly a recorded flight again through the code that flew it.

WHY: a field problem ("it engaged late over the river") must be reproducible on the
ground, bit for bit where possible. The recording (``companion run --log-dir DIR
--capture``, docs/logs.md) holds what the core was given: every MAVLink message with the
monotonic time it arrived (``mavlink.tlog``), each driver's raw traffic with the time
the driver stamped it (``captures/``), the time of every guidance step and how many
measurements of each sensor the core had received by then (``steps.csv``). Replay
decodes the captures with the same drivers and codecs (``ReplaySerialLink``,
``ReplayBus``: the measurements come out with their recorded stamps), gives each step
the messages that arrived before it and the measurements it had in flight (``_timeline``),
and drives a fresh ``CompanionCore`` (the class the app flies) through it. What the core
decides is written to a new log directory (default ``out/replay/<run>``) in the same
formats, and its decisions are compared with the recorded ones (``compare_decisions``).

``--speed X`` paces the timeline at X times real time (to watch it); without it the
replay runs as fast as the core steps. Replay ends at the last recorded step.

Exit status: 0 when the decisions (engage, hand-back, failsafe hand-back, declined,
give-up) are reproduced within one guidance step, 1 when not, 2 for a bad input (one
line: no such directory, no recording in it, no tlog, no capture of a driver).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.cli.args import positive_float
from companion.config import Config, load_config
from companion.core import CompanionCore
from companion.drivers.base import Measurement, SensorDriver
from companion.drivers.capture import CaptureRecord, read_capture
from companion.logs import RecordingError
from companion.logs.recorder import (
    CAPTURES,
    CONFIG,
    DECISIONS,
    LOOKS_PREFIX,
    META,
    STEPS,
    TLOG,
    Recorder,
)
from companion.logs.tables import read_table
from companion.logs.tlog import RECEIVED, read_tlog

DECISIONS_COMPARED = ("engage", "hand_back", "failsafe_hand_back", "declined", "give_up")
DEFAULT_OUT = Path("out") / "replay"


@dataclass
class Recording:
    """One recorded run, loaded: what the core was given, and what it decided."""

    dir: Path
    cfg: Config
    config_text: str
    unix_offset_s: float
    messages: list[tuple[float, mav.MAVLink_message]]  # received, on the monotonic clock
    steps: list[float]
    looks: list[dict[str, int]] | None  # per step: measurements the core had, per sensor
    captures: dict[str, list[CaptureRecord]]  # driver name -> its raw traffic
    decisions: list[tuple[float, str]]  # (t, event) of DECISIONS_COMPARED


def find_run(path: str | Path) -> Path:
    """The run directory ``path`` names: itself, or its newest run (``meta.json``)."""
    p = Path(path)
    if not p.is_dir():
        raise RecordingError(f"{p}: no such directory" if not p.exists()
                             else f"{p}: not a directory")
    if (p / META).is_file():
        return p
    runs = sorted(d for d in p.iterdir() if (d / META).is_file())
    if not runs:
        raise RecordingError(f"{p}: no recording here (no {META}; record one with "
                             "`companion run --log-dir DIR --capture`)")
    return runs[-1]


def load_recording(path: str | Path) -> Recording:
    """Read a run (``find_run``); a missing part is a ``RecordingError`` naming it."""
    run = find_run(path)
    try:
        meta = json.loads((run / META).read_text(encoding="utf-8"))
        offset = float(meta["unix_offset_s"])
    except (ValueError, KeyError, TypeError) as exc:
        raise RecordingError(f"{run / META}: not a recording's meta ({exc})") from None
    if not (run / TLOG).is_file():
        raise RecordingError(f"{run}: no {TLOG} (the MAVLink side of the flight)")
    if not (run / CONFIG).is_file():
        raise RecordingError(f"{run}: no {CONFIG} (the configuration flown)")
    cfg = load_config(run / CONFIG)
    messages = [(e.t, e.msg) for e in read_tlog(run / TLOG, offset) if e.link == RECEIVED]
    if not messages:
        raise RecordingError(f"{run / TLOG}: no message received from the autopilot")
    steps, looks = _steps(run, cfg, messages)
    captures: dict[str, list[CaptureRecord]] = {}
    from companion.app import build_drivers  # the names `companion run` gave its drivers
    for name in build_drivers(cfg):
        file = run / CAPTURES / f"{name.replace('/', '_')}.jsonl"
        if not file.is_file():
            raise RecordingError(f"{run}: no capture of driver {name} ({file.name}; record "
                                 "with `companion run --log-dir DIR --capture`)")
        captures[name] = read_capture(file)
    return Recording(run, cfg, (run / CONFIG).read_text(encoding="utf-8"), offset, messages,
                     steps, looks, captures, recorded_decisions(run))


def _steps(run: Path, cfg: Config, messages: Sequence[tuple[float, Any]]
           ) -> tuple[list[float], list[dict[str, int]] | None]:
    """The recorded step times and, per step, how many measurements of each sensor the
    core had received (``looks_<id>``); without ``steps.csv``, the guidance grid over the
    tlog and no counts (measurements then go in by their stamps)."""
    rows = read_table(run / STEPS) if (run / STEPS).is_file() else []
    if rows:
        ids = [s.id for s in cfg.sensors]
        try:
            steps = [float(r["t_s"]) for r in rows]
            if not all(LOOKS_PREFIX + sid in rows[0] for sid in ids):
                return steps, None
            return steps, [{sid: int(r[LOOKS_PREFIX + sid]) for sid in ids} for r in rows]
        except (ValueError, KeyError, TypeError) as exc:
            raise RecordingError(f"{run / STEPS}: not a steps log ({exc})") from None
    period = 1.0 / cfg.mavlink.guidance_rate_hz
    t0, t1 = messages[0][0], messages[-1][0]
    return [t0 + k * period for k in range(int((t1 - t0) / period) + 1)], None


def recorded_decisions(run: Path) -> list[tuple[float, str]]:
    """(t, event) of the compared decisions in a run's ``decisions.csv`` (none if absent)."""
    if not (run / DECISIONS).is_file():
        return []
    return [(float(r["t_s"]), r["event"]) for r in read_table(run / DECISIONS)
            if r["event"] in DECISIONS_COMPARED]


# ---------------------------------------------------------------------------- decoding

def decode_capture(driver: SensorDriver, records: list[CaptureRecord]) -> list[Measurement]:
    """Every measurement ``driver``'s twin decodes from ``records`` (same class, same
    settings, the capture as its link and clock)."""
    from companion.drivers.can_replay import ReplayBus
    from companion.drivers.capture import ReplaySerialLink
    from companion.drivers.lw20.driver import LW20Driver
    from companion.drivers.t79.driver import T79Driver
    from companion.drivers.usharp.driver import UsharpDriver

    out: list[Measurement] = []
    if isinstance(driver, LW20Driver):
        link = ReplaySerialLink(records)
        twin = LW20Driver(driver.settings, clock=link.clock, opener=link.open)

        async def decode() -> None:
            async for m in twin.measurements():
                out.append(m)

        asyncio.run(decode())
        return out
    bus = ReplayBus(records)
    can_twin: T79Driver | UsharpDriver
    if isinstance(driver, T79Driver):
        can_twin = T79Driver(list(driver.sensors.values()), bus=bus, clock=bus.clock,
                             stream=driver.stream)
    elif isinstance(driver, UsharpDriver):
        can_twin = UsharpDriver(driver.sensor, bus=bus, clock=bus.clock,
                                sleep=lambda _s: None)
    else:
        raise RecordingError(f"cannot replay a {type(driver).__name__} driver")
    can_twin.run(out.append, lambda: bus.exhausted)  # the worker loop, on this thread
    return out


def decoded_measurements(rec: Recording) -> list[Measurement]:
    """The measurements of every driver of the recording, decoded from its capture."""
    from companion.app import build_drivers

    out: list[Measurement] = []
    for name, driver in build_drivers(rec.cfg).items():
        out += decode_capture(driver, rec.captures[name])
    return out


# ---------------------------------------------------------------------------- the replay

@dataclass(frozen=True)
class ReplayResult:
    out: Path
    steps: int
    messages: int
    measurements: int
    flight_s: float
    wall_s: float
    decisions: list[tuple[float, str]]


def _timeline(rec: Recording, measurements: list[Measurement]
              ) -> Iterator[tuple[list[tuple[float, int, Any]], float]]:
    """Per recorded step: what the core is given before it (messages and measurements,
    in time order, messages first at equal times) and the step's time.

    A measurement goes to the step that first had it in flight (``Recording.looks``: a
    driver's queue may hand a look over only after the next step, on a busy loop), at its
    own stamp; without counts, to the first step at or after its stamp.
    """
    by_sensor: dict[str, list[Measurement]] = {}
    for m in measurements:
        by_sensor.setdefault(m.sensor_id, []).append(m)
    fed = dict.fromkeys(by_sensor, 0)
    msgs = iter(rec.messages)
    pending = next(msgs, None)
    stamped = sorted(measurements, key=lambda m: m.t)
    j = 0
    for k, t in enumerate(rec.steps):
        due: list[tuple[float, int, Any]] = []
        while pending is not None and pending[0] <= t:
            due.append((pending[0], 0, pending[1]))
            pending = next(msgs, None)
        if rec.looks is not None:
            for sid, queue in by_sensor.items():
                n = min(rec.looks[k].get(sid, 0), len(queue))
                due += [(m.t, 1, m) for m in queue[fed[sid]:n]]
                fed[sid] = max(fed[sid], n)
        else:
            while j < len(stamped) and stamped[j].t <= t:
                due.append((stamped[j].t, 1, stamped[j]))
                j += 1
        due.sort(key=lambda e: (e[0], e[1]))
        yield due, t


def replay(rec: Recording, out: Path, speed: float | None = None) -> ReplayResult:
    """Drive a new ``CompanionCore`` through the recording, logging into ``out``."""
    measurements = decoded_measurements(rec)
    core = CompanionCore(rec.cfg)
    recorder = Recorder(out, core, rec.config_text, unix_offset_s=rec.unix_offset_s)
    t0, wall0 = rec.steps[0], time.monotonic()

    def pace(t: float) -> None:
        if speed is not None and (wait := wall0 + (t - t0) / speed - time.monotonic()) > 0:
            time.sleep(wait)

    try:
        for due, t_step in _timeline(rec, measurements):
            for t, kind, item in due:
                pace(t)
                if kind == 0:
                    recorder.received(item, t)
                    for reply in core.on_message(item, t):
                        recorder.sent(reply, t)
                else:
                    core.on_measurement(item, t)
            pace(t_step)
            for msg in core.step(t_step):
                recorder.sent(msg, t_step)
            recorder.step(t_step)
    finally:
        recorder.close()
    return ReplayResult(out, len(rec.steps), len(rec.messages), len(measurements),
                        rec.steps[-1] - t0, time.monotonic() - wall0, recorded_decisions(out))


def compare_decisions(recorded: Sequence[tuple[float, str]],
                      replayed: Sequence[tuple[float, str]], tolerance_s: float) -> list[str]:
    """What differs: the sequence of events, or a time by more than ``tolerance_s``."""
    a, b = [e for _, e in recorded], [e for _, e in replayed]
    if a != b:
        return [f"recorded {a}, replayed {b}"]
    return [f"{e}: recorded at {ta:.3f} s, replayed at {tb:.3f} s"
            for (ta, e), (tb, _) in zip(recorded, replayed, strict=True)
            if abs(ta - tb) > tolerance_s]


def _run(args: argparse.Namespace) -> int:
    rec = load_recording(args.dir)
    out = Path(args.out) if args.out else DEFAULT_OUT / rec.dir.name
    result = replay(rec, out, args.speed)
    period = 1.0 / rec.cfg.mavlink.guidance_rate_hz
    t0 = rec.steps[0]
    print(f"replayed {rec.dir}: {result.steps} steps, {result.messages} messages, "
          f"{result.measurements} measurements, {result.flight_s:.1f} s of flight in "
          f"{result.wall_s:.2f} s ({result.flight_s / max(result.wall_s, 1e-9):.1f}x real "
          f"time) -> {out}")
    for t, event in result.decisions:
        print(f"  {t - t0:8.2f} s  {event}")
    diff = compare_decisions(rec.decisions, result.decisions, period + 1e-6)
    for line in diff:
        print(f"  differs: {line}")
    print("decisions reproduced" if not diff else "decisions NOT reproduced")
    return 0 if not diff else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``replay`` to the ``companion`` command."""
    p = subparsers.add_parser("replay", help="fly a recorded flight (--log-dir --capture) "
                              "again through the companion's core")
    p.add_argument("dir", help="a run directory, or a --log-dir (its newest run)")
    p.add_argument("--speed", type=positive_float,
                   help="times real time (default: as fast as possible)")
    p.add_argument("--out", help=f"the replay's log directory (default {DEFAULT_OUT}/<run>)")
    p.set_defaults(func=_run)


