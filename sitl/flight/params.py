"""The one ArduPlane parameter set of the SITL: names, units and types as ArduPlane has them.

WHY one live object: ArduPlane's flight code reads its parameters every loop, so a
PARAM_SET from a ground station changes the very next turn. The emulated autopilot does the
same: the inner loops (``sitl.flight.autopilot``), the L1 navigation and the mode logic
(``sitl.mavsim.plane``) all hold a reference to the same ``ArduPlaneParams`` and read its
SI attributes each tick; ``set`` recomputes them at once. The MAVLink PARAM protocol
(``sitl.mavsim.param_protocol``) serves exactly this table.

Values are stored in ArduPlane's own units (degrees, centidegrees per radian, percent, m,
m/s); the attributes below (``roll_limit_rad`` …) are the SI view the code uses. Defaults
are this airframe's (the small UAV model, docs/mavlink_sitl.md "Parameters"), not always
ArduPlane's firmware defaults; the docs list both where the firmware default was checked.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

REAL32 = mav.MAV_PARAM_TYPE_REAL32
INT8 = mav.MAV_PARAM_TYPE_INT8
INT16 = mav.MAV_PARAM_TYPE_INT16


class ParamError(ValueError):
    """An unknown parameter name, or a value that is not a finite number."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: ArduPlane name, default, the emulator's safe range, MAV_PARAM_TYPE."""

    name: str
    default: float
    lo: float
    hi: float
    kind: int = REAL32
    doc: str = ""


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("AIRSPEED_CRUISE", 15.0, 5.0, 30.0, doc="cruise airspeed, m/s"),
    ParamSpec("AIRSPEED_MAX", 25.0, 9.0, 30.0, doc="maximum airspeed target, m/s"),
    ParamSpec("AIRSPEED_MIN", 9.0, 5.0, 25.0, doc="minimum airspeed target, m/s"),
    # The companion watchdog applet's table (deploy/plane_companion_watchdog.lua, emulated by
    # sitl/mavsim/companion_watchdog.py); scripting parameters are floats. Off by default.
    ParamSpec("CWD_COMPID", 191.0, 0.0, 255.0, doc="companion's component id, 0 any"),
    ParamSpec("CWD_ENABLE", 0.0, 0.0, 1.0, doc="companion watchdog on (1)"),
    ParamSpec("CWD_MODE", 10.0, 0.0, 26.0, doc="mode on companion loss (10 AUTO, 11 RTL)"),
    ParamSpec("CWD_SYSID", 0.0, 0.0, 255.0, doc="companion's system id, 0 any"),
    ParamSpec("CWD_TIMEOUT", 3.0, 1.0, 30.0, doc="companion heartbeat timeout, s"),
    ParamSpec("GUIDED_D", 0.0, 0.0, 100000.0, doc="43002 heading loop D, cdeg per rad/s"),
    ParamSpec("GUIDED_FLTD", 5.0, 0.0, 100.0, doc="43002 loop derivative filter, Hz"),
    ParamSpec("GUIDED_FLTE", 5.0, 0.0, 100.0, doc="43002 loop error filter, Hz"),
    ParamSpec("GUIDED_I", 0.0, 0.0, 100000.0, doc="43002 heading loop I, cdeg per rad*s"),
    ParamSpec("GUIDED_IMAX", 10.0, 0.0, 9000.0, doc="43002 loop I-term limit, cdeg"),
    ParamSpec("GUIDED_P", 5000.0, 0.0, 100000.0, doc="43002 heading loop P, cdeg per rad"),
    ParamSpec("INITIAL_MODE", 0.0, 0.0, 26.0, INT8, "mode entered after INITIALISING"),
    ParamSpec("NAVL1_DAMPING", 0.75, 0.6, 1.0, doc="L1 damping ratio"),
    ParamSpec("NAVL1_PERIOD", 17.0, 1.0, 60.0, doc="L1 period, s"),
    ParamSpec("PTCH_LIM_MAX_DEG", 20.0, 0.0, 90.0, doc="maximum pitch demand, deg"),
    ParamSpec("PTCH_LIM_MIN_DEG", -25.0, -90.0, 0.0, doc="minimum pitch demand, deg"),
    ParamSpec("ROLL_LIMIT_DEG", 45.0, 5.0, 90.0, doc="maximum bank demand, deg"),
    ParamSpec("RTL_ALTITUDE", 100.0, 10.0, 1000.0, doc="RTL altitude above home, m"),
    ParamSpec("TECS_CLMB_MAX", 4.0, 0.1, 20.0, doc="maximum climb rate, m/s"),
    ParamSpec("TECS_SINK_MAX", 2.5, 0.1, 20.0, doc="maximum sink rate, m/s"),
    ParamSpec("TRIM_THROTTLE", 45.0, 0.0, 100.0, INT8, "cruise throttle, percent"),
    ParamSpec("WP_LOITER_RAD", 60.0, 2.0, 1000.0, INT16, "loiter radius, m"),
    ParamSpec("WP_RADIUS", 20.0, 1.0, 1000.0, INT16, "waypoint acceptance radius, m"),
)
BY_NAME: dict[str, ParamSpec] = {s.name: s for s in SPECS}
NAMES: tuple[str, ...] = tuple(s.name for s in SPECS)  # param_index order


class ArduPlaneParams:
    """The live parameter set. ``set`` validates, stores and refreshes the SI attributes."""

    def __init__(self, overrides: Mapping[str, float] | None = None) -> None:
        self._values: dict[str, float] = {s.name: s.default for s in SPECS}
        for name, value in (overrides or {}).items():
            self._store(name, value)
        self._derive()

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def items(self) -> list[tuple[str, float]]:
        return [(n, self._values[n]) for n in NAMES]

    def set(self, name: str, value: float) -> float:
        """Store ``value`` (clamped to the spec's range, integers rounded); returns it.

        Raises ``ParamError`` for an unknown name or a non-finite value.
        """
        stored = self._store(name, value)
        self._derive()
        return stored

    def _store(self, name: str, value: float) -> float:
        spec = BY_NAME.get(name)
        if spec is None:
            raise ParamError(f"unknown ArduPlane parameter {name!r}")
        try:
            v = float(value)
        except (TypeError, ValueError) as exc:
            raise ParamError(f"{name}: expected a number, got {value!r}") from exc
        if not math.isfinite(v):
            raise ParamError(f"{name}: value must be finite, got {value!r}")
        v = min(max(v, spec.lo), spec.hi)
        if spec.kind != REAL32:
            v = float(round(v))
        self._values[name] = v
        return v

    def _derive(self) -> None:
        v = self._values
        self.roll_limit_rad = math.radians(v["ROLL_LIMIT_DEG"])
        self.pitch_max_rad = math.radians(v["PTCH_LIM_MAX_DEG"])
        self.pitch_min_rad = math.radians(v["PTCH_LIM_MIN_DEG"])
        self.airspeed_cruise_mps = v["AIRSPEED_CRUISE"]
        self.airspeed_min_mps = min(v["AIRSPEED_MIN"], v["AIRSPEED_MAX"])
        self.airspeed_max_mps = max(v["AIRSPEED_MIN"], v["AIRSPEED_MAX"])
        self.loiter_radius_m = v["WP_LOITER_RAD"]
        self.wp_radius_m = v["WP_RADIUS"]
        self.rtl_altitude_m = v["RTL_ALTITUDE"]
        self.trim_throttle = v["TRIM_THROTTLE"] / 100.0
        self.climb_max_mps = v["TECS_CLMB_MAX"]
        self.sink_max_mps = v["TECS_SINK_MAX"]
        self.l1_period_s = v["NAVL1_PERIOD"]
        self.l1_damping = v["NAVL1_DAMPING"]
        self.initial_mode = int(v["INITIAL_MODE"])
        # the GUIDED_ heading PID, in ArduPlane's units (output centidegrees of bank)
        self.guided_p = v["GUIDED_P"]
        self.guided_i = v["GUIDED_I"]
        self.guided_d = v["GUIDED_D"]
        self.guided_imax = v["GUIDED_IMAX"]
        self.guided_flte_hz = v["GUIDED_FLTE"]
        self.guided_fltd_hz = v["GUIDED_FLTD"]
