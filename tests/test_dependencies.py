"""The aircraft install is the base install: the companion imports nothing from the extras.

Every ``companion`` module is imported in a fresh interpreter; what lands in
``sys.modules`` must come from the standard library, from ``companion`` itself or from a
base dependency of pyproject.toml, and never from the ground side's extras (JSBSim,
matplotlib, pymoo, Dask) or from ``sitl``/``tools``.
"""

from __future__ import annotations

import functools
import json
import re
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions, requires
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GROUND_SIDE = {"jsbsim", "matplotlib", "pymoo", "dask", "distributed", "sitl", "tools"}

# Only what importing companion adds: the interpreter's start-up (site, .pth hooks) is not
# the companion's doing.
_IMPORT_ALL = """
import importlib, json, pkgutil, sys
before = set(sys.modules)
import companion
for info in pkgutil.walk_packages(companion.__path__, "companion."):
    if not info.name.endswith(".__main__"):  # importing __main__ runs the program
        importlib.import_module(info.name)
print(json.dumps(sorted({name.split(".")[0] for name in set(sys.modules) - before})))
"""


@functools.cache
def _companion_top_level_imports() -> frozenset[str]:
    out = subprocess.run([sys.executable, "-c", _IMPORT_ALL], cwd=ROOT, check=True,
                         capture_output=True, text=True, timeout=120).stdout
    return frozenset(json.loads(out))


def _base_distributions() -> set[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return {_normal(re.match(r"[A-Za-z0-9_.-]+", d).group(0)) for d in deps}


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_the_companion_imports_nothing_from_the_ground_side():
    assert _companion_top_level_imports() & GROUND_SIDE == set()


def test_every_third_party_module_the_companion_imports_is_a_base_dependency():
    dists = packages_distributions()
    third_party = {m for m in _companion_top_level_imports()
                   if m not in sys.stdlib_module_names and m != "companion" and m in dists}
    # A module's own distribution is declared, or it is a dependency of a declared one
    # (pymavlink pulls in lxml, python-can wrapt, ...): nothing the companion needs is
    # only there because the extras brought it.
    base = _base_distributions()
    closure, todo = set(base), list(base)
    while todo:
        for req in requires(todo.pop()) or []:
            if "extra ==" in req:
                continue
            name = _normal(re.match(r"[A-Za-z0-9_.-]+", req).group(0))
            if name not in closure:
                closure.add(name)
                todo.append(name)
    missing = {m: dists[m] for m in third_party
               if not {_normal(d) for d in dists[m]} & closure}
    assert missing == {}
