"""Start-up, the cache across restarts, and shutdown: "not ready" answers while computing, cache
hits, corrupt cache files recomputed, SIGINT/SIGTERM exit 0 with nothing half-written."""

from __future__ import annotations

import shutil
import signal
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.srv import GetMap, GetPlan, LoadMap
from ros_helpers import NODE, RosClient, small_params, start_node, wait_ready
from std_srvs.srv import Trigger

from reach_ros.cache import TableCache
from reach_ros.config import flatten, validate
from reach_ros.model import build_model, table_key

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def ros():
    client = RosClient()
    yield client
    client.close()


def _slow_params(tmp):
    """About five seconds of DP (200 x 200 cells, 400 steps)."""
    params = small_params(tmp, horizon=400, default_horizon=400, problems=["reach_avoid_max"])
    params["grid"] = {"origin": [0, 0], "size": [20, 20], "resolution": 0.1}
    return params


def test_services_answer_not_ready_until_the_first_tables_and_sigint_stops_cleanly(
        tmp_path, ros):
    proc = start_node(tmp_path, _slow_params(tmp_path))
    try:
        proc.wait_for_log("computing reach_avoid_max")
        base = f"{NODE}/reach_avoid_max"
        req = GetPlan.Request()
        req.start.pose.position.x, req.start.pose.position.y = 5.5, 13.5
        plan = ros.call(GetPlan, f"{base}/get_plan", req, timeout=10).plan
        grid = ros.call(GetMap, f"{base}/get_risk_map", GetMap.Request(), timeout=10).map
        query = ros.call(LoadMap, f"{base}/query_map", LoadMap.Request(map_url="risk"),
                         timeout=10)
        assert "tables ready" not in proc.log(), "the test configuration computed too fast"
        assert plan.poses == [] and plan.header.frame_id == "map"
        assert grid.info.width == 0 and len(grid.data) == 0 and grid.header.frame_id == "map"
        assert query.result == LoadMap.Response.RESULT_UNDEFINED_FAILURE
        diag = ros.wait_for_message(
            DiagnosticArray, "/diagnostics", qos=10,
            predicate=lambda m: any(s.hardware_id == NODE for s in m.status))
        status = next(s for s in diag.status if s.hardware_id == NODE)
        assert status.level == DiagnosticStatus.WARN and "not ready" in status.message
        proc.wait_for_log(r"get_plan: not ready \(computing the first tables\)")
        # a recompute request while computing is accepted (the newest request wins)
        assert ros.call(Trigger, f"{NODE}/recompute", Trigger.Request()).success
        assert "tables ready" not in proc.log()
    finally:
        rc = proc.stop(signal.SIGINT)
    assert rc == 0, proc.log()
    assert "tables ready" not in proc.log()
    cache_dir = tmp_path / "cache"
    assert not cache_dir.exists() or list(cache_dir.iterdir()) == []  # nothing half-written


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_restart_serves_from_the_cache_and_signals_exit_zero(tmp_path, sig):
    first = start_node(tmp_path, name="first")
    wait_ready(first)
    assert first.stop(sig) == 0
    assert "reach_avoid_max computed, invariance_max computed" in first.log()
    second = start_node(tmp_path, name="second")
    text = wait_ready(second)
    assert second.stop(sig) == 0
    assert "reach_avoid_max cache, invariance_max cache" in text


@pytest.fixture(scope="module")
def good_cache(tmp_path_factory) -> Path:
    """The cache a first node on :func:`small_params` leaves (each damage case copies it)."""
    tmp = tmp_path_factory.mktemp("first")
    first = start_node(tmp, small_params(tmp), name="first")
    wait_ready(first)
    assert first.stop() == 0
    return tmp / "cache"


@pytest.mark.parametrize("damage", ["truncate", "garbage", "other_config"])
def test_a_defective_cache_file_is_recomputed_not_served(tmp_path, ros, good_cache, damage):
    params = small_params(tmp_path)
    shutil.copytree(good_cache, tmp_path / "cache")
    model = build_model(validate(flatten(params)))
    cache = TableCache(tmp_path / "cache")
    path = cache.path("reach_avoid_max", table_key(model, "reach_avoid_max"))
    good = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(good[: len(good) // 3])
    elif damage == "garbage":
        path.write_bytes(b"\x00" * len(good))
    else:  # a valid table of another configuration under this name
        other = cache.path("invariance_max", table_key(model, "invariance_max"))
        path.write_bytes(other.read_bytes())
    second = start_node(tmp_path, params, name="second")
    text = wait_ready(second)
    try:
        assert "cache: ignoring" in text and str(path) in text
        assert "reach_avoid_max computed, invariance_max cache" in text
        served = ros.call(GetMap, f"{NODE}/reach_avoid_max/get_risk_map", GetMap.Request()).map
        assert served.info.width == 20
    finally:
        assert second.stop() == 0
    assert path.read_bytes() != good[: len(good) // 3]
    table = cache.load("reach_avoid_max", table_key(model, "reach_avoid_max"),
                       model.safe_mask, model.target_mask)
    assert table is not None  # the recomputed table replaced the bad file


def test_start_up_computation_failure_exits_non_zero(tmp_path):
    params = small_params(tmp_path)
    params["obstacles"] = {"boxes": [0.0, 0.0, 20.0, 20.0]}  # no free cell at all
    proc = start_node(tmp_path, params)
    proc.proc.wait(60)
    assert proc.stop() == 2
    assert "a safe set with at least one free cell" in proc.log()
