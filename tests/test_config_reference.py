"""docs/configuration.md is generated from the schema and must not drift from it."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from companion import config as c
from tools.config_reference import render

DOC = Path(__file__).resolve().parents[1] / "docs" / "configuration.md"


def test_committed_reference_is_the_generated_one() -> None:
    assert DOC.read_text(encoding="utf-8") == render(), (
        "docs/configuration.md is stale: run `python -m tools.config_reference > "
        "docs/configuration.md`")


def test_every_yaml_key_is_documented() -> None:
    doc = render()
    classes = (c.SensorConfig, *c.TRANSPORT_KINDS.values(), *c.SECTIONS.values())
    for cls in classes:
        for s in c.spec(cls):
            assert f"| `{s.yaml}` |" in doc and s.key.doc in doc


def test_every_field_is_declared_once() -> None:
    """A field without a declaration would be silently unparseable; each YAML key is unique."""
    for cls in (c.SensorConfig, *c.TRANSPORT_KINDS.values(), *c.SECTIONS.values()):
        declared = [s.attr for s in c.spec(cls)]
        assert declared == [f.name for f in fields(cls)], cls
        names = [s.yaml for s in c.spec(cls)]
        assert len(set(names)) == len(names), cls
        for s in c.spec(cls):
            assert s.key.doc
            assert s.type not in ("int", "float") or None not in (s.key.lo, s.key.hi), s.attr
