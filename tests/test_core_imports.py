"""``auv_formation_env.core`` imports nothing of the package above it (issue 23): every module of ``core/``
imports only the standard library, third-party packages and other ``core`` modules, except for type-only
imports under ``if TYPE_CHECKING:``. Checked on the source (AST), lazy imports inside functions included;
every module is also imported."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import auv_formation_env.core as core

CORE = Path(core.__file__).parent
MODULES = sorted(p.stem for p in CORE.glob("*.py") if p.stem != "__init__")


def _type_checking_block(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def _runtime_imports(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import outside ``if TYPE_CHECKING:`` blocks."""
    found: list[tuple[int, str]] = []

    def visit(node: ast.AST) -> None:
        if _type_checking_block(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                found.append((node.lineno, node.module or ""))
            else:  # relative to auv_formation_env.core
                base = ["auv_formation_env", "core"][: max(0, 3 - node.level)]
                found.append((node.lineno, ".".join([*base, *(node.module or "").split(".")]).rstrip(".")))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _upward(module: str) -> list[str]:
    tree = ast.parse((CORE / f"{module}.py").read_text())
    return [f"line {line}: {name}" for line, name in _runtime_imports(tree)
            if name.split(".")[0] == "auv_formation_env" and not name.startswith("auv_formation_env.core")]


def test_the_checker_sees_relative_absolute_and_lazy_upward_imports():
    src = ("from ..config import EnvConfig\nimport auv_formation_env.vector\nfrom .sim import X\n"
           "def f():\n    from ..task import Task\nif TYPE_CHECKING:\n    from ..config import make_config\n")
    names = [n for _, n in _runtime_imports(ast.parse(src))]
    assert names == ["auv_formation_env.config", "auv_formation_env.vector", "auv_formation_env.core.sim",
                     "auv_formation_env.task"]


@pytest.mark.parametrize("module", MODULES)
def test_a_core_module_imports_nothing_above_core(module):
    importlib.import_module(f"auv_formation_env.core.{module}")
    upward = _upward(module)
    assert not upward, f"core/{module}.py imports above core outside TYPE_CHECKING: {upward}"


def test_model_code_lives_in_core_and_stays_importable_where_it_was():
    from auv_formation_env import config
    from auv_formation_env.core import graph, sim, state

    for name in ("comm_graph_matrix", "leader_access_vector"):
        assert getattr(config, name) is getattr(graph, name) is getattr(sim, name) is getattr(state, name)
