"""One YAML schema for airframe, sensor layout, fusion, avoidance and the MAVLink link.

The same document drives the companion on the aircraft, the SITL and the layout optimiser
(a layout *is* a config). Loading validates every key and fails at start with a
``ConfigError`` that names the key, the value and the allowed range, so a typo never
reaches the air. Angles are degrees in YAML (the edge) and radians in the dataclasses
(the inside): read ``mount_yaw_rad``, never convert again downstream.

Each key is declared once, on its dataclass field (``key(...)``: YAML name, unit, bounds,
one-line description, degrees flag; choices are the field's ``Literal`` type). Parsing,
validation, ``dump_config`` and ``docs/configuration.md`` (``tools/config_reference.py``)
are all derived from that declaration; docs/configuration.md "Why this schema" says why
it is the standard library's ``dataclasses.field(metadata=...)`` and not a library.
"""

from __future__ import annotations

import math
import types
from dataclasses import MISSING, dataclass, field, fields, replace
from functools import cache
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

from companion import geometry
from companion.errors import ConfigError, ConfigFileError

SensorKind = Literal["laser", "lidar", "radar"]
SENSOR_KINDS: tuple[str, ...] = get_args(SensorKind)


# --------------------------------------------------------------------------- declaration

@dataclass(frozen=True)
class Key:
    """The declaration of one YAML key, kept in its dataclass field's metadata."""

    doc: str  # one line for docs/configuration.md
    yaml: str = ""  # the YAML name when it is not the field's (the degrees keys)
    unit: str = ""
    lo: float | None = None  # inclusive bounds of a number
    hi: float | None = None
    deg: bool = False  # degrees in YAML, radians in the field


_META = "companion.config"


def key(doc: str, default: Any = MISSING, *, yaml: str = "", unit: str = "",
        lo: float | None = None, hi: float | None = None, deg: bool = False) -> Any:
    """A dataclass field declaring one YAML key; ``default`` is in the YAML unit.

    (ruff's RUF009 cannot tell this is a field: the two non-scalar fields carry a noqa.)
    """
    if deg and isinstance(default, int | float):
        default = math.radians(default)
    meta = {_META: Key(doc, yaml, unit, lo, hi, deg)}
    return field(metadata=meta) if default is MISSING else field(default=default, metadata=meta)


@dataclass(frozen=True)
class Spec:
    """A declared key resolved against its field's type: what parsing and docs need."""

    attr: str  # dataclass field
    yaml: str  # YAML key
    key: Key
    type: str  # "int" | "float" | "choice" | "str" | "other" (parsed by its section)
    choices: tuple[Any, ...]
    default: Any  # MISSING when the key is required

    @property
    def allowed(self) -> str:
        """The allowed values as the docs and the errors state them."""
        if self.type == "choice":
            return ", ".join(map(str, self.choices))
        if self.type == "str":
            return "a non-empty string"
        if self.type == "bool":
            return "true or false"
        if self.type == "other":
            return "a mapping"
        return f"[{self.key.lo:g}, {self.key.hi:g}]"


_TYPES: dict[object, str] = {int: "int", float: "float", str: "str", bool: "bool"}
_SPECS: dict[type, tuple[Spec, ...]] = {}


def spec(cls: type) -> tuple[Spec, ...]:
    """The declared keys of a config dataclass, in field order (resolved once per class)."""
    if cls not in _SPECS:
        _SPECS[cls] = _resolve(cls)
    return _SPECS[cls]


def _resolve(cls: type) -> tuple[Spec, ...]:
    hints = get_type_hints(cls)
    out = []
    for f in fields(cls):
        k = f.metadata.get(_META)
        if k is None:
            continue
        tp = hints[f.name]
        if get_origin(tp) in (Union, types.UnionType):  # X | None: None keeps the default
            rest = [a for a in get_args(tp) if a is not type(None)]
            tp = rest[0] if len(rest) == 1 else None  # a union of sections: "other"
        choices: tuple[Any, ...] = get_args(tp) if get_origin(tp) is Literal else ()
        kind = "choice" if choices else _TYPES.get(tp, "other")
        out.append(Spec(f.name, k.yaml or f.name, k, kind, choices, f.default))
    return tuple(out)


# --------------------------------------------------------------------------- the schema

@dataclass(frozen=True)
class Airframe:
    """The aircraft as the 2-D kinematic model sees it."""

    speed_mps: float = key("cruise airspeed V of the 2-D model", 12.0, unit="m/s",
                           lo=3.0, hi=40.0)
    max_yaw_rate_rad_s: float = key("maximum turn rate ω_max (study default 168 °/s)", 168.0,
                                    yaml="max_yaw_rate_dps", unit="°/s", lo=1.0, hi=360.0,
                                    deg=True)
    wingspan_m: float = key("wingspan b (sizes R_c, docs/avoidance.md)", 2.4, unit="m",
                            lo=0.1, hi=10.0)
    max_roll_rad: float = key("bank limit; commanded roll is clamped to it", 45.0,
                              yaml="max_roll_deg", unit="°", lo=5.0, hi=80.0, deg=True)


@dataclass(frozen=True)
class SerialTransport:
    """An LW20/C on a serial port. YAML: ``transport: {kind: serial, port, baud, protocol}``."""

    port: str = key("serial device, e.g. /dev/ttyUSB0")
    baud: int = key("serial baud rate (LW20 default 115200)", 115200, unit="bit/s",
                    lo=300, hi=4_000_000)
    protocol: str = key("driver protocol: mmi or lwnx (LW20/C text or binary), or any "
                        "registered backend (docs/drivers.md)", "mmi")


@dataclass(frozen=True)
class CanTransport:
    """A radar on a CAN bus. YAML: ``transport: {kind: can, protocol, interface, ...}``."""

    protocol: str = key("driver protocol: usharp (µSharp Patch hub) or t79 (Ainstein "
                        "T-79), or any registered backend (docs/drivers.md)")
    interface: str = key("python-can interface: socketcan, slcan, virtual", "socketcan")
    channel: str = key("CAN channel, e.g. can0 or the slcan tty", "can0")
    bitrate: int = key("CAN bitrate ([undocumented] for the µSharp hub; 500 kbit/s assumed)",
                       500000, unit="bit/s", lo=10_000, hi=8_000_000)
    radar_id: int = key("T-79 CAN id offset 0-9; µSharp radar index 0-7", 0, lo=0, hi=9)
    azimuth_sign: int = key("T-79: sign applied to the wire azimuth, -1 or 1 (-1 as in "
                            "Ainstein's ROS driver; [inferred])", -1, lo=-1, hi=1)


Transport = SerialTransport | CanTransport
TRANSPORT_KINDS: dict[str, type[SerialTransport] | type[CanTransport]] = {
    "serial": SerialTransport, "can": CanTransport}


def transport_kind(transport: Transport | None) -> str:
    """The YAML ``kind`` of a transport: ``none`` (no device: the simulator), serial, can."""
    if transport is None:
        return "none"
    return "serial" if isinstance(transport, SerialTransport) else "can"


@dataclass(frozen=True)
class SensorConfig:
    """One sensor of the layout. ``mount_yaw_rad`` is CCW from the nose (ENU-style)."""

    id: str = key("unique name; default `<kind><index>`")
    kind: SensorKind = key("laser, lidar or radar: selects the defaults by kind")  # noqa: RUF009
    mount_yaw_rad: float = key("mounting yaw β, counter-clockwise from the nose (positive = "
                               "left)", 0.0, yaml="mount_yaw_deg", unit="°", lo=-180.0,
                               hi=180.0, deg=True)
    range_m: float = key("maximum range R_d", 100.0, unit="m", lo=0.5, hi=1000.0)
    fov_rad: float = key("horizontal field of view (laser: beam divergence)", 0.3,
                         yaml="fov_deg", unit="°", lo=0.0, hi=360.0, deg=True)
    accuracy_m: float = key("datasheet range accuracy A (σ_r = A/3)", 0.2, unit="m",
                            lo=1e-4, hi=10.0)
    rate_hz: float = key("measurement rate (LIDAR: scan rate)", 388.0, unit="Hz", lo=0.1,
                         hi=20000.0)
    angular_step_rad: float = key("LIDAR: one range every this many degrees", 0.5,
                                  yaml="angular_step_deg", unit="°", lo=0.01, hi=45.0,
                                  deg=True)
    angular_accuracy_rad: float | None = key(
        "bearing accuracy; if absent, derived from A at half range", None,
        yaml="angular_accuracy_deg", unit="°", lo=1e-4, hi=45.0, deg=True)
    transport: Transport | None = key("the device (below); none: the simulator", None)  # noqa: RUF009

    @property
    def sigma_range_m(self) -> float:
        """σ_r = A/3 (``companion.geometry.sigma_range``)."""
        return geometry.sigma_range(self.accuracy_m)

    @property
    def sigma_bearing_rad(self) -> float:
        """σ_α: from the angular accuracy if given, else cross-range A at half range, at 3σ."""
        if self.angular_accuracy_rad is not None:
            return geometry.sigma_from_angular_accuracy(self.angular_accuracy_rad)
        return geometry.sigma_bearing(self.accuracy_m, self.range_m)


@dataclass(frozen=True)
class FusionConfig:
    """Tracking and fusion parameters (docs/fusion.md)."""

    process_noise: Literal["dwna", "cwna"] = key(
        "process-noise model of the constant-velocity filter", "dwna")
    sigma_accel_mps2: float = key("process noise σ_a of the constant-velocity model", 2.0,
                                  unit="m/s²", lo=1e-3, hi=100.0)
    gate_chi2: float = key("Mahalanobis gate (χ², 2 dof; 9.21 = 99 %)", 9.21, lo=0.1,
                           hi=1000.0)
    confirm_m: int = key("a track is confirmed after M hits ...", 2, lo=1, hi=16)
    confirm_n: int = key("... out of N looks", 3, lo=1, hi=16)
    delete_after_s: float = key("a track without an update for this long is deleted", 1.0,
                                unit="s", lo=0.01, hi=60.0)
    max_tracks: int = key("track slots K per lane", 4, lo=1, hi=64)
    max_obstacle_speed_mps: float = key("initial velocity σ of a new track", 15.0,
                                        unit="m/s", lo=0.0, hi=100.0)
    radar_conversion: Literal["unbiased", "standard", "debiased", "identity"] = key(
        "radar polar-to-Cartesian conversion (unbiased: Mo 1998)", "unbiased")
    diameter_p: float = key("diameter filter: fraction p of the true size to reach (Eq. 2)",
                            0.99, lo=1e-6, hi=0.999999)
    diameter_n: int = key("diameter filter: in n cycles (G(0.99, 20) = 0.2057)", 20, lo=1,
                          hi=10000)
    min_diameter_m: float = key("diameter of a one-point cluster at least this (also "
                                "radar-only tracks)", 0.1, unit="m", lo=0.0, hi=100.0)
    fusion_mode: Literal["weighted", "sequential"] = key(
        "multi-sensor fusion (weighted: our reading of Gageik et al. 2015, docs/fusion.md)",
        "weighted")
    weight_smoothing: float = key("weighted filter: smoothing β of the weights", 0.3,
                                  lo=1e-3, hi=1.0)
    weight_tau: float = key("weighted filter: weights closer than τ are fused, else the best "
                            "is selected", 1.0, lo=0.0, hi=1000.0)
    reference_sigma_mps: float = key("σ of the ego-motion reference velocity", 0.3,
                                     unit="m/s", lo=0.0, hi=100.0)
    lidar_breakpoint_rad: float = key("LIDAR clustering breakpoint angle λ (Borges & Aldon, "
                                      "docs/fusion.md)", 10.0, yaml="lidar_breakpoint_deg",
                                      unit="°", lo=1.0, hi=89.0, deg=True)
    # √(E[a²]/2) for radii a ~ U(0.5, 2) m (docs/fusion.md "Single-beam lasers")
    laser_centre_sigma_m: float = key("fixed laser: σ of the offset between the surface hit "
                                      "and the centre", 0.94, unit="m", lo=0.0, hi=100.0)
    # (π/4)·E[a] for a ~ U(0.5, 2) m (docs/fusion.md "Single-beam lasers")
    laser_centre_depth_m: float = key("fixed laser: the centre is taken this far beyond the "
                                      "surface hit, along the beam", 0.98, unit="m", lo=0.0,
                                      hi=100.0)
    laser_lateral_velocity_gain: float = key(
        "fixed laser: share of the across-beam velocity gain kept (0 = the beam moves no "
        "velocity sideways, 1 = the plain Kalman gain)", 0.75, lo=0.0, hi=1.0)


@dataclass(frozen=True)
class AvoidanceConfig:
    """Potential-field and CPA parameters (docs/avoidance.md).

    Radii are margins measured from the obstacle's *surface* (its estimated radius is
    added per track), so the paper's 2:3:6 figure values map to ``r_c_m``, ``r_s_m``,
    ``r_a_m``.
    """

    alpha_pf: float = key("weight α_PF of the attractive field (Eq. 7)", 0.7, lo=0.0, hi=1.0)
    r_c_m: float = key("collision margin R_c from the obstacle surface", 2.0, unit="m",
                       lo=0.0, hi=1000.0)
    r_s_m: float = key("safety margin R_s from the obstacle surface", 3.0, unit="m", lo=0.0,
                       hi=1000.0)
    r_a_m: float = key("action margin R_a: the repulsive field starts here", 6.0, unit="m",
                       lo=0.0, hi=5000.0)
    swirl_gain: float = key("swirl gain S_m; > 1 so the swirl beats the attraction inside R_s",
                            2.0, lo=1.0001, hi=1000.0)
    cutoff_rad: float = key("cut-off angle θ_c: obstacles behind it do not repel", 90.0,
                            yaml="cutoff_deg", unit="°", lo=0.0, hi=180.0, deg=True)
    look_ahead_s: float = key("CPA look-ahead T_look cap", 10.0, unit="s", lo=0.1, hi=600.0)
    head_on_side: Literal["right", "left"] = key("side to pass a head-on obstacle", "right")
    swirl_side: Literal["cpa", "goal"] = key(
        "swirl side: from the CPA [PROP], or the paper's geometric rule (docs/avoidance.md "
        "\"Swirl side\")", "cpa")
    waypoint_radius_m: float | None = key("waypoint switching radius; default max(R_s, "
                                          "V/ω_max)", None, unit="m", lo=0.1, hi=10000.0)


@dataclass(frozen=True)
class ScoringConfig:
    """How a flight is scored: physical zones of the *true* obstacles (docs/simulation.md
    "Scoring"), never the guidance margins, so widening ``avoidance`` for safety does not
    move the goalposts.

    R_c(i) = r_i + ``uav_half_span_m`` (the study: "the collision radius is the obstacle's
    own circle", a point UAV) and R_s(i) = R_c(i) + ``safety_margin_m``.
    """

    safety_margin_m: float = key("R_s = R_c + this: the safety zone a close call breaches",
                                 2.0, unit="m", lo=0.0, hi=1000.0)
    uav_half_span_m: float = key("added to the obstacle's circle for R_c (a real airframe's "
                                 "half-span; 0 = the study's point UAV)", 0.0, unit="m",
                                 lo=0.0, hi=100.0)


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing of the link (docs/companion.md "Signing")."""

    key_file: str = key("the 32-byte secret key: raw bytes, 64 hex digits or a MAVProxy "
                        "passphrase (docs/companion.md \"Signing\")")
    link_id: int = key("this link's signing link id", 0, lo=0, hi=255)
    accept_unsigned: bool = key("also accept unsigned frames (off: counted and dropped)",
                                False)


@dataclass(frozen=True)
class MavlinkConfig:
    """The autopilot link of the companion (docs/companion.md)."""

    endpoint: str = key("pymavlink connection string", "udpin:127.0.0.1:14560")
    flavour: Literal["ardupilot", "px4"] = key(
        "autopilot: ardupilot (GUIDED) or px4 (fixed-wing OFFBOARD, docs/companion.md "
        "\"PX4\")", "ardupilot")
    source_system: int = key("MAVLink system id (the autopilot's)", 1, lo=1, hi=255)
    source_component: int = key("MAVLink component id (191 = onboard computer)", 191, lo=1,
                                hi=255)
    autopilot_sysid: int | None = key("the autopilot's MAVLink system id; default: "
                                      "source_system", None, lo=1, hi=255)
    autopilot_compid: int = key("the autopilot's component id; 0 = any component of that "
                                "sysid", 1, lo=0, hi=255)
    autopilot: Literal["ardupilotmega", "px4", "any"] = key(
        "HEARTBEAT.autopilot locked on (the flavour's: ardupilotmega or px4); any = any "
        "but INVALID (docs/companion.md)", "ardupilotmega")
    guidance_rate_hz: float = key("rate of the fusion + guidance step and of roll setpoints",
                                  10.0, unit="Hz", lo=0.5, hi=100.0)
    steering: Literal["heading", "attitude"] = key(
        "GUIDED_CHANGE_HEADING (43002), or a SET_ATTITUDE_TARGET stream (roll only on "
        "ArduPlane; px4 takes attitude only)", "heading")
    hand_back_s: float = key("disengaged for this long before AUTO is restored", 3.0,
                             unit="s", lo=0.0, hi=120.0)
    course_resend_deg: float = key("43002 is re-sent when the course changes by more than "
                                   "this", 5.0, unit="°", lo=0.1, hi=90.0)
    course_refresh_s: float = key("... or at least this often", 2.0, unit="s", lo=0.1, hi=60.0)
    lateral_accel_min_mps2: float = key("floor of 43002's lateral-acceleration limit "
                                        "(param3)", 5.0, unit="m/s²", lo=0.05, hi=50.0)
    offboard_prestream_s: float = key("px4: setpoints streamed this long before OFFBOARD is "
                                      "requested", 1.0, unit="s", lo=0.5, hi=10.0)
    offboard_thrust: float = key("px4: SET_ATTITUDE_TARGET thrust in level flight "
                                 "(≈ FW_THR_TRIM)", 0.5, lo=0.05, hi=1.0)
    offboard_pitch_trim_rad: float = key("px4: pitch of level flight at that thrust", 2.0,
                                         yaml="offboard_pitch_trim_deg", unit="°", lo=-10.0,
                                         hi=15.0, deg=True)
    offboard_max_pitch_rad: float = key("px4: |pitch| sent by the altitude hold at most", 15.0,
                                        yaml="offboard_max_pitch_deg", unit="°", lo=1.0,
                                        hi=30.0, deg=True)
    ego_timeout_s: float = key("ego state older than this: do not engage, hand back if "
                               "engaged", 1.0, unit="s", lo=0.05, hi=10.0)
    sensor_timeout_s: float = key("a sensor silent for this long is stale (same failsafe)",
                                  1.0, unit="s", lo=0.05, hi=10.0)
    ack_timeout_s: float = key("a command without COMMAND_ACK after this counts as refused",
                               1.0, unit="s", lo=0.05, hi=10.0)
    max_peers: int = key("udpin: UDP peers answered besides the autopilot (docs/companion.md "
                         "\"Link\")", 8, lo=1, hi=1024)
    signing: SigningConfig | None = key("MAVLink 2 signing; absent: off", None)  # noqa: RUF009


@dataclass(frozen=True)
class PlausibilityConfig:
    """Sensor plausibility: stuck, noise burst, out-of-spec rate (docs/companion.md
    "Sensor plausibility"). A flagged sensor is left out of fusion and counts as a
    failsafe reason, as a stale one does, until it recovers."""

    enabled: bool = key("check every sensor's readings and exclude a faulty one", True)
    stuck_sigmas: float = key("stuck: returns within ± this many σ_r of their run's mean "
                              "are one value (at least 2 cm)", 4.0, lo=1.0, hi=100.0)
    stuck_after_s: float = key("stuck: one value for this long ...", 1.0, unit="s",
                               lo=0.05, hi=60.0)
    stuck_min_travel_m: float = key("... while the aircraft flew this far along the beam",
                                    5.0, unit="m", lo=0.1, hi=1000.0)
    burst_sigmas: float = key("burst: a jump beyond (V + fusion.max_obstacle_speed_mps)·dt "
                              "+ this many σ_r·√2 is impossible", 4.0, lo=0.0, hi=100.0)
    burst_window_s: float = key("burst: the window the impossible jumps are counted in",
                                0.5, unit="s", lo=0.01, hi=10.0)
    burst_max_jumps: int = key("burst: more impossible jumps than this in the window", 3,
                               lo=1, hi=10000)
    rate_window_s: float = key("rate: measured over this window", 1.0, unit="s", lo=0.1,
                               hi=60.0)
    rate_tolerance: float = key("rate: out of spec below min(rate_hz, guidance_rate_hz)/this "
                                "or above rate_hz·this", 2.0, lo=1.01, hi=1000.0)
    recover_after_s: float = key("a flagged sensor is back in fusion after this long "
                                 "without any of its faults", 1.0, unit="s", lo=0.0, hi=60.0)


@dataclass(frozen=True)
class GcsConfig:
    """What the companion sends for the ground station (docs/companion.md "Seen from the
    ground"): texts, the obstacle sectors and the tracks as ADS-B targets, rate-bounded so
    a telemetry radio is not flooded."""

    statustext: bool = key("send STATUSTEXT on start, sensor, failsafe, engage, hand-back "
                           "and refusal events", True)
    statustext_per_s: float = key("STATUSTEXT at most this many per second on average",
                                  2.0, unit="1/s", lo=0.1, hi=50.0)
    statustext_burst: int = key("... and at most this many at once", 4, lo=1, hi=16)
    obstacle_distance_hz: float = key("OBSTACLE_DISTANCE rate (72 sectors of 5°); 0 = off",
                                      5.0, unit="Hz", lo=0.0, hi=50.0)
    adsb_hz: float = key("ADSB_VEHICLE rate, one per confirmed track; 0 = off", 2.0,
                         unit="Hz", lo=0.0, hi=20.0)


@dataclass(frozen=True)
class Config:
    """The whole document."""

    airframe: Airframe = field(default_factory=Airframe)
    sensors: tuple[SensorConfig, ...] = ()
    fusion: FusionConfig = field(default_factory=FusionConfig)
    avoidance: AvoidanceConfig = field(default_factory=AvoidanceConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    scoring: ScoringConfig = field(default_factory=ScoringConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    gcs: GcsConfig = field(default_factory=GcsConfig)

    def with_sensors(self, sensors: tuple[SensorConfig, ...]) -> Config:
        """A copy with another layout (the optimiser's move)."""
        return replace(self, sensors=sensors)


#: Sensor defaults by kind, in YAML units (study Table 1); a layout overrides any of them.
SENSOR_DEFAULTS: dict[str, dict[str, float]] = {
    "laser": {"range_m": 100.0, "fov_deg": 0.3, "accuracy_m": 0.2, "rate_hz": 388.0},
    "lidar": {"range_m": 100.0, "fov_deg": 70.0, "accuracy_m": 0.2, "rate_hz": 50.0,
              "angular_step_deg": 0.5},
    "radar": {"range_m": 120.0, "fov_deg": 50.0, "accuracy_m": 0.22, "rate_hz": 90.0},
}
#: The sections of the document after ``sensors``, by YAML key.
SECTIONS: dict[str, type] = {"airframe": Airframe, "fusion": FusionConfig,
                             "avoidance": AvoidanceConfig, "mavlink": MavlinkConfig,
                             "scoring": ScoringConfig, "plausibility": PlausibilityConfig,
                             "gcs": GcsConfig}


# --------------------------------------------------------------------------- validation

def _number(key: str, value: object, lo: float, hi: float, integer: bool) -> float | int:
    allowed = f"{'an integer' if integer else 'a number'} in [{lo:g}, {hi:g}]"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(key, value, allowed)
    if integer and not float(value).is_integer():
        raise ConfigError(key, value, allowed)
    if not math.isfinite(float(value)) or not lo <= value <= hi:
        raise ConfigError(key, value, allowed)
    return int(value) if integer else float(value)


def _value(name: str, s: Spec, value: object) -> Any:
    """One YAML value checked against its declaration (radians out for a degrees key)."""
    if s.type == "choice":
        if value not in s.choices:
            raise ConfigError(name, value, "one of " + s.allowed)
        return value
    if s.type == "str":
        if not isinstance(value, str) or not value:
            raise ConfigError(name, value, s.allowed)
        return value
    if s.type == "bool":
        if not isinstance(value, bool):
            raise ConfigError(name, value, s.allowed)
        return value
    assert s.key.lo is not None and s.key.hi is not None, f"{s.attr} declares no bounds"
    v = _number(name, value, s.key.lo, s.key.hi, s.type == "int")
    return math.radians(v) if s.key.deg else v


def _mapping(key: str, value: object) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(key, value, "a mapping")
    return value


def _kwargs(prefix: str, data: dict[str, Any], specs: tuple[Spec, ...],
            scope: str = "") -> dict[str, Any]:
    """Validate one mapping against its declared keys; unknown keys are errors (typos).

    Keys declared with another type (``other``) are left to the caller. ``None`` for a
    number keeps its default, as an empty YAML value reads. ``scope`` names a transport
    kind in the messages (its ``kind`` key is read by the caller).
    """
    known = {s.yaml for s in specs} | ({"kind"} if scope else set())
    for k in data:
        if k not in known:
            raise ConfigError(f"{prefix}.{k}", data[k], "one of the keys "
                              + (f"of {scope}: " if scope else "") + ", ".join(sorted(known)))
    kwargs: dict[str, Any] = {}
    for s in specs:
        if s.type == "other" or s.yaml not in data:
            continue
        value = data[s.yaml]
        if value is None and s.type in ("int", "float"):
            continue
        kwargs[s.attr] = _value(f"{prefix}.{s.yaml}", s, value)
    for s in specs:
        if s.default is MISSING and s.attr not in kwargs:
            allowed = ("one of " if s.type == "choice" else "") + s.allowed
            raise ConfigError(f"{prefix}.{s.yaml}", None,
                              f"{allowed} (required{' by ' + scope if scope else ''})")
    return kwargs


@cache
def _any_transport_specs() -> tuple[Spec, ...]:
    """The keys of every transport kind; a shared key allows the union of the choices."""
    merged: dict[str, Spec] = {}
    for cls in TRANSPORT_KINDS.values():
        for s in spec(cls):
            if s.yaml in merged:
                s = replace(s, choices=merged[s.yaml].choices + s.choices)
            merged[s.yaml] = replace(s, default=None)  # nothing is required of no device
    return tuple(merged.values())


def _transport(key: str, raw: object) -> Transport | None:
    """``kind: serial | can`` builds that transport; ``none`` (or no kind) is no device.

    Without a device the other keys are still checked (a typo is an error) and unused, as
    in the fast-time simulator, which reads no transport.
    """
    data = _mapping(key, raw)
    kind = data.get("kind", "none")
    if kind not in ("none", *TRANSPORT_KINDS):
        raise ConfigError(f"{key}.kind", kind, "one of none, " + ", ".join(TRANSPORT_KINDS))
    rest = {k: v for k, v in data.items() if k != "kind"}
    if kind == "none":
        _kwargs(key, rest, _any_transport_specs(), "any transport")
        return None
    cls = TRANSPORT_KINDS[kind]
    kwargs = _kwargs(key, rest, spec(cls), f"a {kind} transport")
    if kwargs.get("azimuth_sign") == 0:
        raise ConfigError(f"{key}.azimuth_sign", data["azimuth_sign"], "-1 or 1")
    return cls(**kwargs)


def _sensor(key: str, raw: object, seen: set[str]) -> SensorConfig:
    data = dict(_mapping(key, raw))
    kind = data.get("kind")
    if kind not in SENSOR_KINDS:
        raise ConfigError(f"{key}.kind", kind, "one of " + ", ".join(SENSOR_KINDS))
    sid = data.get("id", f"{kind}{len(seen)}")
    if not isinstance(sid, str) or not sid:
        raise ConfigError(f"{key}.id", sid, "a non-empty string")
    if sid in seen:
        raise ConfigError(f"{key}.id", sid, "an id not used by another sensor")
    seen.add(sid)
    merged = {**SENSOR_DEFAULTS[kind], **data, "id": sid}
    kwargs = _kwargs(key, merged, spec(SensorConfig))
    if "transport" in data:
        kwargs["transport"] = _transport(f"{key}.transport", data["transport"])
    return SensorConfig(**kwargs)


def _section(prefix: str, raw: object, cls: type) -> Any:
    """One section, then the rules between its keys (a key's own range is declared)."""
    data = _mapping(prefix, raw)
    kwargs = _kwargs(prefix, data, spec(cls))
    if cls is MavlinkConfig and data.get("signing") is not None:
        kwargs["signing"] = _section(f"{prefix}.signing", data["signing"], SigningConfig)
    obj = cls(**kwargs)
    if isinstance(obj, FusionConfig) and obj.confirm_m > obj.confirm_n:
        raise ConfigError("fusion.confirm_m", obj.confirm_m,
                          f"at most fusion.confirm_n = {obj.confirm_n}")
    if isinstance(obj, AvoidanceConfig) and not obj.r_c_m < obj.r_s_m < obj.r_a_m:
        raise ConfigError("avoidance.r_s_m", obj.r_s_m,
                          f"r_c_m ({obj.r_c_m:g}) < r_s_m < r_a_m ({obj.r_a_m:g})")
    return obj


def parse_config(doc: object) -> Config:
    """Validate a parsed YAML document (a mapping) and build the ``Config``."""
    top = _mapping("<document>", doc)
    allowed_top = [f.name for f in fields(Config)]
    for k in top:
        if k not in allowed_top:
            raise ConfigError(k, top[k], "one of the top-level keys " + ", ".join(allowed_top))
    airframe = _section("airframe", top.get("airframe"), Airframe)
    raw_sensors = top.get("sensors") or []
    if not isinstance(raw_sensors, list):
        raise ConfigError("sensors", raw_sensors, "a list of sensors")
    seen: set[str] = set()
    sensors = tuple(_sensor(f"sensors[{i}]", s, seen) for i, s in enumerate(raw_sensors))
    rest = {name: _section(name, top.get(name), cls) for name, cls in SECTIONS.items()
            if cls is not Airframe}
    return Config(airframe=airframe, sensors=sensors, **rest)


class _StrictLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader, refusing a key given twice in one mapping.

    PyYAML silently keeps the last of two equal keys, so ``range_m: 100`` left above an
    edited ``range_m: 10`` would win or lose by position; the YAML spec requires unique
    keys. The error names the dotted key and the line of its first use.
    """

    def construct_document(self, node: yaml.Node) -> Any:
        _refuse_duplicates(node, "", set())
        return super().construct_document(node)


def _refuse_duplicates(node: yaml.Node, path: str, visited: set[int]) -> None:
    if id(node) in visited:  # an alias: checked where its anchor is
        return
    visited.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first: dict[str, int] = {}
        for k, v in node.value:
            name = f"{path}.{k.value}" if path else str(k.value)
            if isinstance(k, yaml.ScalarNode):
                if k.value in first:
                    raise ConfigError(
                        name, v.value if isinstance(v, yaml.ScalarNode) else "...",
                        f"a key given once (first on line {first[k.value] + 1})")
                first[k.value] = k.start_mark.line
            _refuse_duplicates(v, name, visited)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _refuse_duplicates(item, f"{path}[{i}]", visited)


def _read(p: Path) -> str:
    """The file's text; a ``ConfigFileError`` (one line, naming the file) if there is none."""
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        problem = "no such file"
    except IsADirectoryError:
        problem = "is a directory, not a YAML file"
    except UnicodeDecodeError as exc:
        problem = (f"not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset "
                   f"{exc.start})")
    except OSError as exc:  # permission denied, an unreadable device, ...
        problem = f"cannot be read ({exc.strerror or exc})"
    raise ConfigFileError(p, problem) from None


def load_yaml(path: str | Path) -> Any:
    """The YAML document of a file, read strictly: a ``ConfigFileError`` (one line, naming
    the file) if it cannot be read, is not YAML or is empty; a ``ConfigError`` naming a key
    given twice. Shared by every YAML file the project reads (configs, the catalogue)."""
    p = Path(path)
    try:
        doc = yaml.load(_read(p), Loader=_StrictLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or exc
        raise ConfigFileError(p, f"not valid YAML{where}: {problem}") from exc
    if doc is None:
        raise ConfigFileError(p, "is empty (no YAML mapping in it)")
    return doc


def load_config(path: str | Path) -> Config:
    """Read and validate a YAML config file; errors name the file and the key.

    A file that cannot be read (missing, a directory, not UTF-8), is empty (nothing but
    comments) or is not YAML is a ``ConfigFileError``; a duplicate key or a bad value a
    ``ConfigError`` naming the key.
    """
    return parse_config(load_yaml(path))


def _dump(obj: object) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for s in spec(type(obj)):
        v = getattr(obj, s.attr)
        if v is not None and s.type != "other":
            out[s.yaml] = round(math.degrees(v), 9) if s.key.deg else v
    return out


def dump_config(cfg: Config) -> dict[str, Any]:
    """The YAML-ready mapping of a config (degrees at the edge); ``parse_config`` inverts it."""
    sensors = []
    for s in cfg.sensors:
        d = _dump(s)
        if s.transport is not None:
            d["transport"] = {"kind": transport_kind(s.transport), **_dump(s.transport)}
        sensors.append(d)
    out: dict[str, Any] = {"airframe": _dump(cfg.airframe), "sensors": sensors,
                           **{name: _dump(getattr(cfg, name)) for name in SECTIONS
                              if name != "airframe"}}
    if cfg.mavlink.signing is not None:
        out["mavlink"]["signing"] = _dump(cfg.mavlink.signing)
    return out
