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
`dump_config` and this page are derived from it (`companion.config.spec`).

pydantic v2 and msgspec were measured against it on `examples/layouts/set_c.yaml`, with
models of the same keys, bounds and choices, each phase in a fresh process, best of 7
(the machine was shared, load average about 6 on 2 cores, so absolute times are several
times a quiet machine's; the ratios hold):

| option | import the library | build the schema | validate set_c | install size |
|---|---|---|---|---|
| stdlib dataclasses (this) | 0 (standard library) | 3 ms (type hints, once) | 0.3 ms | 0 |
| msgspec 0.23 | 89 ms | 9 ms | 0.6 ms | 0.8 MB |
| pydantic 2.14 | 605 ms | 175 ms | 0.1 ms | 10 MB and 3 helper packages |

Validation is a fraction of a millisecond in every case; start-up and the aircraft
install are what differ, and they favour adding nothing. Neither library gives the
project's error (`ConfigError` with the dotted key, the value and the allowed range) or
the degrees-at-the-edge conversion without a translation layer about the size of the
validator itself, and neither refuses duplicate YAML keys (the loader's job: a
`yaml.SafeLoader` subclass here). Against the hand-kept tables it replaced, a whole
`load_config` of set_c costs about 30 ms more at start-up on the same loaded machine
(import plus the first load: 127 ms against 95 ms, best of 9), once per process.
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
        out.append(f"| `{s.yaml}` | {s.key.unit} | {default} | {s.allowed} | {s.key.doc} |")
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
    lines += _table("mavlink.signing", c.SigningConfig, None)
    lines += WHY.splitlines()
    return "\n".join(lines).rstrip() + "\n"


def main() -> int:
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
