"""The import graph keeps the architecture's one-way flow (docs/architecture.md).

Parses every module of ``companion``, ``sitl`` and ``tools`` (no import is executed) and
fails, naming each arrow, on: ``companion`` importing the ground side (``sitl``,
``tools``); the MAVLink edge (``companion.link``) or the configuration
(``companion.config``) importing guidance or fusion (``companion.avoid``,
``companion.fusion``); and any circle between modules.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "sitl", "tools")


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = f.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            mods[name] = f
    return mods


MODULES = _modules()


def _resolve(mod: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = mod.split(".") if MODULES[mod].name == "__init__.py" else mod.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def _known(name: str, me: str) -> str | None:
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        cand = ".".join(parts[:k])
        if cand in MODULES:
            return None if cand == me else cand
    return None


def _edges() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {m: set() for m in MODULES}
    for mod, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(mod, node)
                names = [f"{target}.{a.name}" for a in node.names] + [target]
            else:
                continue
            for name in names:
                hit = _known(name, mod)
                if hit is not None:
                    edges[mod].add(hit)
                    break
    return edges


EDGES = _edges()


def _in(mod: str, *prefixes: str) -> bool:
    return any(mod == p or mod.startswith(p + ".") for p in prefixes)


def test_the_tree_is_found():
    assert {"companion.core", "companion.config", "companion.link.ego"} <= set(MODULES)


def test_companion_never_imports_the_ground_side():
    bad = [f"{a} -> {b}" for a, bs in EDGES.items() if _in(a, "companion")
           for b in bs if _in(b, "sitl", "tools")]
    assert bad == []


@pytest.mark.parametrize("edge", ["companion.link", "companion.config"])
def test_the_link_and_the_config_do_not_lean_on_guidance_or_fusion(edge):
    bad = [f"{a} -> {b}" for a, bs in EDGES.items() if _in(a, edge)
           for b in bs if _in(b, "companion.avoid", "companion.fusion")]
    assert bad == []


def test_no_import_circle():
    """Tarjan's strongly connected components; a package's ``__init__`` re-export is no arrow."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in EDGES[v]:
            if MODULES[w].name == "__init__.py":
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in MODULES:
        if v not in index:
            visit(v)
    assert circles == []
