"""The JSBSim 6-DOF aircraft: load the project's small-UAV model, start it trimmed, step it.

``Aircraft`` is a thin, fast wrapper over ``jsbsim.FGFDMExec``. The hot path (``step`` and
``read_state``) goes through cached ``FGPropertyNode`` objects, because a node read is 2-3x
cheaper than ``fdm["name"]`` and the SITL must run hundreds of times faster than real time.

Frames: north/east metres from the origin given at construction (flat-earth, WGS-84 radii at
the origin latitude), altitude metres above mean sea level, angles in radians, yaw and course
in [0, 2pi). Control signs follow JSBSim: +aileron rolls right, +elevator pitches nose DOWN,
+rudder yaws nose LEFT, throttle in [0, 1].
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path

import jsbsim

from companion.link.frames import LocalFrame

FT = 0.3048  # m per ft
MODEL_ROOT = Path(__file__).resolve().parent.parent / "models"
MODEL_NAME = "smalluav"

_TWO_PI = 2.0 * math.pi

# Below this height above the terrain the airframe is taken as crashed: the model has no
# landing gear, so any contact with the ground is an impact. JSBSim itself never flags one.
CRASH_AGL_M = 0.3


class TrimError(RuntimeError):
    """JSBSim could not trim the aircraft at the requested condition (e.g. below stall)."""


@dataclass(slots=True)
class Controls:
    """Normalised control inputs, JSBSim signs (see the module docstring)."""

    aileron: float = 0.0
    elevator: float = 0.0
    rudder: float = 0.0
    throttle: float = 0.0


@dataclass(slots=True)
class AircraftState:
    """Everything an autopilot or a MAVLink emulator reads about the aircraft at one instant.

    ``airspeed_mps`` is true airspeed; ``climb_mps`` = -``vd_mps``; ``course_rad`` is the
    ground track (falls back to yaw below 0.5 m/s ground speed).
    """

    t_s: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    alt_m: float = 0.0
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    p_rad_s: float = 0.0
    q_rad_s: float = 0.0
    r_rad_s: float = 0.0
    airspeed_mps: float = 0.0
    groundspeed_mps: float = 0.0
    vn_mps: float = 0.0
    ve_mps: float = 0.0
    vd_mps: float = 0.0
    course_rad: float = 0.0
    throttle: float = 0.0
    climb_mps: float = 0.0
    h_agl_m: float = 0.0

    def copy(self) -> AircraftState:
        """A detached copy (``FlightSim.state`` is refreshed in place)."""
        return replace(self)

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def wrap_2pi(a: float) -> float:
    """Angle in [0, 2π), as MAVLink headings count (yaw and course of every state read).

    Not a second angle wrap: the wrap of differences is ``companion.geometry.wrap_angle``;
    this is the range the flight model reports in, kept on ``math.fmod`` because it runs
    twice per state read (routing it through the wrap cost ~2 % of sitl_speed).
    """
    a = math.fmod(a, _TWO_PI)
    if a < 0.0:
        a += _TWO_PI
    return 0.0 if a >= _TWO_PI else a  # a tiny negative rounds up to 2π


@contextlib.contextmanager
def _stdout_silenced() -> Iterator[None]:
    """Silence C++ writes to fd 1: FGTrim prints "Sorry, ... not trimmable" even at debug 0."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")


class Aircraft:
    """The project's small UAV in JSBSim.

    ``reset`` starts it trimmed in straight and level flight (optionally in a steady wind);
    ``step(controls)`` advances one physics step of ``dt`` seconds.
    """

    def __init__(
        self,
        dt: float = 1.0 / 120.0,
        origin_lat_deg: float = 38.7369,
        origin_lon_deg: float = -9.1395,
        terrain_alt_m: float = 0.0,
        seed: int = 1,
        model_root: Path = MODEL_ROOT,
        model: str = MODEL_NAME,
    ) -> None:
        _finite("dt", dt)
        if not 1.0 / 2000.0 <= dt <= 1.0 / 20.0:
            raise ValueError(f"dt must be in [1/2000, 1/20] s, got {dt}")
        if not -90.0 < origin_lat_deg < 90.0 or not -180.0 <= origin_lon_deg <= 180.0:
            raise ValueError(f"origin ({origin_lat_deg}, {origin_lon_deg}) is not a valid lat/lon")
        self.dt = dt
        self.frame = LocalFrame(origin_lat_deg, origin_lon_deg)
        self.terrain_alt_m = terrain_alt_m
        jsbsim.FGJSBBase().debug_lvl = 0  # class-wide; must precede FGFDMExec to kill the banner
        fdm = jsbsim.FGFDMExec(str(model_root))
        fdm.set_debug_level(0)
        with _stdout_silenced():
            if not fdm.load_model(model):
                raise RuntimeError(f"JSBSim could not load model {model!r} from {model_root}")
        fdm.set_dt(dt)
        self.seed = seed
        self.fdm = fdm
        self._trim = Controls()
        self._crashed = False
        pm = fdm.get_property_manager()

        def node(name: str) -> jsbsim.FGPropertyNode:
            n = pm.get_node(name, False)
            if n is None:
                raise KeyError(name)
            return n

        # Cached nodes: reads (getters bound once) and writes.
        self._get = [node(n).get_double_value for n in (
            "simulation/sim-time-sec", "position/lat-geod-deg", "position/long-gc-deg",
            "position/h-sl-ft", "position/h-agl-ft", "attitude/phi-rad", "attitude/theta-rad",
            "attitude/psi-rad", "velocities/p-rad_sec", "velocities/q-rad_sec",
            "velocities/r-rad_sec", "velocities/vt-fps", "velocities/v-north-fps",
            "velocities/v-east-fps", "velocities/v-down-fps", "fcs/throttle-pos-norm",
        )]
        self._set_cmd = [node(n).set_double_value for n in (
            "fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
            "fcs/throttle-cmd-norm",
        )]
        self._h_agl = node("position/h-agl-ft").get_double_value
        self._run = fdm.run

    # ---- set-up -----------------------------------------------------------------------------

    def reset(
        self,
        north_m: float = 0.0,
        east_m: float = 0.0,
        alt_m: float = 100.0,
        heading_rad: float = 0.0,
        airspeed_mps: float = 12.0,
        wind_ne_mps: tuple[float, float] = (0.0, 0.0),
    ) -> AircraftState:
        """Start trimmed, wings level, at ``airspeed_mps`` true airspeed, in a steady wind.

        Turbulence is switched off (call ``set_turbulence`` after). Raises ``TrimError`` when
        the condition cannot be trimmed (the model trims from about 9 to 28 m/s).
        """
        wn, we = wind_ne_mps
        _finite("reset", north_m, east_m, alt_m, heading_rad, airspeed_mps, wn, we)
        if alt_m - self.terrain_alt_m < 5.0:
            raise ValueError(f"reset altitude {alt_m} m is less than 5 m above the terrain")
        f = self.fdm
        lat, lon = self.frame.ne_to_latlon(north_m, east_m)
        f["atmosphere/turb-type"] = 0
        f["atmosphere/wind-north-fps"] = 0.0
        f["atmosphere/wind-east-fps"] = 0.0
        f["atmosphere/wind-down-fps"] = 0.0
        f["ic/lat-geod-deg"] = lat
        f["ic/long-gc-deg"] = lon
        f["ic/terrain-elevation-ft"] = self.terrain_alt_m / FT
        f["ic/h-sl-ft"] = alt_m / FT
        f["ic/phi-deg"] = 0.0
        f["ic/theta-deg"] = 0.0
        f["ic/psi-true-deg"] = math.degrees(heading_rad)
        f["ic/p-rad_sec"] = 0.0
        f["ic/q-rad_sec"] = 0.0
        f["ic/r-rad_sec"] = 0.0
        # JSBSim 1.3.3 IC wind trap: the IC computes airspeed as ground + wind but the sim uses
        # ground - wind. Set the wind first, then the GROUND velocity = air + wind
        # (docs/jsbsim_sitl.md).
        f["ic/vw-mag-fps"] = math.hypot(wn, we) / FT
        f["ic/vw-dir-deg"] = math.degrees(math.atan2(we, wn))
        f["ic/vn-fps"] = (airspeed_mps * math.cos(heading_rad) + wn) / FT
        f["ic/ve-fps"] = (airspeed_mps * math.sin(heading_rad) + we) / FT
        f["ic/vd-fps"] = 0.0
        f["propulsion/set-running"] = -1
        f["simulation/randomseed"] = self.seed  # same seed, same turbulence, every reset
        f.reset_to_initial_conditions(0)
        try:
            with _stdout_silenced():
                f.do_trim(1)
        except jsbsim.TrimFailureError as exc:
            raise TrimError(
                f"cannot trim at {airspeed_mps:.1f} m/s, {alt_m:.0f} m, wind {wind_ne_mps}"
            ) from exc
        # Fold the trim surfaces into the plain commands so the autopilot owns them all.
        self._trim = Controls(
            aileron=f["fcs/roll-trim-cmd-norm"] + f["fcs/aileron-cmd-norm"],
            elevator=f["fcs/pitch-trim-cmd-norm"] + f["fcs/elevator-cmd-norm"],
            rudder=f["fcs/yaw-trim-cmd-norm"] + f["fcs/rudder-cmd-norm"],
            throttle=f["fcs/throttle-cmd-norm"],
        )
        for name in ("fcs/roll-trim-cmd-norm", "fcs/pitch-trim-cmd-norm", "fcs/yaw-trim-cmd-norm"):
            f[name] = 0.0
        self.apply(self._trim)
        self._crashed = False
        return self.state

    @property
    def trim(self) -> Controls:
        """The controls found by the last trim (the autopilot's bumpless starting point)."""
        return replace(self._trim)

    def set_wind(self, north_mps: float, east_mps: float, down_mps: float = 0.0) -> None:
        """Steady wind: velocity of the air mass (the direction it blows TOWARD)."""
        _finite("wind", north_mps, east_mps, down_mps)
        self.fdm["atmosphere/wind-north-fps"] = north_mps / FT
        self.fdm["atmosphere/wind-east-fps"] = east_mps / FT
        self.fdm["atmosphere/wind-down-fps"] = down_mps / FT

    def set_turbulence(self, severity: int, w20_mps: float) -> None:
        """MIL-SPEC (Dryden-form, JSBSim turb-type 3) turbulence; severity 0 switches it off.

        ``severity`` is the MIL-F-8785C probability-of-exceedance index 1..7 (3 = moderate),
        ``w20_mps`` the mean wind speed at 20 ft AGL that scales the low-altitude intensity.
        """
        _finite("turbulence", w20_mps)
        if not 0 <= severity <= 7 or w20_mps < 0.0:
            raise ValueError(f"turbulence severity must be 0..7 and w20 >= 0, got {severity}, "
                             f"{w20_mps}")
        f = self.fdm
        if severity == 0:
            f["atmosphere/turb-type"] = 0
            return
        f["atmosphere/turb-type"] = 3
        f["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20_mps / FT
        f["atmosphere/turbulence/milspec/severity"] = severity

    # ---- hot path ---------------------------------------------------------------------------

    def apply(self, c: Controls) -> None:
        """Write the commands without advancing time (they persist until the next write)."""
        s = self._set_cmd
        s[0](c.aileron)
        s[1](c.elevator)
        s[2](c.rudder)
        s[3](c.throttle)

    def run_step(self) -> None:
        """Advance one physics step on the current commands. Sets ``crashed`` on contact."""
        self._run()
        if self._h_agl() * FT < CRASH_AGL_M:
            self._crashed = True

    def step(self, c: Controls) -> None:
        """``apply(c)`` then ``run_step()``."""
        self.apply(c)
        self.run_step()

    @property
    def crashed(self) -> bool:
        """True once the airframe touched (or went below) the terrain since the last reset."""
        return self._crashed

    @property
    def t_s(self) -> float:
        return self._get[0]()

    def read_state(self, out: AircraftState) -> AircraftState:
        """Fill ``out`` in place from the cached property nodes (no allocation) and return it."""
        g = self._get
        lat = g[1]()
        lon = g[2]()
        out.t_s = g[0]()
        out.north_m, out.east_m = self.frame.to_ne(lat, lon)
        out.lat_deg = lat
        out.lon_deg = lon
        out.alt_m = g[3]() * FT
        out.h_agl_m = g[4]() * FT
        out.roll_rad = g[5]()
        out.pitch_rad = g[6]()
        yaw = wrap_2pi(g[7]())
        out.yaw_rad = yaw
        out.p_rad_s = g[8]()
        out.q_rad_s = g[9]()
        out.r_rad_s = g[10]()
        out.airspeed_mps = g[11]() * FT
        vn = g[12]() * FT
        ve = g[13]() * FT
        vd = g[14]() * FT
        out.vn_mps = vn
        out.ve_mps = ve
        out.vd_mps = vd
        gs = math.hypot(vn, ve)
        out.groundspeed_mps = gs
        out.course_rad = wrap_2pi(math.atan2(ve, vn)) if gs > 0.5 else yaw
        out.throttle = g[15]()
        out.climb_mps = -vd
        return out

    @property
    def state(self) -> AircraftState:
        """A fresh snapshot of the state (allocates; use ``read_state`` in loops)."""
        return self.read_state(AircraftState())
