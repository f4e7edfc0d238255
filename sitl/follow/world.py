"""The world a followed vehicle flies in: circular obstacles about home, from YAML or the CLI.

The fast-time simulator has no world file (its scenarios are drawn, ``sitl.fastsim.scenarios``),
so this is the one format, kept to what ``sitl.fastsim.world.Circle`` holds::

    # metres east and north of home (the origin), radius; optional velocity m/s
    obstacles:
      - {e: 0, n: 300, r: 10}
      - {e: -40, n: 600, r: 5, ve: 2.0, vn: 0.0}

A moving obstacle is at ``(e, n) + (ve, vn) t`` with ``t`` the world's clock (the
followed vehicle's time since boot, as ``sitl autopilot`` places its own). ``--obstacle``
takes the same ``E,N,R[,VE,VN]`` as ``sitl fly`` (``sitl.fly.parse_obstacle``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from sitl.fastsim.world import Circle

KEYS = {"e": "east, m", "n": "north, m", "r": "radius, m", "ve": "east velocity, m/s",
        "vn": "north velocity, m/s"}


class WorldFileError(ValueError):
    """A world file that cannot be read or does not describe obstacles; one line."""


def _number(entry: dict[str, Any], key: str, where: str) -> float:
    value = entry.get(key, 0.0)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise WorldFileError(f"{where}: {key} ({KEYS[key]}) must be a finite number, "
                             f"got {value!r}")
    return float(value)


def parse_world(doc: Any, where: str = "world") -> tuple[Circle, ...]:
    """The obstacles of a loaded world document (``{obstacles: [...]}``)."""
    if not isinstance(doc, dict) or set(doc) - {"obstacles"}:
        raise WorldFileError(f"{where}: expected a mapping with one key, obstacles")
    entries = doc.get("obstacles") or []
    if not isinstance(entries, list):
        raise WorldFileError(f"{where}: obstacles must be a list")
    out = []
    for i, entry in enumerate(entries):
        at = f"{where}: obstacles[{i}]"
        if not isinstance(entry, dict):
            raise WorldFileError(f"{at}: expected a mapping {{e, n, r[, ve, vn]}}")
        unknown = sorted(set(entry) - set(KEYS))
        missing = [k for k in ("e", "n", "r") if k not in entry]
        if unknown or missing:
            raise WorldFileError(f"{at}: " + ("unknown key " + ", ".join(map(str, unknown))
                                              if unknown else "missing " + ", ".join(missing))
                                 + " (keys: e, n, r, ve, vn)")
        e, n, r, ve, vn = (_number(entry, k, at) for k in KEYS)
        if r <= 0:
            raise WorldFileError(f"{at}: r must be > 0, got {r:g}")
        out.append(Circle(x=e, y=n, radius=r, vx=ve, vy=vn))
    return tuple(out)


def load_world(path: Path) -> tuple[Circle, ...]:
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise WorldFileError(f"{path}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise WorldFileError(f"{path}: not YAML ({str(exc).splitlines()[0]})") from None
    return parse_world(doc, str(path))
