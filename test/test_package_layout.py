"""The installed layout of reach_ros, as ROS tools and users find it.

Two ways to install, one layout:

* colcon (ament_python): ``colcon build`` of a copy of the package into a temporary workspace,
  plain and ``--symlink-install``;
* pip: the regular install that scripts/bootstrap.sh makes into the venv running these tests
  (``sys.prefix`` acts as the ROS install prefix there).

In both, ``ros2 run reach_ros <exe>`` needs ``<prefix>/lib/reach_ros/<exe>`` (executable), and
``ament_index_python`` needs the package marker and ``share/reach_ros``.
"""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = "reach_ros"
EXECUTABLES = ("reach_node", "reach_lifecycle_node", "reach-ros", "reach_shield",
               "reach_lifecycle_shield")
# What a package build needs; everything else in the repo (tests, docs, .venv) stays behind.
PACKAGE_PATHS = (
    "setup.py",
    "setup.cfg",
    "package.xml",
    "resource",
    "scripts/launchers",
    "reach_ros",
    "config",
    "launch",
)
ENV_DROP = ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH", "PYTHONPATH")


def _repo_config_yamls() -> set[str]:
    return {p.name for p in (REPO / "config").glob("*.yaml")}


def _copy_package(dest: Path) -> None:
    """Copy the package's sources (not caches, not build outputs) to dest."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", ".pytest_cache")
    dest.mkdir(parents=True)
    for rel in PACKAGE_PATHS:
        src = REPO / rel
        if src.is_dir():
            shutil.copytree(src, dest / rel, ignore=ignore)
        elif src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _colcon() -> str:
    here = Path(sys.executable).parent / "colcon"
    found = str(here) if here.exists() else shutil.which("colcon")
    if not found:
        pytest.skip("colcon is not installed (it is pinned in requirements-test.txt)")
    return found


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ENV_DROP}
    env.update(extra)
    return env


def _assert_executable(path: Path) -> None:
    assert path.is_file(), f"missing {path}"
    assert os.access(path, os.X_OK), f"not executable: {path}"


def _assert_ros_layout(prefix: Path) -> None:
    for exe in EXECUTABLES:
        _assert_executable(prefix / "lib" / PKG / exe)
    assert (prefix / "share/ament_index/resource_index/packages" / PKG).is_file()
    share = prefix / "share" / PKG
    assert (share / "package.xml").is_file()
    assert (share / "config").is_dir()
    installed = {p.name for p in (share / "config").glob("*.yaml")}
    assert installed == _repo_config_yamls()
    assert "paper_room.yaml" in installed
    assert {p.name for p in (share / "launch").glob("*.launch.py")} == {
        p.name for p in (REPO / "launch").glob("*.launch.py")}


@pytest.fixture(scope="module", params=["plain", "symlink"])
def colcon_install(request, tmp_path_factory) -> Path:
    """Build the package with colcon in a throw-away workspace; return the package prefix."""
    colcon = _colcon()
    ws = tmp_path_factory.mktemp(f"colcon_{request.param}")
    _copy_package(ws / "src" / PKG)
    cmd = [
        colcon,
        "--log-base",
        str(ws / "log"),
        "build",
        "--base-paths",
        str(ws / "src"),
        "--build-base",
        str(ws / "build"),
        "--install-base",
        str(ws / "install"),
        "--executor",
        "sequential",
        "--event-handlers",
        "console_direct-",
        "console_start_end-",
        "summary-",
    ]
    if request.param == "symlink":
        cmd.append("--symlink-install")
    env = _clean_env(COLCON_HOME=str(ws / "colcon_home"))  # no user defaults.yaml
    proc = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout}\n{proc.stderr}"
    return ws / "install" / PKG


@pytest.mark.slow
def test_colcon_build_installs_ros_layout(colcon_install: Path) -> None:
    _assert_ros_layout(colcon_install)


@pytest.mark.slow
def test_colcon_workspace_runs_installed_package(colcon_install: Path, tmp_path: Path) -> None:
    """`source install/setup.bash`, then the package and `ros2 run reach_ros reach-ros` work.

    The sourced workspace must provide reach_ros itself (from the workspace, not from the venv
    that runs these tests), and the executable in lib/reach_ros must run.
    """
    ws = colcon_install.parents[1]
    script = (
        "set -e\n"
        'source "$WS/install/setup.bash"\n'
        'python -c "import reach_ros; print(reach_ros.__file__)"\n'
        '"$WS/install/reach_ros/lib/reach_ros/reach-ros" --help\n'
    )
    env = _clean_env(
        WS=str(ws),
        PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', os.defpath)}",
    )
    proc = subprocess.run(
        ["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    imported_from = Path(proc.stdout.splitlines()[0]).resolve()
    assert ws.resolve() in imported_from.parents, imported_from
    assert "usage" in proc.stdout.lower()


def _pip_prefix() -> Path:
    """sys.prefix, when this interpreter's environment holds a (non-editable) pip install."""
    try:
        dist = importlib.metadata.distribution(PKG)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("reach_ros is not pip-installed here (scripts/test installs it)")
    prefix = Path(sys.prefix).resolve()
    location = Path(dist.locate_file("")).resolve()
    if prefix not in location.parents:
        pytest.skip(f"reach_ros is installed outside sys.prefix ({location})")
    return prefix


def test_pip_install_has_ros_layout() -> None:
    prefix = _pip_prefix()
    _assert_ros_layout(prefix)
    for exe in EXECUTABLES:  # console scripts, for a venv on PATH
        _assert_executable(prefix / "bin" / exe)


def test_pip_install_resolves_through_ament_index() -> None:
    prefix = _pip_prefix()
    code = (
        "from ament_index_python.packages import get_package_prefix, "
        "get_package_share_directory\n"
        "print(get_package_prefix('reach_ros'))\n"
        "print(get_package_share_directory('reach_ros'))\n"
    )
    env = _clean_env(AMENT_PREFIX_PATH=str(prefix))
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    got_prefix, got_share = proc.stdout.split()
    assert Path(got_prefix).resolve() == prefix
    assert Path(got_share).resolve() == prefix / "share" / PKG
    assert (Path(got_share) / "package.xml").is_file()


def test_pip_launcher_runs_without_venv_on_path(tmp_path: Path) -> None:
    """`<venv>/lib/reach_ros/reach-ros` picks the venv's interpreter by itself."""
    prefix = _pip_prefix()
    env = _clean_env(PATH=os.defpath)  # no venv bin/ on PATH, not even an activated one
    env.pop("VIRTUAL_ENV", None)
    exe = prefix / "lib" / PKG / "reach-ros"
    proc = subprocess.run(
        [str(exe), "--help"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "usage" in proc.stdout.lower()


def test_console_entry_points_resolve(tmp_path: Path) -> None:
    """Each console script's target (e.g. reach_ros.ros.node:main) imports and is callable."""
    _pip_prefix()
    code = (
        "import importlib.metadata as md\n"
        "eps = [e for e in md.distribution('reach_ros').entry_points"
        " if e.group == 'console_scripts']\n"
        "assert sorted(e.name for e in eps) == ['reach-ros', 'reach_lifecycle_node',"
        " 'reach_lifecycle_shield', 'reach_node', 'reach_shield'], eps\n"
        "for e in eps:\n"
        "    assert callable(e.load()), e\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr


def test_versions_agree() -> None:
    """package.xml, setup.py (via reach_ros.__version__) and the installed metadata."""
    import reach_ros

    root = ET.parse(REPO / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == PKG
    assert root.findtext("version") == reach_ros.__version__
    assert root.findtext("export/build_type") == "ament_python"
    try:
        installed = importlib.metadata.version(PKG)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip(f"{PKG} is not installed in this environment (no metadata to compare)")
    assert installed == reach_ros.__version__


def test_pyproject_is_tool_config_only() -> None:
    """A [build-system]/[project] table would change how pip and colcon build the package."""
    import tomllib

    with open(REPO / "pyproject.toml", "rb") as f:
        data = tomllib.load(f)
    assert set(data) <= {"tool"}, sorted(data)
