"""docs/configuration.md is generated from the schema and must not drift from it."""

from __future__ import annotations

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
    for rules in (c._AIRFRAME, c._SENSOR, c._FUSION, c._AVOID, c._MAVLINK):
        for yaml_key, *_ in rules:
            assert f"| `{yaml_key}` |" in doc
