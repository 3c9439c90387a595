"""``reach-ros plan | query | set-map | recompute | status`` against a running node: what the
docs' ``ros2`` examples do, without the ``ros2`` command line (issue 11, items 10 and 11)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from ros_helpers import NODE, REPO, start_node, wait_ready

from reach_ros.core.grid import Grid
from reach_ros.mapio import OccupancyMap, load_map_yaml, write_map_yaml

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli_node")
    proc = start_node(tmp)
    wait_ready(proc)
    yield proc, tmp
    assert proc.stop() == 0, proc.log()


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "reach_ros.cli", *args, "--node", NODE],
                          capture_output=True, text=True, cwd=REPO, timeout=120)


def test_plan_prints_the_action_and_the_poses(node):
    out = _cli("plan", "5.5", "13.5", "--horizon", "5")
    assert out.returncode == 0, out.stderr
    assert "action       yaw" in out.stdout
    poses = [line for line in out.stdout.splitlines() if line[:3].strip().isdigit()]
    assert 2 <= len(poses) <= 6
    refused = _cli("plan", "8.5", "5.5")  # inside the wall
    assert refused.returncode == 1 and "returned no plan" in refused.stderr


def test_query_prints_a_summary_and_writes_a_map_server_map(node):
    _, tmp = node
    out = _cli("query", "safe_set?p=0.9&horizon=20", "--out", str(tmp / "omega.yaml"))
    assert out.returncode == 0, out.stderr
    assert "20 x 20 cells of 1 m" in out.stdout
    omega = load_map_yaml(tmp / "omega.yaml")
    assert omega.data.shape == (20, 20) and set(np.unique(omega.data)) <= {0, 100}
    bad = _cli("query", "safe_set?p=2")
    assert bad.returncode == 1 and "bad arguments" in bad.stderr


def test_set_map_from_a_map_server_file_then_recompute_and_status(node):
    proc, tmp = node
    data = np.zeros((20, 20), np.int8)
    data[4:, 12] = 100  # a new wall
    path = write_map_yaml(tmp / "room.yaml", OccupancyMap(data, Grid((0.0, 0.0), (1.0, 1.0),
                                                                      (20, 20))))
    out = _cli("set-map", str(path))
    assert out.returncode == 0, out.stderr
    assert "accepted 20 x 20 map" in out.stdout
    proc.wait_for_log(r"tables ready: generation 2 \(set_map")
    out = _cli("recompute")
    assert out.returncode == 0 and "recomputing as generation 3" in out.stdout, out.stderr
    proc.wait_for_log(r"tables ready: generation 3 \(recompute")
    out = _cli("status")
    assert out.returncode == 0, out.stderr
    assert "status       OK: serving generation 3" in out.stdout
    assert "handler_errors" in out.stdout
    missing = _cli("set-map", str(tmp / "nope.yaml"))
    assert missing.returncode == 2 and "nope.yaml" in missing.stderr


def test_the_docs_set_map_example_runs(node):
    """docs/node.md: ``reach-ros set-map config/paper_room_map.yaml`` (a 50 x 50 map: the
    node's 20 x 20 grid takes the occupancy under its cells' centres)."""
    proc, _ = node
    before = proc.count("tables ready")
    out = _cli("set-map", "config/paper_room_map.yaml")
    assert out.returncode == 0, out.stderr
    proc.wait_for_log("tables ready", count=before + 1)


def test_an_unreachable_node_is_an_error_not_a_hang():
    out = subprocess.run([sys.executable, "-m", "reach_ros.cli", "status", "--node",
                          "/nobody_here", "--timeout", "1"], capture_output=True, text=True,
                         cwd=REPO, timeout=60)
    assert out.returncode == 1 and "not available" in out.stderr
