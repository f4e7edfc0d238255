"""Write ``docs/configuration.md`` from the schema declared in ``companion/config.py``.

Every key's name, unit, default, allowed range or choices and description come from its
declaration (``companion.config.key`` on the dataclass field), so a key cannot be added,
renamed or re-ranged without the document following: ``tests/test_config_reference.py``
fails when the committed file differs from what this prints. Only the prose that is not
one key's (rules between keys, the design note) lives here.

    python -m tools.config_reference > docs/configuration.md
"""

from __future__ import annotations

import math
import sys
from dataclasses import MISSING

from companion import config as c

SECTION_NOTES: dict[str, str] = {
    "sensors[i]": (
        "Noise: σ_r = accuracy/3; σ_α = angular_accuracy/3 when given, else "
        "atan(accuracy/(range/2))/3 (cross-range accuracy at half range; "
        "`companion/geometry.py`, docs/fusion.md)."),
    "sensors[i].transport": (
        "`kind` selects the device: `serial` (an LW20/C), `can` (a radar), or `none` (no "
        "device: the fast-time simulator; the same as leaving `transport` out). A key of "
        "another kind is an error; without a device the keys are still checked, and unused. "
        "`companion run` needs `serial` for a laser or lidar and `can` for a radar."),
    "fusion": "`confirm_m` ≤ `confirm_n` is required.",
    "avoidance": (
        "`r_c_m` < `r_s_m` < `r_a_m` is required. The radii are margins from the obstacle's "
        "surface: each track's estimated radius is added. The paper's figure values 2/3/6 m "
        "are the defaults; at 8-15 m/s they act late, so the example layouts set "
        "`r_a_m: 20` (R_a ≥ R_s + V·t_react; docs/avoidance.md has the table). "
        "docs/avoidance.md \"Swirl side\" has the measured comparison of `swirl_side`."),
}

WHY = """\
## Why this schema

Each key is declared once, on its dataclass field, with the standard library:
`dataclasses.field(metadata=...)` through `companion.config.key(doc, default, yaml=,
unit=, lo=, hi=, deg=)`; a choice is the field's `Literal[...]` type. Parsing, validation,
`dump_config` and this page are derived from it. pydantic v2 and msgspec were measured on
`examples/layouts/set_c.yaml` (same keys, bounds and choices; cold process, 2 shared
cores, best of three):

| option | import | build the schema | validate set_c | installed size |
|---|---|---|---|---|
| stdlib dataclasses (this) | 0 ms (already loaded) | ~8 ms (type hints, once) | 0.3 ms | 0 |
| msgspec 0.23 | ~120 ms | ~8 ms | 0.7 ms | 0.8 MB |
| pydantic 2.14 | ~480 ms | ~100 ms | 0.14 ms | 10 MB (+ 3 helper packages) |

Validation is a fraction of a millisecond either way; what differs is start-up and the
aircraft install, which stays small with no new dependency. Neither library gives the
project's error (the dotted key, the value and the allowed range, as `ConfigError`) or
the degrees-at-the-edge conversion without a translation layer of about the size of the
validator itself, and neither refuses duplicate YAML keys (that is the loader's job:
a `yaml.SafeLoader` subclass here). So the schema stays in the standard library.
"""


_SENSOR_SHOWN = {"id": "`<kind><index>`", "kind": "required", "transport": "none"}


def _shown(s: c.Spec, value: object) -> str:
    """A default as YAML states it (degrees for an angle)."""
    if value is MISSING:
        return "required"
    if value is None:
        return "—"
    return str(round(math.degrees(value), 4) if s.key.deg else value)  # type: ignore[arg-type]


def _table(title: str, cls: type, obj: object | None) -> list[str]:
    """One section; ``obj`` None is a sensor, whose Table 1 keys default by kind."""
    out = [f"## `{title}`", "", "| key | unit | default | allowed | meaning |",
           "|---|---|---|---|---|"]
    by_kind = {k for d in c.SENSOR_DEFAULTS.values() for k in d}
    for s in c.spec(cls):
        if obj is not None:
            default = _shown(s, getattr(obj, s.attr))
        else:
            default = _SENSOR_SHOWN.get(s.yaml) or (
                "by kind" if s.yaml in by_kind else _shown(s, s.default))
        allowed = "a mapping, below" if s.type == "other" else s.allowed
        out.append(f"| `{s.yaml}` | {s.key.unit} | {default} | {allowed} | {s.key.doc} |")
    out.append("")
    if title in SECTION_NOTES:
        out += [SECTION_NOTES[title], ""]
    return out


def _transport_table() -> list[str]:
    kinds = ", ".join(f"`{k}`" for k in ("none", *c.TRANSPORT_KINDS))
    out = ["## `sensors[i].transport`", "", "| kind | key | unit | default | allowed | meaning |",
           "|---|---|---|---|---|---|", f"| all | `kind` | | none | {kinds} | the device |"]
    for kind, cls in c.TRANSPORT_KINDS.items():
        for s in c.spec(cls):
            default = _shown(s, s.default)
            out.append(f"| {kind} | `{s.yaml}` | {s.key.unit} | {default} | {s.allowed} | "
                       f"{s.key.doc} |")
    out += ["", SECTION_NOTES["sensors[i].transport"], ""]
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
        "are errors (they are usually typos), and so is a key given twice in one mapping. "
        "A bad value fails at load with `ConfigError` naming the dotted key "
        "(`sensors[1].fov_deg`), the value and the allowed range.",
        "",
        "Defaults are the study's values ([P]) or the project's proposals ([PROP]).",
        "",
    ]
    lines += _table("airframe", c.Airframe, c.Airframe())
    lines += [
        "## Sensor defaults by kind (study Table 1)", "",
        "A sensor's keys not given take these values by its `kind`, then the `sensors[i]` "
        "defaults.", "",
        "| kind | range_m | fov_deg | accuracy_m | rate_hz | angular_step_deg |",
        "|---|---|---|---|---|---|",
    ]
    for kind, d in c.SENSOR_DEFAULTS.items():
        lines.append(f"| {kind} | {d['range_m']} | {d['fov_deg']} | {d['accuracy_m']} | "
                     f"{d['rate_hz']} | {d.get('angular_step_deg', '—')} |")
    lines.append("")
    lines += _table("sensors[i]", c.SensorConfig, None)
    lines += _transport_table()
    for name, cls in c.SECTIONS.items():
        if cls is not c.Airframe:
            lines += _table(name, cls, cls())
    lines += WHY.splitlines()
    return "\n".join(lines).rstrip() + "\n"


def main() -> int:
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
