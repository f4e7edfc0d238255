"""One YAML schema for airframe, sensor layout, fusion, avoidance and the MAVLink link.

The same document drives the companion on the aircraft, the SITL and the layout optimiser
(a layout *is* a config). Loading validates every key and fails at start with a
``ConfigError`` that names the key, the value and the allowed range, so a typo never
reaches the air. Angles are degrees in YAML (the edge) and radians in the dataclasses
(the inside): read ``mount_yaw_rad``, never convert again downstream.

Defaults come from ``shared/spec/model.md`` and ``math.md`` ([P] study values, [PROP]
project proposals); see ``docs/configuration.md`` for the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

import yaml

from companion.errors import ConfigError
from companion.fusion import noise

SensorKind = Literal["laser", "lidar", "radar"]
SENSOR_KINDS: tuple[str, ...] = ("laser", "lidar", "radar")
CONVERSIONS: tuple[str, ...] = ("unbiased", "standard", "debiased", "identity")
PROCESS_NOISE_MODELS: tuple[str, ...] = ("dwna", "cwna")
AUTOPILOT_FLAVOURS: tuple[str, ...] = ("ardupilot", "px4")
FUSION_MODES: tuple[str, ...] = ("weighted", "sequential")
HEAD_ON_SIDES: tuple[str, ...] = ("right", "left")
SWIRL_SIDES: tuple[str, ...] = ("cpa", "goal")  # docs/avoidance.md "Swirl side"
STEERING_MODES: tuple[str, ...] = ("heading", "attitude")  # docs/companion.md "Steering"


@dataclass(frozen=True)
class Airframe:
    """The aircraft as the 2-D kinematic model sees it."""

    speed_mps: float = 12.0
    max_yaw_rate_rad_s: float = math.radians(168.0)
    wingspan_m: float = 2.4
    max_roll_rad: float = math.radians(45.0)


@dataclass(frozen=True)
class TransportConfig:
    """Where a real device is plugged in. Unused by the fast-time simulator.

    ``kind`` is ``serial`` (``port``, ``baud``) or ``can`` (``interface`` as python-can
    names it: socketcan, slcan, virtual; ``channel``; ``bitrate``).
    """

    kind: str = "none"
    port: str = ""
    baud: int = 115200
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 500000
    protocol: str = ""  # LW20: "mmi" | "lwnx"; radar: "usharp" | "t79"
    radar_id: int = 0  # T-79 CAN id offset 0..9, µSharp radar index 0..7
    azimuth_sign: int = -1  # T-79: sign applied to the wire azimuth ([inferred], see docs)


@dataclass(frozen=True)
class SensorConfig:
    """One sensor of the layout. ``mount_yaw_rad`` is CCW from the nose (ENU-style)."""

    id: str
    kind: SensorKind
    mount_yaw_rad: float = 0.0
    range_m: float = 100.0
    fov_rad: float = math.radians(0.3)
    accuracy_m: float = 0.2
    rate_hz: float = 388.0
    angular_step_rad: float = math.radians(0.5)
    angular_accuracy_rad: float | None = None  # None: derive from accuracy at half range
    transport: TransportConfig = field(default_factory=TransportConfig)

    @property
    def sigma_range_m(self) -> float:
        """σ_r = A/3 (math.md §0; companion.fusion.noise)."""
        return noise.sigma_range(self.accuracy_m)

    @property
    def sigma_bearing_rad(self) -> float:
        """σ_α: from the angular accuracy if given, else cross-range A at half range, at 3σ."""
        if self.angular_accuracy_rad is not None:
            return noise.sigma_from_angular_accuracy(self.angular_accuracy_rad)
        return noise.sigma_bearing(self.accuracy_m, self.range_m)


@dataclass(frozen=True)
class FusionConfig:
    """Tracking and fusion parameters (math.md §1, (a)-(c))."""

    process_noise: str = "dwna"
    sigma_accel_mps2: float = 2.0
    gate_chi2: float = 9.21
    confirm_m: int = 2
    confirm_n: int = 3
    delete_after_s: float = 1.0
    max_tracks: int = 4
    max_obstacle_speed_mps: float = 15.0
    radar_conversion: str = "unbiased"
    diameter_p: float = 0.99
    diameter_n: int = 20
    min_diameter_m: float = 0.1
    fusion_mode: str = "weighted"
    weight_smoothing: float = 0.3
    weight_tau: float = 1.0
    reference_sigma_mps: float = 0.3
    lidar_breakpoint_rad: float = math.radians(10.0)  # Borges & Aldon λ, docs/fusion.md
    # σ of the unknown offset from a single beam's surface hit to the obstacle centre
    # (docs/fusion.md "Single-beam lasers"): √(E[a²]/2) for radii a ~ U(0.5, 2) m (Table 4).
    laser_centre_sigma_m: float = 0.94


@dataclass(frozen=True)
class AvoidanceConfig:
    """Potential-field and CPA parameters (math.md (d), (e)).

    Radii are margins measured from the obstacle's *surface* (its estimated radius is
    added per track), so the paper's 2:3:6 figure values map to ``r_c_m``, ``r_s_m``,
    ``r_a_m``.
    """

    alpha_pf: float = 0.7
    r_c_m: float = 2.0
    r_s_m: float = 3.0
    r_a_m: float = 6.0
    swirl_gain: float = 2.0
    cutoff_rad: float = math.radians(90.0)
    look_ahead_s: float = 10.0
    head_on_side: str = "right"
    swirl_side: str = "cpa"  # [PROP]; "goal" = the paper's geometric rule, docs/avoidance.md
    waypoint_radius_m: float | None = None  # None: max(R_s, V/ω_max)


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing of the link (docs/companion.md "Signing")."""

    key_file: str
    link_id: int = 0
    accept_unsigned: bool = False


@dataclass(frozen=True)
class MavlinkConfig:
    """The autopilot link of the companion."""

    endpoint: str = "udpin:127.0.0.1:14560"
    flavour: str = "ardupilot"
    source_system: int = 1
    source_component: int = 191
    guidance_rate_hz: float = 10.0
    # The companion app's steering and hand-back (docs/companion.md).
    steering: str = "heading"  # GUIDED_CHANGE_HEADING (43002) or SET_ATTITUDE_TARGET roll
    hand_back_s: float = 3.0  # disengaged this long -> DO_SET_MODE AUTO
    course_resend_deg: float = 5.0  # re-send 43002 when the course moves more than this
    course_refresh_s: float = 2.0  # ... or this long after the last send
    course_lead_s: float = 1.0  # a turn at the rate limit aims this far ahead
    lateral_accel_min_mps2: float = 5.0  # floor of 43002 param3 (0 hardly turns)
    ego_timeout_s: float = 1.0  # no position/velocity this long -> failsafe
    sensor_timeout_s: float = 1.0  # a sensor silent this long -> failsafe
    ack_timeout_s: float = 1.0  # a mode change not acknowledged in this time is re-sent
    max_peers: int = 8  # udpin: UDP peers answered besides the autopilot (docs/companion.md)
    signing: SigningConfig | None = None


@dataclass(frozen=True)
class Config:
    """The whole document."""

    airframe: Airframe = field(default_factory=Airframe)
    sensors: tuple[SensorConfig, ...] = ()
    fusion: FusionConfig = field(default_factory=FusionConfig)
    avoidance: AvoidanceConfig = field(default_factory=AvoidanceConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)

    def with_sensors(self, sensors: tuple[SensorConfig, ...]) -> Config:
        """A copy with another layout (the optimiser's move)."""
        return replace(self, sensors=sensors)


# --------------------------------------------------------------------------- validation

# (yaml key, dataclass field, lower, upper, degrees->radians)
_Rule = tuple[str, str, float, float, bool]

_AIRFRAME: tuple[_Rule, ...] = (
    ("speed_mps", "speed_mps", 3.0, 40.0, False),
    ("max_yaw_rate_dps", "max_yaw_rate_rad_s", 1.0, 360.0, True),
    ("wingspan_m", "wingspan_m", 0.1, 10.0, False),
    ("max_roll_deg", "max_roll_rad", 5.0, 80.0, True),
)
_SENSOR: tuple[_Rule, ...] = (
    ("mount_yaw_deg", "mount_yaw_rad", -180.0, 180.0, True),
    ("range_m", "range_m", 0.5, 1000.0, False),
    ("fov_deg", "fov_rad", 0.0, 360.0, True),
    ("accuracy_m", "accuracy_m", 1e-4, 10.0, False),
    ("rate_hz", "rate_hz", 0.1, 20000.0, False),
    ("angular_step_deg", "angular_step_rad", 0.01, 45.0, True),
    ("angular_accuracy_deg", "angular_accuracy_rad", 1e-4, 45.0, True),
)
_FUSION: tuple[_Rule, ...] = (
    ("sigma_accel_mps2", "sigma_accel_mps2", 1e-3, 100.0, False),
    ("gate_chi2", "gate_chi2", 0.1, 1000.0, False),
    ("confirm_m", "confirm_m", 1, 16, False),
    ("confirm_n", "confirm_n", 1, 16, False),
    ("delete_after_s", "delete_after_s", 0.01, 60.0, False),
    ("max_tracks", "max_tracks", 1, 64, False),
    ("max_obstacle_speed_mps", "max_obstacle_speed_mps", 0.0, 100.0, False),
    ("diameter_p", "diameter_p", 1e-6, 0.999999, False),
    ("diameter_n", "diameter_n", 1, 10000, False),
    ("min_diameter_m", "min_diameter_m", 0.0, 100.0, False),
    ("weight_smoothing", "weight_smoothing", 1e-3, 1.0, False),
    ("weight_tau", "weight_tau", 0.0, 1000.0, False),
    ("reference_sigma_mps", "reference_sigma_mps", 0.0, 100.0, False),
    ("lidar_breakpoint_deg", "lidar_breakpoint_rad", 1.0, 89.0, True),
    ("laser_centre_sigma_m", "laser_centre_sigma_m", 0.0, 100.0, False),
)
_AVOID: tuple[_Rule, ...] = (
    ("alpha_pf", "alpha_pf", 0.0, 1.0, False),
    ("r_c_m", "r_c_m", 0.0, 1000.0, False),
    ("r_s_m", "r_s_m", 0.0, 1000.0, False),
    ("r_a_m", "r_a_m", 0.0, 5000.0, False),
    ("swirl_gain", "swirl_gain", 1.0001, 1000.0, False),
    ("cutoff_deg", "cutoff_rad", 0.0, 180.0, True),
    ("look_ahead_s", "look_ahead_s", 0.1, 600.0, False),
    ("waypoint_radius_m", "waypoint_radius_m", 0.1, 10000.0, False),
)
_MAVLINK: tuple[_Rule, ...] = (
    ("source_system", "source_system", 1, 255, False),
    ("source_component", "source_component", 1, 255, False),
    ("guidance_rate_hz", "guidance_rate_hz", 0.5, 100.0, False),
    ("hand_back_s", "hand_back_s", 0.0, 120.0, False),
    ("course_resend_deg", "course_resend_deg", 0.1, 90.0, False),
    ("course_refresh_s", "course_refresh_s", 0.1, 60.0, False),
    ("course_lead_s", "course_lead_s", 0.0, 10.0, False),
    ("lateral_accel_min_mps2", "lateral_accel_min_mps2", 0.05, 50.0, False),
    ("ego_timeout_s", "ego_timeout_s", 0.05, 10.0, False),
    ("sensor_timeout_s", "sensor_timeout_s", 0.05, 10.0, False),
    ("ack_timeout_s", "ack_timeout_s", 0.05, 10.0, False),
    ("max_peers", "max_peers", 1, 1024, False),
)
_INT_FIELDS = {
    "confirm_m", "confirm_n", "max_tracks", "diameter_n", "source_system", "source_component",
    "baud", "bitrate", "radar_id", "azimuth_sign", "max_peers",
}


def _number(key: str, value: object, lo: float, hi: float, integer: bool) -> float | int:
    allowed = f"{'an integer' if integer else 'a number'} in [{lo:g}, {hi:g}]"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(key, value, allowed)
    if integer and not float(value).is_integer():
        raise ConfigError(key, value, allowed)
    if not math.isfinite(float(value)) or not lo <= value <= hi:
        raise ConfigError(key, value, allowed)
    return int(value) if integer else float(value)


def _choice(key: str, value: object, options: tuple[str, ...]) -> str:
    if value not in options:
        raise ConfigError(key, value, "one of " + ", ".join(options))
    return str(value)


def _mapping(key: str, value: object) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(key, value, "a mapping")
    return value


def _kwargs(prefix: str, raw: object, rules: tuple[_Rule, ...],
            extra: dict[str, Any]) -> dict[str, Any]:
    """Validate one mapping against its rules; unknown keys are errors (typos)."""
    data = dict(_mapping(prefix, raw))
    known = {r[0] for r in rules} | set(extra)
    for k in data:
        if k not in known:
            raise ConfigError(f"{prefix}.{k}", data[k],
                              "one of the keys " + ", ".join(sorted(known)))
    kwargs: dict[str, Any] = {}
    for yaml_key, attr, lo, hi, deg in rules:
        if yaml_key in data and data[yaml_key] is not None:
            v = _number(f"{prefix}.{yaml_key}", data[yaml_key], lo, hi, attr in _INT_FIELDS)
            kwargs[attr] = math.radians(v) if deg else v
    for yaml_key, parse in extra.items():
        if yaml_key in data:
            kwargs[yaml_key] = parse(f"{prefix}.{yaml_key}", data[yaml_key])
    return kwargs


def _section(prefix: str, raw: object, rules: tuple[_Rule, ...], extra: dict[str, Any],
             cls: type) -> Any:
    return cls(**_kwargs(prefix, raw, rules, extra))


_SENSOR_DEFAULTS: dict[str, dict[str, float]] = {
    # Study Table 1 (model.md §2); a layout overrides any of them.
    "laser": {"range_m": 100.0, "fov_deg": 0.3, "accuracy_m": 0.2, "rate_hz": 388.0},
    "lidar": {"range_m": 100.0, "fov_deg": 70.0, "accuracy_m": 0.2, "rate_hz": 50.0,
              "angular_step_deg": 0.5},
    "radar": {"range_m": 120.0, "fov_deg": 50.0, "accuracy_m": 0.22, "rate_hz": 90.0},
}


def _transport(key: str, raw: object) -> TransportConfig:
    data = dict(_mapping(key, raw))
    known = {f.name for f in fields(TransportConfig)}
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        if k not in known:
            raise ConfigError(f"{key}.{k}", v, "one of the keys " + ", ".join(sorted(known)))
        if k in _INT_FIELDS:
            bounds = {"baud": (300, 4_000_000), "bitrate": (10_000, 8_000_000),
                      "radar_id": (0, 9), "azimuth_sign": (-1, 1)}[k]
            kwargs[k] = _number(f"{key}.{k}", v, *bounds, True)
            if k == "azimuth_sign" and kwargs[k] == 0:
                raise ConfigError(f"{key}.{k}", v, "-1 or 1")
        else:
            if not isinstance(v, str):
                raise ConfigError(f"{key}.{k}", v, "a string")
            kwargs[k] = v
    if kwargs.get("kind", "none") not in ("none", "serial", "can"):
        raise ConfigError(f"{key}.kind", kwargs["kind"], "one of none, serial, can")
    return TransportConfig(**kwargs)


def _sensor(key: str, raw: object, seen: set[str]) -> SensorConfig:
    data = dict(_mapping(key, raw))
    kind = _choice(f"{key}.kind", data.get("kind"), SENSOR_KINDS)
    sid = data.get("id", f"{kind}{len(seen)}")
    if not isinstance(sid, str) or not sid:
        raise ConfigError(f"{key}.id", sid, "a non-empty string")
    if sid in seen:
        raise ConfigError(f"{key}.id", sid, "an id not used by another sensor")
    seen.add(sid)
    given = {k: v for k, v in data.items() if k not in ("kind", "id")}
    merged = {**_SENSOR_DEFAULTS[kind], **given}
    return SensorConfig(id=sid, kind=kind,  # type: ignore[arg-type]
                        **_kwargs(key, merged, _SENSOR, {"transport": _transport}))


def _choice_parser(options: tuple[str, ...]):
    return lambda key, value: _choice(key, value, options)


def _string(key: str, value: object) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(key, value, "a non-empty string")
    return value


def _signing(key: str, value: object) -> SigningConfig | None:
    data = dict(_mapping(key, value))
    for k in data:
        if k not in ("key_file", "link_id", "accept_unsigned"):
            raise ConfigError(f"{key}.{k}", data[k], "one of the keys accept_unsigned, "
                              "key_file, link_id")
    if not data:
        return None
    accept = data.get("accept_unsigned", False)
    if not isinstance(accept, bool):
        raise ConfigError(f"{key}.accept_unsigned", accept, "true or false")
    return SigningConfig(_string(f"{key}.key_file", data.get("key_file")),
                         int(_number(f"{key}.link_id", data.get("link_id", 0), 0, 255, True)),
                         accept)


def parse_config(doc: object) -> Config:
    """Validate a parsed YAML document (a mapping) and build the ``Config``."""
    top = _mapping("<document>", doc)
    allowed_top = ("airframe", "sensors", "fusion", "avoidance", "mavlink")
    for k in top:
        if k not in allowed_top:
            raise ConfigError(k, top[k], "one of the top-level keys " + ", ".join(allowed_top))
    airframe = _section("airframe", top.get("airframe"), _AIRFRAME, {}, Airframe)
    raw_sensors = top.get("sensors") or []
    if not isinstance(raw_sensors, list):
        raise ConfigError("sensors", raw_sensors, "a list of sensors")
    seen: set[str] = set()
    sensors = tuple(_sensor(f"sensors[{i}]", s, seen) for i, s in enumerate(raw_sensors))
    fusion = _section("fusion", top.get("fusion"), _FUSION, {
        "process_noise": _choice_parser(PROCESS_NOISE_MODELS),
        "radar_conversion": _choice_parser(CONVERSIONS),
        "fusion_mode": _choice_parser(FUSION_MODES),
    }, FusionConfig)
    if fusion.confirm_m > fusion.confirm_n:
        raise ConfigError("fusion.confirm_m", fusion.confirm_m,
                          f"at most fusion.confirm_n = {fusion.confirm_n}")
    avoidance = _section("avoidance", top.get("avoidance"), _AVOID, {
        "head_on_side": _choice_parser(HEAD_ON_SIDES),
        "swirl_side": _choice_parser(SWIRL_SIDES),
    }, AvoidanceConfig)
    if not avoidance.r_c_m < avoidance.r_s_m < avoidance.r_a_m:
        raise ConfigError("avoidance.r_s_m", avoidance.r_s_m,
                          f"r_c_m ({avoidance.r_c_m:g}) < r_s_m < r_a_m ({avoidance.r_a_m:g})")
    mavlink = _section("mavlink", top.get("mavlink"), _MAVLINK, {
        "endpoint": _string, "flavour": _choice_parser(AUTOPILOT_FLAVOURS),
        "steering": _choice_parser(STEERING_MODES), "signing": _signing,
    }, MavlinkConfig)
    return Config(airframe=airframe, sensors=sensors, fusion=fusion, avoidance=avoidance,
                  mavlink=mavlink)


def load_config(path: str | Path) -> Config:
    """Read and validate a YAML config file; errors name the file and the key."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(str(p), "<unparseable YAML>", f"valid YAML ({exc})") from exc
    return parse_config(doc if doc is not None else {})


def dump_config(cfg: Config) -> dict[str, Any]:
    """The YAML-ready mapping of a config (degrees at the edge); ``parse_config`` inverts it."""
    def section(obj: object, rules: tuple[_Rule, ...]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for yaml_key, attr, _lo, _hi, deg in rules:
            v = getattr(obj, attr)
            if v is not None:
                out[yaml_key] = round(math.degrees(v), 9) if deg else v
        return out

    sensors = []
    for s in cfg.sensors:
        d = {"id": s.id, "kind": s.kind, **section(s, _SENSOR)}
        if s.transport != TransportConfig():
            d["transport"] = {f.name: getattr(s.transport, f.name) for f in fields(TransportConfig)}
        sensors.append(d)
    return {
        "airframe": section(cfg.airframe, _AIRFRAME),
        "sensors": sensors,
        "fusion": {**section(cfg.fusion, _FUSION), "process_noise": cfg.fusion.process_noise,
                   "radar_conversion": cfg.fusion.radar_conversion,
                   "fusion_mode": cfg.fusion.fusion_mode},
        "avoidance": {**section(cfg.avoidance, _AVOID), "head_on_side": cfg.avoidance.head_on_side,
                      "swirl_side": cfg.avoidance.swirl_side},
        "mavlink": {**section(cfg.mavlink, _MAVLINK), "endpoint": cfg.mavlink.endpoint,
                    "flavour": cfg.mavlink.flavour, "steering": cfg.mavlink.steering,
                    **({} if cfg.mavlink.signing is None else {"signing": {
                        f.name: getattr(cfg.mavlink.signing, f.name)
                        for f in fields(SigningConfig)}})},
    }
