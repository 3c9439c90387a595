"""reach_node on the blocked engine over DDS: every service and topic answers from chunked
tables as from in-memory ones; the query services are found on the visible
``reach_node_services`` node; markers reach a late subscriber with the documented QoS;
deadlines round down; faults show on /diagnostics and bad requests of every kind cost a
bounded number of log lines. One node for the whole module."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap, GetPlan, LoadMap, SetMap
from rcl_interfaces.srv import GetParameters
from ros_helpers import (
    LATCHED,
    NAMESPACE,
    NODE,
    occupancy_grid_msg,
    small_params,
    start_node,
    wait_ready,
)
from std_msgs.msg import Float32MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from reach_ros.config import flatten, validate
from reach_ros.core.chunked import ChunkedTable
from reach_ros.frames import interface_actions
from reach_ros.model import build_model
from reach_ros.ros.convert import values_from_msg
from reach_ros.ros.layers import risk_percent, safe_set_mask
from reach_ros.ros.plan import Planner

pytestmark = pytest.mark.ros
PROBLEMS = ("reach_avoid_max", "invariance_max")
H, P = 20, 0.9  # default_horizon and threshold of the small configuration
FAULTY_HORIZON = 5  # a stage no other test reads: its chunk is corrupted in the fault test
KEPT = [0, 3, FAULTY_HORIZON, 7, H]
BLOCKED = {"compute": {"engine": "blocked", "block": 10},
           "table": {"chunk": 8, "keep_horizons": KEPT[:-1]}}


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("chunked")
    proc = start_node(tmp, small_params(tmp, **BLOCKED))
    wait_ready(proc)
    yield proc, tmp
    assert proc.stop() == 0, proc.log()


@pytest.fixture(scope="module")
def model(node):
    return build_model(validate(flatten(small_params(node[1], **BLOCKED))))


def _store(tmp: Path, problem: str) -> Path:
    """The newest chunked table of ``problem`` in the node's cache (the one served)."""
    stores = sorted((tmp / "cache").glob(f"{problem}-*.zarr"), key=lambda p: p.stat().st_mtime)
    assert stores, list((tmp / "cache").iterdir())
    return stores[-1]


@pytest.fixture(scope="module")
def tables(node):
    out = {p: ChunkedTable(_store(node[1], p)) for p in PROBLEMS}
    assert all(t.kept_horizons == KEPT for t in out.values())
    return out


def _grid(msg: OccupancyGrid) -> np.ndarray:
    return np.asarray(msg.data, np.int8).reshape(msg.info.height, msg.info.width)


def _query(ros, url: str, problem: str | None = None) -> LoadMap.Response:
    name = f"{NODE}/{problem}/query_map" if problem else f"{NODE}/query_map"
    return ros.call(LoadMap, name, LoadMap.Request(map_url=url))


def _plan_req(x: float, y: float, start_ns: int = 0, goal_ns: int = 0) -> GetPlan.Request:
    req = GetPlan.Request()
    req.start.header.frame_id = "map"
    req.start.pose.position.x, req.start.pose.position.y = x, y
    req.start.header.stamp.sec, req.start.header.stamp.nanosec = divmod(start_ns, 10**9)
    req.goal.header.stamp.sec, req.goal.header.stamp.nanosec = divmod(goal_ns, 10**9)
    return req


def _status(ros, predicate=lambda s: True) -> DiagnosticStatus:
    def ours(msg):
        return any(s.hardware_id == NODE and predicate(s) for s in msg.status)

    msg = ros.wait_for_message(DiagnosticArray, "/diagnostics", ours, qos=10)
    return next(s for s in msg.status if s.hardware_id == NODE)


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {v.key: v.value for v in status.values}


@pytest.mark.parametrize("problem", PROBLEMS)
def test_map_services_answer_the_chunked_table_under_the_documented_rounding(ros, tables,
                                                                            problem):
    v = tables[problem].values_at(H)
    risk = ros.call(GetMap, f"{NODE}/{problem}/get_risk_map", GetMap.Request()).map
    safe = ros.call(GetMap, f"{NODE}/{problem}/get_safe_set", GetMap.Request()).map
    assert np.array_equal(_grid(risk), risk_percent(v))
    assert np.array_equal(_grid(safe), safe_set_mask(v, P))
    for url, h, layer in (("safe_set?p=0.5&horizon=7", 7, "safe"), ("risk?horizon=3", 3, "risk"),
                          ("risk_map", H, "risk")):
        for res in (_query(ros, url, problem), _query(ros, f"{problem}/{url}")):
            assert res.result == LoadMap.Response.RESULT_SUCCESS, url
            want = (risk_percent(tables[problem].values_at(h)) if layer == "risk" else
                    safe_set_mask(tables[problem].values_at(h), 0.5))
            assert np.array_equal(_grid(res.map), want), url
    for name in ("get_certified_risk_map", "get_certified_safe_set"):
        assert ros.call(GetMap, f"{NODE}/{problem}/{name}", GetMap.Request()).map.info.width == 0
    assert _query(ros, "risk?bound=lower", problem).result == \
        LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
    assert _query(ros, "risk?horizon=99", problem).result == \
        LoadMap.Response.RESULT_INVALID_MAP_METADATA


def test_a_horizon_the_chunked_table_does_not_keep_is_refused_with_the_kept_ones(node, ros):
    for url in ("risk?horizon=4", "safe_set?horizon=19&p=0.5"):
        assert _query(ros, url, "invariance_max").result == \
            LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
    node[0].wait_for_log(r"invariance_max/query_map: map_url 'risk\?horizon=4': V at horizon 4 "
                         r"is not kept in this chunked table \(table.keep_horizons\); kept: "
                         r"\[0, 3, 5, 7, 20\]")


@pytest.mark.parametrize("problem", PROBLEMS)
def test_plans_follow_the_chunked_tables_policy(ros, model, tables, problem):
    yaw = interface_actions(model.system)[1].value == "yaw_rad"
    planner = Planner(tables[problem], model.system, yaw)
    for x, y in ((2.5, 2.5), (12.5, 3.5), (15.5, 15.5)):
        want = planner.plan(x, y, H)
        poses = ros.call(GetPlan, f"{NODE}/{problem}/get_plan", _plan_req(x, y)).plan.poses
        got = [(p.pose.position.x, p.pose.position.y) for p in poses]
        assert got == [(px, py) for px, py, _ in want]


@pytest.mark.parametrize("problem", PROBLEMS)
def test_latched_topics_carry_the_chunked_table(ros, tables, problem):
    v = tables[problem].values_at(H)
    risk = ros.wait_for_message(OccupancyGrid, f"{NODE}/{problem}/risk_map")
    safe = ros.wait_for_message(OccupancyGrid, f"{NODE}/{problem}/safe_set")
    assert np.array_equal(_grid(risk), risk_percent(v))
    assert np.array_equal(_grid(safe), safe_set_mask(v, P))
    values, horizon = values_from_msg(
        ros.wait_for_message(Float32MultiArray, f"{NODE}/{problem}/values"))
    assert horizon == H and np.array_equal(values, v.astype(np.float32))
    markers = ros.wait_for_message(MarkerArray, f"{NODE}/{problem}/policy_markers")
    arrows = [m for m in markers.markers if m.action == m.ADD]
    assert len(arrows) == int((tables[problem].policy_at(H) >= 0).sum()) > 0


def test_diagnostics_are_ok_while_no_handler_has_failed(ros):
    status = _status(ros)
    assert status.level == DiagnosticStatus.OK, status.message
    assert _values(status)["handler_errors"] == "0"


def test_the_query_services_are_listed_on_the_visible_services_node(node, ros):
    expected = {f"{NODE}/query_map"} | {
        f"{NODE}/{p}/{s}" for p in PROBLEMS
        for s in ("get_plan", "query_map", "get_risk_map", "get_safe_set",
                  "get_certified_risk_map", "get_certified_safe_set")}

    def listed():
        names = ros.node.get_node_names_and_namespaces()
        if ("reach_node_services", NAMESPACE) not in names:
            return None
        found = {n for n, _ in ros.node.get_service_names_and_types_by_node(
            "reach_node_services", NAMESPACE)}
        return expected <= found and found

    found = ros.wait_until(listed, what="the query services on reach_node_services")
    assert {f"{NODE}/recompute", f"{NODE}/set_map"}.isdisjoint(found)
    own = {n for n, _ in ros.node.get_service_names_and_types_by_node("reach_node", NAMESPACE)}
    assert {f"{NODE}/recompute", f"{NODE}/set_map"} <= own
    assert f"(the query services are on node {NODE}_services)" in node[0].log()
    threshold = ros.call(GetParameters, f"{NODE}/get_parameters",
                         GetParameters.Request(names=["threshold"])).values[0]
    assert threshold.double_value == P


def test_policy_markers_reach_a_late_subscriber_with_the_documented_qos(ros, repo_root):
    """docs/node.md tells RViz's MarkerArray display to use Transient Local; a subscriber
    with that QoS, created long after the markers were published, receives them."""
    text = " ".join((repo_root / "docs" / "node.md").read_text().split())
    said = re.search(r"MarkerArray display on `\.\.\./policy_markers` \(its topic QoS: "
                     r"Reliability \"Reliable\", Durability \"Transient Local\"\)", text)
    assert said, "docs/node.md does not give the markers' QoS for RViz"
    for problem in PROBLEMS:
        markers = ros.wait_for_message(MarkerArray, f"{NODE}/{problem}/policy_markers",
                                       qos=LATCHED, timeout=10)
        assert markers.markers[0].action == markers.markers[0].DELETEALL


def test_a_deadline_one_nanosecond_short_of_a_step_is_not_passed(ros, tables):
    start = 100 * 10**9
    name = f"{NODE}/reach_avoid_max/get_plan"
    exact = ros.call(GetPlan, name, _plan_req(2.5, 14.5, start, start + 10**9)).plan.poses
    assert len(exact) == 2  # one step (an action matters next to the target)
    short = ros.call(GetPlan, name, _plan_req(2.5, 14.5, start, start + 10**9 - 1)).plan.poses
    assert len(short) == 1
    for n in (H, 7):
        goal = start + n * 10**9 - 1
        poses = ros.call(GetPlan, name, _plan_req(12.5, 3.5, start, goal)).plan.poses
        assert 1 <= len(poses) <= n
        last = poses[-1].header.stamp
        assert last.sec * 10**9 + last.nanosec <= goal


def _corrupt_values_chunk(store: Path, horizon: int) -> None:
    """Flip a byte in every chunk file of V at ``horizon`` (stage N - horizon, stored at its
    index among the kept stages)."""
    stage = store / "values" / "c" / str(ChunkedTable(store).stages.index(H - horizon))
    files = [f for f in stage.rglob("*") if f.is_file()]
    assert files
    for f in files:
        data = bytearray(f.read_bytes())
        data[-1] ^= 0x5A
        f.write_bytes(bytes(data))


def _lines(node, pattern: str) -> int:
    return node.count(pattern)


def test_faults_show_on_diagnostics_and_no_request_kind_floods_the_log(node, ros):
    """A chunk that fails its checksum makes query_map fail (255, counted, /diagnostics WARN
    with the count); 40 requests of that and of each kind of bad request each write a
    bounded number of lines: a burst of 10 per service, then one per second."""
    proc, tmp = node
    _corrupt_values_chunk(_store(tmp, "reach_avoid_max"), FAULTY_HORIZON)
    n = 40
    kinds = {
        "internal error": lambda: _query(ros, f"risk?horizon={FAULTY_HORIZON}",
                                         "reach_avoid_max"),
        "reach_avoid_max/query_map: map_url": lambda: _query(ros, "risk?horizon=x",
                                                              "reach_avoid_max"),
        "reach_avoid_max/get_plan: start": lambda: ros.call(
            GetPlan, f"{NODE}/reach_avoid_max/get_plan", _plan_req(1e9, 0.0)),
        r"\]: query_map: map_url": lambda: _query(ros, "nowhere/risk"),
        "set_map: refused": lambda: ros.call(
            SetMap, f"{NODE}/set_map",
            SetMap.Request(map=occupancy_grid_msg(3, 3, [0] * 8))),
    }
    for pattern, call in kinds.items():
        before = _lines(proc, pattern)
        began = time.monotonic()
        answers = [call() for _ in range(n)]
        elapsed = time.monotonic() - began
        if pattern == "internal error":
            assert all(a.result == LoadMap.Response.RESULT_UNDEFINED_FAILURE for a in answers)
        proc.wait_for_log(pattern, count=before + 1)
        written = _lines(proc, pattern) - before
        assert 1 <= written <= 10 + elapsed + 2, (pattern, written, elapsed)
    status = _status(ros, lambda s: _values(s)["handler_errors"] == str(n))
    assert status.level == DiagnosticStatus.WARN
    assert f"{n} handler errors" in status.message and "TableFormatError" in status.message
    assert _query(ros, "risk?horizon=3", "reach_avoid_max").result == 0  # still serving


def test_recompute_and_set_map_serve_new_chunked_tables(node, ros):
    proc, tmp = node
    seen = proc.count(r"tables ready: generation")
    res = ros.call(Trigger, f"{NODE}/recompute", Trigger.Request())
    assert res.success, res.message
    wait_ready(proc, seen + 1)
    fresh = ChunkedTable(_store(tmp, "reach_avoid_max"))
    res = _query(ros, f"risk?horizon={FAULTY_HORIZON}", "reach_avoid_max")
    assert res.result == 0  # the recomputed table replaced the corrupted one
    assert np.array_equal(_grid(res.map), risk_percent(fresh.values_at(FAULTY_HORIZON)))
    data = np.zeros((20, 20), np.int8)
    data[12:20, 8] = 100  # a second wall, from the top
    assert ros.call(SetMap, f"{NODE}/set_map", SetMap.Request(
        map=occupancy_grid_msg(20, 20, data.ravel().tolist()))).success
    wait_ready(proc, seen + 2)
    table = ChunkedTable(_store(tmp, "reach_avoid_max"))
    assert not table.safe_mask[15, 8]
    risk = ros.call(GetMap, f"{NODE}/reach_avoid_max/get_risk_map", GetMap.Request()).map
    assert np.array_equal(_grid(risk), risk_percent(table.values_at(H)))
