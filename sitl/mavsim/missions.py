"""Mission items and the two mission file formats ground stations write.

A mission is a list of ``MissionItem`` in ArduPilot's layout: index 0 is the home
position, the flight plan starts at index 1. Items keep MISSION_ITEM_INT's wire fields
(degE7 integers for lat/lon) so an upload/download round trip is bit-exact.

Formats: QGroundControl's ``.plan`` JSON (``mission.items`` of ``SimpleItem``;
``plannedHomePosition`` becomes item 0; DO_JUMP targets given as ``doJumpId`` are turned
into sequence numbers) and the classic ``QGC WPL 110`` tab-separated text (line 0 = home,
as Mission Planner and MAVProxy write it). Anything else fails with a
``MissionFileError`` naming the file, the line or item, and what was expected.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

WPL_HEADER = "QGC WPL 110"
DO_JUMP = mav.MAV_CMD_DO_JUMP


class MissionFileError(ValueError):
    """A mission file cannot be read: the message names the file and the offending part."""


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT's content (the sequence number is the list index)."""

    command: int
    frame: int = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # latitude degE7 (or a plain param for non-NAV items)
    y: int = 0  # longitude degE7
    z: float = 0.0  # altitude m (frame-dependent)
    autocontinue: int = 1

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7


def deg_e7(value: float) -> int:
    """Degrees to MAVLink's degE7 integer."""
    return round(value * 1e7)


def home_item(lat_deg: float, lon_deg: float, alt_amsl_m: float) -> MissionItem:
    """Item 0 as ArduPilot reports it: a NAV_WAYPOINT at home, absolute altitude."""
    return MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, frame=mav.MAV_FRAME_GLOBAL,
                       x=deg_e7(lat_deg), y=deg_e7(lon_deg), z=alt_amsl_m)


def load_mission(path: str | Path) -> list[MissionItem]:
    """Read a ``.plan`` (JSON) or ``QGC WPL 110`` file; item 0 is home."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionFileError(f"{p}: cannot read mission file: {exc}") from exc
    stripped = text.lstrip()
    if stripped.startswith("{"):
        return parse_plan(text, str(p))
    if stripped.startswith("QGC WPL"):
        return parse_wpl(text, str(p))
    raise MissionFileError(
        f"{p}: not a mission file: expected QGroundControl .plan JSON or a '{WPL_HEADER}' "
        "waypoint file")


def _finite(value: object, where: str) -> float:
    if value is None:
        return math.nan  # QGC writes null for "unused" params (e.g. yaw of a waypoint)
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise MissionFileError(f"{where}: expected a number, got {value!r}") from exc


def parse_wpl(text: str, source: str = "<wpl>") -> list[MissionItem]:
    """Parse the classic waypoint format: header, then one tab-separated item per line."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or lines[0].strip() != WPL_HEADER:
        found = lines[0].strip() if lines else "an empty file"
        raise MissionFileError(f"{source}: first line must be '{WPL_HEADER}', found {found!r}")
    items: list[MissionItem] = []
    for lineno, line in enumerate(lines[1:], start=2):
        where = f"{source}: line {lineno}"
        cols = line.split()
        if len(cols) != 12:
            raise MissionFileError(
                f"{where}: expected 12 columns (seq current frame command p1 p2 p3 p4 lat lon "
                f"alt autocontinue), found {len(cols)}")
        try:
            seq, _current, frame, command = (int(c) for c in cols[:4])
            autocontinue = int(cols[11])
        except ValueError as exc:
            raise MissionFileError(f"{where}: seq/current/frame/command/autocontinue must be "
                                   f"integers: {exc}") from exc
        if seq != len(items):
            raise MissionFileError(f"{where}: sequence number {seq}, expected {len(items)}")
        p1, p2, p3, p4, lat, lon, alt = (_finite(c, where) for c in cols[4:11])
        items.append(_item(command, frame, (p1, p2, p3, p4, lat, lon, alt), autocontinue, where))
    if not items:
        raise MissionFileError(f"{source}: no items (line 2 must hold the home position)")
    return items


def _item(command: int, frame: int, params: tuple[float, ...], autocontinue: int,
          where: str) -> MissionItem:
    p1, p2, p3, p4, lat, lon, alt = params
    if command not in mav.enums["MAV_CMD"]:
        raise MissionFileError(f"{where}: unknown MAV_CMD {command}")
    if frame not in mav.enums["MAV_FRAME"]:
        raise MissionFileError(f"{where}: unknown MAV_FRAME {frame}")
    for name, value, limit in (("latitude", lat, 90.0), ("longitude", lon, 180.0)):
        if not math.isnan(value) and abs(value) > limit:
            raise MissionFileError(f"{where}: {name} {value} outside ±{limit}°")
    return MissionItem(command=command, frame=frame, param1=p1, param2=p2, param3=p3,
                       param4=p4, x=0 if math.isnan(lat) else deg_e7(lat),
                       y=0 if math.isnan(lon) else deg_e7(lon),
                       z=0.0 if math.isnan(alt) else alt, autocontinue=autocontinue)


def parse_plan(text: str, source: str = "<plan>") -> list[MissionItem]:
    """Parse QGroundControl's ``.plan`` JSON (simple items only)."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{source}: invalid JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionFileError(f"{source}: not a QGroundControl plan (fileType must be 'Plan')")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise MissionFileError(f"{source}: key 'mission' missing or not an object")
    home = mission.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) == 3):
        raise MissionFileError(f"{source}: mission.plannedHomePosition must be [lat, lon, alt]")
    lat, lon, alt = (_finite(v, f"{source}: mission.plannedHomePosition") for v in home)
    raw = mission.get("items")
    if not isinstance(raw, list):
        raise MissionFileError(f"{source}: mission.items must be a list")
    items = [home_item(lat, lon, alt)]
    jump_ids: dict[int, int] = {}
    for i, entry in enumerate(raw):
        where = f"{source}: mission.items[{i}]"
        if not isinstance(entry, dict):
            raise MissionFileError(f"{where}: expected an object")
        if entry.get("type") != "SimpleItem":
            raise MissionFileError(f"{where}: type {entry.get('type')!r} not supported "
                                   "(only SimpleItem; convert complex items in QGroundControl)")
        params = entry.get("params")
        if not (isinstance(params, list) and len(params) == 7):
            raise MissionFileError(f"{where}: params must be a list of 7 values")
        try:
            command, frame = int(entry["command"]), int(entry["frame"])
        except (KeyError, TypeError, ValueError) as exc:
            raise MissionFileError(f"{where}: integer 'command' and 'frame' required") from exc
        values = tuple(_finite(v, f"{where}.params") for v in params)
        auto = 1 if entry.get("autoContinue", True) else 0
        if "doJumpId" in entry:
            jump_ids[int(entry["doJumpId"])] = len(items)
        items.append(_item(command, frame, values, auto, where))
    return [_resolve_jump(it, jump_ids, source) for it in items]


def _resolve_jump(item: MissionItem, jump_ids: dict[int, int], source: str) -> MissionItem:
    """QGC stores a DO_JUMP target as the target's doJumpId; the wire wants its seq."""
    if item.command != DO_JUMP:
        return item
    target = int(item.param1)
    if target not in jump_ids:
        raise MissionFileError(f"{source}: DO_JUMP to doJumpId {target}, which no item has")
    return replace(item, param1=float(jump_ids[target]))

