"""The SITL's obstacles and its truth log (what really happened, for scoring and plots).

Obstacles are the fast-time simulator's: ``sitl.fastsim.world.Circle`` (x east, y north, radius,
constant velocity) stacked into a one-lane ``sitl.fastsim.world.Obstacles``, queried with the same
``centre_distance`` the metrics use, so a SITL flight and a fast-time run score the same
geometry the same way.

The log is JSON lines (one object per record, ``truth_rate_hz``): vehicle truth from the
flight model (local north/east/alt, lat/lon, attitude, speeds, mode, armed), every
obstacle's centre at that time, and the clearance to the nearest obstacle surface
(null without obstacles).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

import numpy as np

from sitl.fastsim.world import Circle, Lane, Obstacles, build_world, centre_distance
from sitl.flight.aircraft import AircraftState


def obstacles_of(circles: tuple[Circle, ...]) -> Obstacles:
    """One lane of obstacles (the world needs a path; the SITL's path is its mission)."""
    return build_world([Lane(obstacles=circles, waypoints=((0.0, 0.0),), speed=0.0)]).obstacles


def clearance_m(state: AircraftState, obstacles: Obstacles, centres: np.ndarray) -> float:
    """Distance from the aircraft to the nearest obstacle surface (inf if none; < 0 inside).

    ``centres`` is ``obstacles.at(state.t_s)``.
    """
    pos = np.array([[state.east_m, state.north_m]])
    d = centre_distance(pos, centres, obstacles.valid)[0] - obstacles.radius[0]
    return float(d.min())


class TruthLog:
    """Writes one JSON object per ``1 / rate_hz`` seconds of simulated time."""

    def __init__(self, path: str | Path, obstacles: Obstacles, rate_hz: float = 10.0) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"truth log rate must be > 0 Hz, got {rate_hz}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] = self.path.open("w", encoding="utf-8")
        self.obstacles = obstacles
        self.period = 1.0 / rate_hz
        self._next = 0.0
        self.records = 0

    def record(self, state: AircraftState, mode: int, armed: bool) -> None:
        """The flight model's truth at an autopilot tick (one record per period)."""
        if state.t_s < self._next:
            return
        self.write(state.t_s, state.east_m, state.north_m, {
            "north_m": state.north_m, "east_m": state.east_m, "alt_m": state.alt_m,
            "lat_deg": state.lat_deg, "lon_deg": state.lon_deg,
            "roll_deg": math.degrees(state.roll_rad),
            "pitch_deg": math.degrees(state.pitch_rad),
            "yaw_deg": math.degrees(state.yaw_rad),
            "course_deg": math.degrees(state.course_rad),
            "airspeed_mps": state.airspeed_mps, "groundspeed_mps": state.groundspeed_mps,
            "climb_mps": state.climb_mps, "mode": mode, "armed": armed,
        })

    def write(self, t_s: float, east_m: float, north_m: float, vehicle: dict[str, Any],
              extra: dict[str, Any] | None = None) -> bool:
        """One record at world time ``t_s`` with the aircraft at (east, north), unless the
        last one is less than a period old: every obstacle's centre and clearance to its
        surface, the nearest clearance (``clearance_m``), ``vehicle`` as given (the SITL's
        flight model, or what ``sitl sensors --follow`` followed) and ``extra`` keys."""
        if t_s < self._next:
            return False
        self._next = t_s + self.period
        obs = self.obstacles
        centres = obs.at(t_s)
        surface = (centre_distance(np.array([[east_m, north_m]]), centres, obs.valid)[0]
                   - obs.radius[0])
        rec: dict[str, Any] = {
            "t": round(t_s, 4),
            "vehicle": vehicle,
            "obstacles": [
                {"id": i, "north_m": float(centres[0, i, 1]), "east_m": float(centres[0, i, 0]),
                 "radius_m": float(obs.radius[0, i]), "clearance_m": float(surface[i])}
                for i in range(obs.capacity) if obs.valid[0, i]
            ],
            "clearance_m": None,
        }
        c = float(surface.min())
        if math.isfinite(c):
            rec["clearance_m"] = c
        rec.update(extra or {})
        self._fh.write(json.dumps(rec) + "\n")
        self.records += 1
        return True

    def close(self) -> None:
        self._fh.close()
