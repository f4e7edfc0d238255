"""The companion's CSV logs: steps, tracks and decisions (columns in docs/logs.md).

WHY CSV and not Parquet: no new dependency on the aircraft (the standard library writes
it), every tool reads it (a spreadsheet, pandas, ``csvlook``, a shell's ``grep`` in the
field), and a row written is a row kept when the power goes (flushed once per guidance
step, not buffered into a columnar block that a crash loses). The sizes stay small
(docs/logs.md gives a measured figure per flight minute).

Units are the edges' (docs/logs.md): seconds on the loop's monotonic clock, metres, m/s,
m², and angles in degrees true (clockwise from north, as MAVLink and every ground station
show a course). An unknown value is an empty cell.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO

STEP_COLUMNS = ("t_s", "phase", "autopilot_mode", "x_m", "y_m", "course_deg", "speed_mps",
                "threat", "driving_track", "course_cmd_deg", "waypoint_index", "tracks")
TRACK_COLUMNS = ("t_s", "track_id", "x_m", "y_m", "vx_mps", "vy_mps", "var_x_m2",
                 "var_vx_m2s2", "var_y_m2", "var_vy_m2s2", "radius_m", "sensors")
DECISION_COLUMNS = ("t_s", "event", "severity", "text", "phase", "driving_track", "failsafe")

Cell = str | int | float | bool | None


def cell(value: Cell) -> str | int | float:
    """One CSV cell: None and non-finite numbers empty, bools 0/1, floats to 1 µm/µs."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return round(value, 6) if math.isfinite(value) else ""
    return value


class CsvTable:
    """One CSV file with a fixed header; ``rows`` appends, ``flush`` makes them durable."""

    def __init__(self, path: str | Path, columns: Sequence[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = tuple(columns)
        self._fh: IO[str] = self.path.open("w", encoding="utf-8", newline="")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(self.columns)
        self.rows_written = 0

    def rows(self, rows: Iterable[Sequence[Cell]]) -> None:
        for row in rows:
            if len(row) != len(self.columns):
                raise ValueError(f"{self.path.name}: {len(row)} cells for "
                                 f"{len(self.columns)} columns")
            self._csv.writerow([cell(v) for v in row])
            self.rows_written += 1

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def read_table(path: str | Path) -> list[dict[str, str]]:
    """The rows of one of these CSV files as dicts (cells as text; empty = unknown)."""
    with Path(path).open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def number(text: str) -> float:
    """A numeric cell: NaN when empty (unknown)."""
    return float(text) if text != "" else math.nan
