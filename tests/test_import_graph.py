"""The package's import graph has no cycle, lazy (function-level) imports included, and ``core/`` imports
nothing above it.

The graph is read from the source (AST), not from ``sys.modules``: every ``import`` / ``from ... import``
anywhere in a module (top level, inside functions and classes) is an edge, except those under
``if TYPE_CHECKING:`` (annotations only, never executed). Modules are named as installed: ``baselines/``,
``agents/`` and ``scripts/`` are ``auv_formation_env.baselines``, ``.agents``, ``.scripts``. An edge goes to
the module named by the import (``from pkg import sub`` to ``pkg.sub`` when ``sub`` is a module, else to
``pkg``); importing a submodule also runs its parent packages' ``__init__``, but those implicit edges are
not counted (every submodule would then be in a cycle with a package ``__init__`` that re-exports it).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "auv_formation_env"
SOURCES = {PACKAGE: ROOT / PACKAGE, f"{PACKAGE}.baselines": ROOT / "baselines", f"{PACKAGE}.agents": ROOT / "agents",
           f"{PACKAGE}.scripts": ROOT / "scripts"}
CORE = f"{PACKAGE}.core"



def module_files() -> dict[str, Path]:
    """Every module of the installed package, by dotted name."""
    out = {}
    for prefix, folder in SOURCES.items():
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            if prefix == PACKAGE and parts and parts[0] in ("baselines", "agents", "scripts"):
                continue  # not in this tree, but guard against a folder of that name appearing here
            out[".".join([prefix, *parts])] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(node: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every import statement under ``node``, skipping the bodies of ``if TYPE_CHECKING:``."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.If) and _is_type_checking(child.test):
            for stmt in child.orelse:
                yield from _imports(stmt) if not isinstance(stmt, (ast.Import, ast.ImportFrom)) else [stmt]
            continue
        if isinstance(child, (ast.Import, ast.ImportFrom)):
            yield child
        else:
            yield from _imports(child)


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_edges(modules: dict[str, Path]) -> dict[str, set[str]]:
    """``{module: {package modules it imports}}``."""
    edges: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        is_package = path.name == "__init__.py"
        for node in _imports(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = _resolve(name, is_package, node)
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append(sub if sub in modules else base)
            for target in targets:
                while target and target not in modules:  # import a.b.c where only a.b is ours: the edge is to a.b
                    target = target.rpartition(".")[0]
                if target and target != name:
                    edges[name].add(target)
    return edges


def find_cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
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
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


MODULES = module_files()
EDGES = import_edges(MODULES)
CORE_UPWARD = sorted(f"{m} -> {t}" for m, ts in EDGES.items() if m == CORE or m.startswith(CORE + ".")
                     for t in ts if not (t == CORE or t.startswith(CORE + ".")))


def test_the_graph_is_read():
    """The reader finds the modules and the edges it must (a broken reader would find no cycle)."""
    assert {f"{PACKAGE}.leaderboard.runner", f"{PACKAGE}.agents.train", f"{CORE}.sim"} <= set(MODULES)
    assert f"{PACKAGE}.leaderboard.episode" in EDGES[f"{PACKAGE}.leaderboard.runner"]
    assert f"{PACKAGE}.leaderboard.ray_backend" in EDGES[f"{PACKAGE}.leaderboard.runner"]  # a lazy import
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle():
    cycles = find_cycles(EDGES)
    detail = "; ".join(" <-> ".join(c) for c in cycles)
    assert not cycles, f"import cycle(s), lazy imports included: {detail}"


@pytest.mark.parametrize("edge", CORE_UPWARD or ["(none)"])
def test_core_imports_nothing_above_it(edge):
    assert edge == "(none)", f"core/ imports a module above it: {edge}"
