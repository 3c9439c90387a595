"""A newcomer's first hour: the README's commands, exactly as written, in a fresh shell that
only sources the venv (``env -i bash -lc 'source .venv/bin/activate && ...'``)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV = REPO / ".venv"
pytestmark = pytest.mark.skipif(not (VENV / "bin" / "activate").exists(),
                                reason="needs the project venv (scripts/test makes it)")


def _fresh(tmp: Path, script: str, **kw) -> subprocess.CompletedProcess | subprocess.Popen:
    """``script`` in a login shell with an empty environment (plus an isolated DDS domain and
    HOME, which the commands do not depend on), in a copy of the repository's ``config/``."""
    work = tmp / "work"
    if not work.exists():
        work.mkdir()
        shutil.copytree(REPO / "config", work / "config")
        (work / ".venv").symlink_to(VENV)
    env = ["env", "-i", f"HOME={tmp}", f"ROS_DOMAIN_ID={1 + os.getpid() % 100}",
           "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST", "RCUTILS_COLORIZED_OUTPUT=0"]
    cmd = [*env, "bash", "-lc", f"cd {work} && source .venv/bin/activate && {script}"]
    if kw.pop("background", False):
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **kw)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, **kw)


def test_activation_sets_ament_prefix_path_and_deactivate_restores_it(tmp_path):
    out = _fresh(tmp_path, 'echo "in=$AMENT_PREFIX_PATH"; deactivate; '
                 'echo "out=${AMENT_PREFIX_PATH-unset}"')
    assert out.returncode == 0, out.stderr
    assert f"in={tmp_path / 'work' / '.venv'}" in out.stdout or f"in={VENV}" in out.stdout
    assert "out=unset" in out.stdout


@pytest.mark.slow
def test_package_lookups_work_after_activation(tmp_path):
    out = _fresh(tmp_path, "python -c \"from ament_index_python.packages import "
                 "get_package_share_directory as g; print(g('reach_ros'))\"")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("share/reach_ros")
    out = _fresh(tmp_path, "reach-ros bench --help")
    assert out.returncode == 0 and "usage: reach-ros bench" in out.stdout, out.stderr


@pytest.mark.slow
def test_entry_points_find_their_prefix_without_activation(tmp_path):
    """Not even activated: the entry point falls back to its own prefix."""
    code = ("import os; from reach_ros.cli import ament_prefix_default; ament_prefix_default(); "
            "from reach_ros.experiments.common import paper_config; "
            "print(paper_config()['horizon'], "
            "os.environ['AMENT_PREFIX_PATH'])")
    out = subprocess.run(["env", "-i", f"HOME={tmp_path}", str(VENV / "bin" / "python"), "-c",
                          code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "100"


@pytest.mark.slow
def test_readme_cli_commands_as_written(tmp_path):
    out = _fresh(tmp_path, "reach-ros compute config/paper_room.yaml --problem "
                 "reach_avoid_max --horizon 100 --out out/ra.npz && reach-ros info out/ra.npz")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "problem      reach_avoid_max" in out.stdout
    assert (tmp_path / "work" / "out" / "ra.npz").exists()


@pytest.mark.slow
def test_readme_node_command_as_written(tmp_path):
    proc = _fresh(tmp_path, "exec reach_node --ros-args --params-file config/paper_room.yaml",
                  background=True)
    text = ""
    try:
        deadline = time.monotonic() + 120
        while "tables ready" not in text and time.monotonic() < deadline:
            line = proc.stdout.readline().decode(errors="replace")
            if not line and proc.poll() is not None:
                break
            text += line
        assert "tables ready" in text, text
        assert re.search(r"[0-9.]+ s after reach_node started", text)
    finally:
        proc.send_signal(signal.SIGINT)
        rest = proc.communicate(timeout=60)[0].decode(errors="replace")
    assert proc.returncode == 0, text + rest
    assert "Traceback" not in text + rest
