"""Fixtures several test files share."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from companion.config import Config, load_config

LAYOUTS = Path(__file__).resolve().parents[1] / "examples" / "layouts"


@pytest.fixture
def layouts() -> Path:
    """The repository's example layout folder (the study sets set_a..set_d and others)."""
    return LAYOUTS


@pytest.fixture
def layout() -> Callable[[str], Config]:
    """Load an example layout by file name: ``layout("set_c.yaml")``."""
    return lambda name: load_config(LAYOUTS / name)
