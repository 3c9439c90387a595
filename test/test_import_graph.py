"""The module import graph of reach_ros has no cycle (function-level imports included).

A cycle means two modules cannot be read, tested or moved apart; a lazy import inside a
function hides one from Python but not from the reader, so those count as edges too. The graph
is built from the source with ``ast`` alone (nothing is imported), so the test also covers the
ROS modules on a machine without rclpy.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = "reach_ros"
ROOT = Path(__file__).resolve().parent.parent / PACKAGE


def module_names(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its ``__init__``)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute dotted name ``node`` imports from (``from ..x import y`` in ``module``)."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules that ``module`` imports anywhere in its body."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            source = _resolve(module, is_package, node)
            # ``from pkg import sub`` imports the submodule where ``sub`` is one
            targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in modules else source
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:
                target = target.rpartition(".")[0]  # ``import a.b.c`` names module a.b.c
            if target.startswith(PACKAGE) and target != module:
                found.add(target)
    return found


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """``{module: modules it imports}`` for every module of the package under ``root``."""
    modules = module_names(root)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a closed list of names, or None (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for start in sorted(graph):
        if state.get(start):
            continue
        path = [start]
        stack = [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
                continue
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def test_find_cycle_reports_a_function_level_cycle(tmp_path):
    pkg = tmp_path / PACKAGE
    (pkg / "core").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "core" / "__init__.py").write_text("")
    (pkg / "core" / "a.py").write_text("from .b import f\n")
    (pkg / "core" / "b.py").write_text("def f():\n    from . import a\n    return a\n")
    (pkg / "core" / "c.py").write_text("from reach_ros.core import b\n")
    graph = import_graph(pkg)
    assert graph["reach_ros.core.c"] == {"reach_ros.core.b"}
    assert find_cycle(graph) == ["reach_ros.core.a", "reach_ros.core.b", "reach_ros.core.a"]
    (pkg / "core" / "b.py").write_text("def f():\n    return 1\n")
    assert find_cycle(import_graph(pkg)) is None


def private_imports(root: Path = ROOT) -> list[str]:
    """``module: name`` for every private (underscore) name a module imports from another
    module of the package (a private name is that module's own business)."""
    modules = module_names(root)
    found = []
    for module, path in modules.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom):
                continue
            if not _resolve(module, is_package, node).startswith(PACKAGE):
                continue
            found += [f"{module}: {a.name}" for a in node.names
                      if a.name.startswith("_") and not a.name.startswith("__")]
    return found


@pytest.mark.slow
def test_no_module_imports_another_modules_private_name():
    assert private_imports() == []


@pytest.mark.slow
def test_reach_ros_has_no_import_cycle():
    graph = import_graph()
    assert len(graph) > 50  # the whole package was read
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)
