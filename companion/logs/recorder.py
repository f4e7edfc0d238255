"""``Recorder``: what ``companion run --log-dir DIR`` writes while it flies (docs/logs.md).

The app calls it at three places only (companion/app.py): each message received (with
the arrival time the core got), each message sent, and after each guidance step (with
the step's time). Everything it records is read from the core after the step, so it
changes nothing the core decides; the decision log hears the core's own event texts
(the STATUSTEXT source, ``companion.link.gcs.Events``) through ``TextQueue.listener``,
before the rate limit, so no decision is lost to a busy ground link.

One run is one directory ``DIR/<UTC start, YYYYmmddTHHMMSSZ>`` (a service restarted
with the same ``--log-dir`` never overwrites the last flight):

- ``meta.json``: format version, UTC start, ``unix_offset_s`` (the tlog's clock minus
  the loop's monotonic clock), the guidance rate, whether captures were on;
- ``config.yaml``: the configuration flown, verbatim (replay flies the same one);
- ``mavlink.tlog``: every message in and out (companion/logs/tlog.py);
- ``steps.csv``, ``tracks.csv``, ``decisions.csv`` (companion/logs/tables.py);
- ``captures/<driver>.jsonl`` with ``--capture``: each driver's raw traffic
  (companion/drivers/capture.py), which ``companion replay`` decodes again.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ParamSpec

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.avoid.cpa import track_radius
from companion.core import CompanionCore
from companion.drivers.capture import CaptureWriter
from companion.link.commands import all_finite
from companion.link.frames import enu_rad_to_ned_deg
from companion.logs.tables import (
    DECISION_COLUMNS,
    STEP_COLUMNS,
    TRACK_COLUMNS,
    Cell,
    CsvTable,
)
from companion.logs.tlog import RECEIVED, SENT, TlogWriter

log = logging.getLogger("companion.logs")

FORMAT = 1
META, CONFIG, TLOG = "meta.json", "config.yaml", "mavlink.tlog"
STEPS, TRACKS, DECISIONS, CAPTURES = "steps.csv", "tracks.csv", "decisions.csv", "captures"
LOOKS_PREFIX = "looks_"  # steps.csv: measurements received so far, one column per sensor

# the event of each text companion.link.gcs.Events posts (by its start); a WARNING that
# matches none is a failsafe or degraded reason appearing (told apart by the core's lists)
EVENT_OF_TEXT = (
    ("failsafe hand-back", "failsafe_hand_back"),
    ("hand-back to AUTO", "hand_back"),
    ("engage", "engage"),
    ("pilot mode", "declined"),
    ("GUIDED not confirmed", "give_up"),
    ("cleared: ", "cleared"),
    ("ready", "ready"),
    ("companion started", "start"),
    ("companion stopping", "stop_hand_back"),
    ("command not acknowledged", "ack_timeout"),
    ("refused ", "refused"),
)


def event_of(severity: int, text: str, failsafe: list[str], degraded: list[str]) -> str:
    """The decision-log ``event`` of one posted text."""
    for start, event in EVENT_OF_TEXT:
        if text.startswith(start):
            return event
    if text.endswith(" suspect"):
        return "suspect"
    if text in failsafe:
        return "failsafe"
    if text in degraded:
        return "degraded"
    return "notice" if severity >= mav.MAV_SEVERITY_NOTICE else "warning"


def run_directory(parent: str | Path, now: datetime | None = None) -> Path:
    """A new run directory under ``parent``, named by the UTC start (a suffix if taken)."""
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    base = Path(parent)
    path, n = base / stamp, 1
    while path.exists():
        n += 1
        path = base / f"{stamp}-{n}"
    path.mkdir(parents=True)
    return path


def attach_capture(driver: object, writer: CaptureWriter) -> bool:
    """Make ``driver`` record its raw traffic into ``writer``; False if it cannot.

    The serial driver (LW20/C) holds its sink as ``capture``, the CAN drivers in their
    ``CanLink`` (companion/drivers/can_link.py): both already record every rx/tx chunk
    with the stamp they give it, which is what replay needs.
    """
    for holder in (driver, getattr(driver, "link", None)):
        if holder is not None and hasattr(holder, "capture"):
            holder.capture = writer
            return True
    return False


P = ParamSpec("P")


def _never_fatal(method: Callable[P, None]) -> Callable[P, None]:
    """A logging failure (disk full, card pulled) stops the logs, never the flying: the
    first is logged with its traceback, recording stops (``Recorder.failed``)."""
    @functools.wraps(method)
    def guarded(*args: P.args, **kwargs: P.kwargs) -> None:
        rec = args[0]
        assert isinstance(rec, Recorder)
        if rec.failed:
            return
        try:
            method(*args, **kwargs)
        except Exception:
            rec.failed = True
            log.exception("flight log %s failed; recording stopped", rec.dir)
    return guarded


class Recorder:
    """Writes one run's logs (module docstring); ``close()`` when the app stops.

    ``received``, ``sent`` and ``step`` never raise (``_never_fatal``): the app flies on.
    """

    failed = False

    def __init__(self, directory: str | Path, core: CompanionCore, config_text: str, *,
                 capture: bool = False, unix_offset_s: float | None = None) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.core = core
        self.capture_on = capture
        offset = time.time() - time.monotonic() if unix_offset_s is None else unix_offset_s
        mc = core.cfg.mavlink
        meta = {"format": FORMAT, "started_utc": datetime.now(UTC).isoformat(),
                "unix_offset_s": offset, "guidance_rate_hz": mc.guidance_rate_hz,
                "captures": capture}
        (self.dir / META).write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
        (self.dir / CONFIG).write_text(config_text, encoding="utf-8")
        self.tlog = TlogWriter(self.dir / TLOG, offset)
        self._sensor_ids = [s.id for s in core.cfg.sensors]
        self.steps = CsvTable(self.dir / STEPS, STEP_COLUMNS + tuple(
            LOOKS_PREFIX + sid for sid in self._sensor_ids))
        self.tracks = CsvTable(self.dir / TRACKS, TRACK_COLUMNS)
        self.decisions = CsvTable(self.dir / DECISIONS, DECISION_COLUMNS)
        self._captures: list[CaptureWriter] = []
        self._texts: list[tuple[int, str]] = []
        self._mav = mav.MAVLink(None, srcSystem=mc.source_system,
                                srcComponent=mc.source_component)
        core.ground.texts.listener = self._text
        if not core.cfg.gcs.statustext:  # Ground.step then posts no event at all
            log.warning("gcs.statustext is off: %s stays empty (docs/logs.md)", DECISIONS)

    # ------------------------------------------------------------------ inputs

    def capture_writer(self, driver_name: str) -> CaptureWriter | None:
        """The raw-capture sink of one driver, or None when captures are off."""
        if not self.capture_on:
            return None
        w = CaptureWriter(self.dir / CAPTURES / f"{driver_name.replace('/', '_')}.jsonl")
        self._captures.append(w)
        return w

    @_never_fatal
    def received(self, msg: mav.MAVLink_message, t: float) -> None:
        """A message from the link, as delivered to the core at ``t``."""
        self.tlog.write(t, msg.get_msgbuf(), RECEIVED)

    @_never_fatal
    def sent(self, msg: mav.MAVLink_message, t: float) -> None:
        """A message the core handed the link at ``t`` (one the link refuses as
        non-finite is not logged: it never left). Packed here if the link did not."""
        if not all_finite(msg):
            return
        if not getattr(msg, "_msgbuf", None):  # never packed: pymavlink starts it empty
            msg.pack(self._mav)
        self.tlog.write(t, msg.get_msgbuf(), SENT)

    def _text(self, severity: int, text: str) -> None:
        self._texts.append((severity, text))

    # ------------------------------------------------------------------ the step

    @_never_fatal
    def step(self, t: float) -> None:
        """After ``core.step(t)``: one steps row, the confirmed tracks, the decisions."""
        core = self.core
        g, ego = core.guidance, core.ego.ego(t)
        tr = core.tracker.tracks
        lane = np.flatnonzero((tr.active & tr.confirmed)[0])
        pos = (math.nan, math.nan) if ego is None else (float(ego.pos[0, 0]),
                                                        float(ego.pos[0, 1]))
        self.steps.rows([(
            t, core.phase.value, core.mode, pos[0], pos[1],
            None if ego is None else enu_rad_to_ned_deg(float(ego.heading[0])),
            None if ego is None else float(ego.speed[0]),
            None if g is None else bool(g.engaged[0]),
            None if g is None or int(g.track_id[0]) < 0 else int(g.track_id[0]),
            None if g is None or not math.isfinite(float(g.course[0]))
            else enu_rad_to_ned_deg(float(g.course[0])),
            None if core.avoid is None else int(core.avoid.waypoint[0]), len(lane),
            *core.inbox.looks().values())])
        if lane.size:
            self.tracks.rows(self._track_rows(t, lane))
        if self._texts:
            self.decisions.rows(self._decision_rows(t))
        self.flush()

    @_never_fatal
    def texts_at(self, t: float) -> None:
        """The decisions posted outside a step (the stop's hand-back,
        ``CompanionCore.shutdown``), written at ``t``."""
        if self._texts:
            self.decisions.rows(self._decision_rows(t))
            self.flush()

    def _track_rows(self, t: float, lane: np.ndarray) -> list[tuple[Cell, ...]]:
        core = self.core
        tr = core.tracker.tracks
        radius = track_radius(tr)[0]
        seen = np.isfinite(core.tracker.mem_t[0])  # (K, S)
        rows: list[tuple[Cell, ...]] = []
        for k in lane:
            x, var = tr.x[0, k], np.diag(tr.P[0, k])
            sensors = ";".join(s for s, ok in zip(self._sensor_ids, seen[k], strict=True) if ok)
            rows.append((t, int(tr.track_id[0, k]), float(x[0]), float(x[2]), float(x[1]),
                         float(x[3]), float(var[0]), float(var[1]), float(var[2]),
                         float(var[3]), float(radius[k]), sensors))
        return rows

    def _decision_rows(self, t: float) -> list[tuple[Cell, ...]]:
        health: dict[str, Any] = self.core.health(t)
        failsafe, degraded = list(health["failsafe"]), list(health["degraded"])
        rows: list[tuple[Cell, ...]] = [
            (t, event_of(sev, text, failsafe, degraded), sev, text, health["phase"],
             health["driving_track"], ";".join(failsafe))
            for sev, text in self._texts]
        self._texts.clear()
        return rows

    @_never_fatal
    def flush(self) -> None:
        for table in (self.steps, self.tracks, self.decisions):
            table.flush()
        self.tlog.flush()

    def close(self) -> None:
        self.core.ground.texts.listener = None
        for w in self._captures:
            w.close()
        for table in (self.steps, self.tracks, self.decisions):
            table.close()
        self.tlog.close()
