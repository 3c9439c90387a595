"""The modules of ``reach_ros.ros`` import each other without a circle (an entry point that
imports the node must not be imported back by it)."""

from __future__ import annotations

import ast
from pathlib import Path

ROS = Path(__file__).resolve().parents[1] / "reach_ros" / "ros"


def _imports(path: Path) -> set[str]:
    """The sibling modules ``path`` imports anywhere (top level or inside functions)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                out.add(node.module.split(".")[0])
            else:
                out.update(alias.name for alias in node.names)
    return out


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (module -> imported siblings), or None."""
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> list[str] | None:
        if module in path:
            return path[path.index(module):] + [module]
        if module in done:
            return None
        for target in sorted(graph.get(module, ())):
            found = visit(target, path + [module])
            if found:
                return found
        done.add(module)
        return None

    for module in sorted(graph):
        found = visit(module, [])
        if found:
            return found
    return None


def test_the_ros_modules_import_each_other_without_a_circle():
    graph = {p.stem: _imports(p) & {q.stem for q in ROS.glob("*.py")}
             for p in ROS.glob("*.py")}
    assert graph["node"], "the import scan found nothing (the test would prove nothing)"
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))
