"""What the package declares and ships besides its code: every runtime dependency that
requirements.txt pins is declared in setup.py and package.xml, and the launch files name the
package's executables and a shipped parameters file, and are installed under
share/reach_ros/launch."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = "reach_ros"
LAUNCH_FILES = {"reach_node.launch.py": ("reach_node", "Node"),
                "reach_lifecycle_node.launch.py": ("reach_lifecycle_node", "LifecycleNode"),
                "reach_lifecycle_shield.launch.py": ("reach_lifecycle_shield", "LifecycleNode")}
#: rosdep keys of the pinned PyPI names whose key differs from python3-<name>
ROSDEP_KEY = {"pyyaml": "python3-yaml"}


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _pinned_direct_dependencies() -> list[str]:
    """PyPI names of requirements.txt's direct dependencies, the ROS wheels left out (package.xml
    declares those as ROS packages)."""
    names, direct = [], False
    for line in (REPO / "requirements.txt").read_text().splitlines():
        if line.startswith("# Direct dependencies"):
            direct = True
        elif line.startswith("# Transitive"):
            break
        elif direct and line and not line.startswith("#"):
            name = re.split(r"[\[=<>]", line, maxsplit=1)[0].strip()
            if not name.startswith("ros-"):
                names.append(_normal(name))
    return names


def test_every_pinned_runtime_dependency_is_in_install_requires() -> None:
    required = {_normal(re.split(r"[\s\[=<>!~;]", r, maxsplit=1)[0])
                for r in importlib.metadata.requires(PKG) or [] if "extra ==" not in r}
    pinned = _pinned_direct_dependencies()
    assert {"dask", "distributed", "zarr", "numpy", "highspy"} <= set(pinned)
    assert sorted(set(pinned) - required) == []


def test_every_pinned_runtime_dependency_is_named_in_package_xml() -> None:
    text = (REPO / "package.xml").read_text()
    root = ET.fromstring(text)
    keys = {e.text for e in root.iter("exec_depend")}
    comments = " ".join(re.findall(r"<!--(.*?)-->", text, re.S)).lower()
    missing = [n for n in _pinned_direct_dependencies()
               if ROSDEP_KEY.get(n, f"python3-{n}") not in keys
               and not re.search(rf"\b{re.escape(n)}\b", comments)]
    assert missing == []


def _launch_tree(name: str) -> ast.Module:
    return ast.parse((REPO / "launch" / name).read_text(), filename=name)


def _constants(tree: ast.Module) -> dict[str, str]:
    return {t.id: node.value.value for node in tree.body if isinstance(node, ast.Assign)
            for t in node.targets if isinstance(t, ast.Name)
            and isinstance(node.value, ast.Constant)}


@pytest.mark.parametrize("name", sorted(LAUNCH_FILES))
def test_launch_file_starts_a_shipped_executable_on_a_shipped_config(name: str) -> None:
    tree = _launch_tree(name)
    exe, action = LAUNCH_FILES[name]
    consts = _constants(tree)
    assert consts["PACKAGE"] == PKG
    assert consts["EXECUTABLE"] == exe
    assert (REPO / "scripts/launchers" / exe).is_file()
    assert (REPO / "config" / consts["DEFAULT_PARAMS"]).is_file()
    funcs = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in funcs
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and isinstance(n.func, ast.Name) and n.func.id == action]
    assert len(calls) == 1
    kwargs = {k.arg for k in calls[0].keywords}
    assert {"package", "executable", "name", "namespace", "parameters"} <= kwargs
    params = ast.unparse(next(k.value for k in calls[0].keywords if k.arg == "parameters"))
    assert params == "[LaunchConfiguration('params_file')]"  # passed as --params-file
    declared = [ast.literal_eval(c.args[0]) for c in ast.walk(tree) if isinstance(c, ast.Call)
                and isinstance(c.func, ast.Name) and c.func.id == "DeclareLaunchArgument"]
    assert {"params_file", "node_name", "namespace"} <= set(declared)


def test_launch_files_are_installed_into_the_package_share() -> None:
    installed = Path(sys.prefix) / "share" / PKG / "launch"
    assert {p.name for p in installed.glob("*.launch.py")} == set(LAUNCH_FILES)
