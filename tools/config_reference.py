"""Write ``docs/configuration.md`` from the schema in ``companion/config.py``.

The reference is generated, not hand-kept, so a key cannot be added, renamed or re-ranged
without the document following: ``tests/test_config_reference.py`` fails when the
committed file differs from what this prints, and this raises when a key has no
description below.

    python -m tools.config_reference > docs/configuration.md
"""

from __future__ import annotations

import math
import sys
from dataclasses import fields

from companion import config as c

DESCRIPTIONS: dict[str, str] = {
    # airframe
    "speed_mps": "cruise airspeed V of the 2-D model",
    "max_yaw_rate_dps": "maximum turn rate ω_max (study default 168 °/s)",
    "wingspan_m": "wingspan b (sizes R_c, docs/avoidance.md)",
    "max_roll_deg": "bank limit; commanded roll is clamped to it",
    # sensors
    "mount_yaw_deg": "mounting yaw β, counter-clockwise from the nose (positive = left)",
    "range_m": "maximum range R_d",
    "fov_deg": "horizontal field of view (laser: beam divergence)",
    "accuracy_m": "datasheet range accuracy A (σ_r = A/3)",
    "rate_hz": "measurement rate (LIDAR: scan rate)",
    "angular_step_deg": "LIDAR: one range every this many degrees",
    "angular_accuracy_deg": "bearing accuracy; if absent, derived from A at half range",
    # fusion
    "sigma_accel_mps2": "process noise σ_a of the constant-velocity model",
    "gate_chi2": "Mahalanobis gate (χ², 2 dof; 9.21 = 99 %)",
    "confirm_m": "a track is confirmed after M hits ...",
    "confirm_n": "... out of N looks",
    "delete_after_s": "a track without an update for this long is deleted",
    "max_tracks": "track slots K per lane",
    "max_obstacle_speed_mps": "initial velocity σ of a new track",
    "diameter_p": "diameter filter: fraction p of the true size to reach (Eq. 2)",
    "diameter_n": "diameter filter: in n cycles (G(0.99, 20) = 0.2057)",
    "min_diameter_m": "diameter of a one-point cluster at least this (also radar-only tracks)",
    "weight_smoothing": "weighted filter: smoothing β of the weights",
    "weight_tau": "weighted filter: weights closer than τ are fused, else the best is selected",
    "reference_sigma_mps": "σ of the ego-motion reference velocity",
    "lidar_breakpoint_deg": "LIDAR clustering breakpoint angle λ (Borges & Aldon, docs/fusion.md)",
    "laser_centre_sigma_m": "fixed laser: σ of the offset between the surface hit and the centre",
    # avoidance
    "alpha_pf": "weight α_PF of the attractive field (Eq. 7)",
    "r_c_m": "collision margin R_c from the obstacle surface",
    "r_s_m": "safety margin R_s from the obstacle surface",
    "r_a_m": "action margin R_a: the repulsive field starts here",
    "swirl_gain": "swirl gain S_m; > 1 so the swirl beats the attraction inside R_s",
    "cutoff_deg": "cut-off angle θ_c: obstacles behind it do not repel",
    "look_ahead_s": "CPA look-ahead T_look cap",
    "waypoint_radius_m": "waypoint switching radius; default max(R_s, V/ω_max)",
    # mavlink
    "source_system": "MAVLink system id (the autopilot's)",
    "source_component": "MAVLink component id (191 = onboard computer)",
    "guidance_rate_hz": "rate of the fusion + guidance step and of roll setpoints",
    "hand_back_s": "disengaged for this long before AUTO is restored",
    "course_resend_deg": "43002 is re-sent when the course changes by more than this",
    "course_refresh_s": "... or at least this often",
    "course_lead_s": "at the turn limit, the sent course leads by this much full-rate turn",
    "lateral_accel_min_mps2": "floor of 43002's lateral-acceleration limit (param3)",
    "ego_timeout_s": "ego state older than this: do not engage, hand back if engaged",
    "sensor_timeout_s": "a sensor silent for this long is stale (same failsafe)",
    "ack_timeout_s": "a command without COMMAND_ACK after this counts as refused",
    "max_peers": "udpin: UDP peers answered before the autopilot is known (oldest evicted)",
}

TRANSPORT_NOTES: dict[str, str] = {
    "kind": "`none` (simulated), `serial`, `can`",
    "port": "serial device, e.g. /dev/ttyUSB0",
    "baud": "serial baud rate (LW20 default 115200)",
    "interface": "python-can interface: socketcan, slcan, virtual",
    "channel": "CAN channel, e.g. can0 or the slcan tty",
    "bitrate": "CAN bitrate ([undocumented] for the µSharp hub; 500 kbit/s assumed)",
    "protocol": "LW20: `mmi` or `lwnx`; radar: `usharp` or `t79`",
    "radar_id": "T-79 CAN id offset 0-9; µSharp radar index 0-7",
    "azimuth_sign": "T-79: sign applied to the wire azimuth (-1 as in Ainstein's ROS driver; "
                    "[inferred])",
}

SECTION_NOTES: dict[str, str] = {
    "sensors[i]": (
        "Noise: σ_r = accuracy/3; σ_α = angular_accuracy/3 when given, else "
        "atan(accuracy/(range/2))/3 (cross-range accuracy at half range, math.md §0)."),
    "fusion": (
        "Choices: `process_noise` ∈ {dwna, cwna} (default dwna); `radar_conversion` ∈ "
        "{unbiased, standard, debiased, identity} (default unbiased, Mo 1998); `fusion_mode` "
        "∈ {weighted, sequential} (default weighted; the weighting rule is our concrete "
        "reading of Gageik et al. 2015, docs/fusion.md)."),
    "avoidance": (
        "`r_c_m` < `r_s_m` < `r_a_m` is required. The radii are margins from the obstacle's "
        "surface: each track's estimated radius is added. The paper's figure values 2/3/6 m "
        "are the defaults; at 8-15 m/s they act late, so the example layouts set "
        "`r_a_m: 20` (R_a ≥ R_s + V·t_react, math.md (e); docs/avoidance.md has the table). "
        "`head_on_side` ∈ {right, left} (default right). `swirl_side` ∈ {cpa, goal} "
        "(default cpa [PROP]: the side from the CPA with the track's velocity, i.e. behind "
        "a crossing obstacle; goal is the paper's geometric rule; docs/avoidance.md "
        "\"Swirl side\" has the measured comparison)."),
    "mavlink": (
        "`endpoint` is a pymavlink connection string (default `udpin:127.0.0.1:14560`); "
        "`flavour` ∈ {ardupilot, px4} (px4 is rejected at start: not implemented, "
        "docs/companion.md); `steering` ∈ {heading, attitude} (GUIDED_CHANGE_HEADING 43002, "
        "or a roll-only SET_ATTITUDE_TARGET stream). `signing: {key_file, link_id, "
        "accept_unsigned}` turns on MAVLink 2 signing (docs/companion.md \"Signing\")."),
}


def _table(title: str, rules: tuple, obj: object | None) -> list[str]:
    out = [f"## `{title}`", "", "| key | default | allowed | meaning |", "|---|---|---|---|"]
    for yaml_key, attr, lo, hi, deg in rules:
        if yaml_key not in DESCRIPTIONS:
            raise KeyError(f"config key {title}.{yaml_key} has no description in "
                           "tools/config_reference.py")
        v = getattr(obj, attr) if obj is not None else None
        if v is not None and deg:
            v = round(math.degrees(v), 4)
        shown = "by kind" if obj is None else ("—" if v is None else v)
        out.append(f"| `{yaml_key}` | {shown} | [{lo:g}, {hi:g}] | {DESCRIPTIONS[yaml_key]} |")
    out.append("")
    if title in SECTION_NOTES:
        out += [SECTION_NOTES[title], ""]
    return out


def render() -> str:
    """The whole reference as Markdown."""
    lines = [
        "# Configuration reference",
        "",
        "<!-- Generated by `python -m tools.config_reference`; do not edit by hand. -->",
        "",
        "One YAML document; top-level sections `airframe`, `sensors` (a list), `fusion`, "
        "`avoidance`, `mavlink`. Angles are degrees in YAML and radians inside. Unknown keys "
        "are errors (they are usually typos). A bad value fails at load with `ConfigError` "
        "naming the dotted key (`sensors[1].fov_deg`), the value and the allowed range.",
        "",
        "Defaults are the study's values ([P] in `shared/spec/math.md`) or the project's "
        "proposals ([PROP]).",
        "",
    ]
    lines += _table("airframe", c._AIRFRAME, c.Airframe())
    lines += [
        "## Sensor defaults by kind (study Table 1)", "",
        "Each sensor has `id` (unique; default `<kind><index>`), `kind` (`laser` | `lidar` | "
        "`radar`), the keys of `sensors[i]` below and an optional `transport`.", "",
        "| kind | range_m | fov_deg | accuracy_m | rate_hz | angular_step_deg |",
        "|---|---|---|---|---|---|",
    ]
    for kind, d in c._SENSOR_DEFAULTS.items():
        lines.append(f"| {kind} | {d['range_m']} | {d['fov_deg']} | {d['accuracy_m']} | "
                     f"{d['rate_hz']} | {d.get('angular_step_deg', '—')} |")
    lines.append("")
    lines += _table("sensors[i]", c._SENSOR, None)
    lines += ["## `sensors[i].transport`", "", "| key | default | meaning |", "|---|---|---|"]
    transport = c.TransportConfig()
    for f in fields(transport):
        lines.append(f"| `{f.name}` | {getattr(transport, f.name)!r} | "
                     f"{TRANSPORT_NOTES[f.name]} |")
    lines.append("")
    lines += _table("fusion", c._FUSION, c.FusionConfig())
    lines += _table("avoidance", c._AVOID, c.AvoidanceConfig())
    lines += _table("mavlink", c._MAVLINK, c.MavlinkConfig())
    return "\n".join(lines).rstrip() + "\n"


def main() -> int:
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
