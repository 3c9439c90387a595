"""reach_node over DDS: the interface exists with the right types and QoS, and what it serves
equals the tables (maps under the documented rounding, plans under the policy)."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap, GetPlan, LoadMap
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from ros_helpers import NODE, RosClient, small_params, start_node, wait_ready
from std_msgs.msg import Float32MultiArray
from visualization_msgs.msg import MarkerArray

from reach_ros.cache import TableCache
from reach_ros.config import flatten, validate
from reach_ros.frames import heading_to_yaw
from reach_ros.model import build_model, solve, table_key
from reach_ros.ros.convert import quaternion_yaw, values_from_msg
from reach_ros.ros.layers import risk_percent, safe_set_mask
from reach_ros.ros.plan import Planner

pytestmark = pytest.mark.ros
PROBLEMS = ("reach_avoid_max", "invariance_max")
H = 20  # default_horizon of the small configuration
P = 0.9  # its threshold


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("interface")
    proc = start_node(tmp)
    wait_ready(proc)
    yield proc, tmp
    assert proc.stop() == 0, proc.log()


@pytest.fixture(scope="module")
def model(node):
    return build_model(validate(flatten(small_params(node[1]))))


@pytest.fixture(scope="module")
def tables(node, model):
    """The tables the node serves (its cache files), checked against a fresh solve."""
    cache = TableCache(node[1] / "cache")
    out = {}
    for problem in PROBLEMS:
        served = cache.load(problem, table_key(model, problem))
        assert served is not None
        assert np.allclose(served.values, solve(model, problem).values, atol=1e-12)
        out[problem] = served
    return out


def _free_starts(table, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cells = table.grid.centres()[table.safe_mask.ravel()]
    picks = cells[rng.integers(len(cells), size=n)]
    return picks + rng.uniform(-0.45, 0.45, size=picks.shape)


def _plan_request(x: float, y: float, frame: str = "") -> GetPlan.Request:
    req = GetPlan.Request()
    req.start.header.frame_id = frame
    req.start.pose.position.x, req.start.pose.position.y = float(x), float(y)
    return req


def test_services_and_topics_exist_with_their_types(ros):
    expected_services = {f"{NODE}/recompute": "std_srvs/srv/Trigger",
                         f"{NODE}/set_map": "nav_msgs/srv/SetMap",
                         f"{NODE}/query_map": "nav_msgs/srv/LoadMap"}
    expected_topics = {"/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
    for p in PROBLEMS:
        expected_services.update({f"{NODE}/{p}/get_risk_map": "nav_msgs/srv/GetMap",
                                  f"{NODE}/{p}/get_safe_set": "nav_msgs/srv/GetMap",
                                  f"{NODE}/{p}/query_map": "nav_msgs/srv/LoadMap",
                                  f"{NODE}/{p}/get_plan": "nav_msgs/srv/GetPlan"})
        expected_topics.update({f"{NODE}/{p}/risk_map": "nav_msgs/msg/OccupancyGrid",
                                f"{NODE}/{p}/safe_set": "nav_msgs/msg/OccupancyGrid",
                                f"{NODE}/{p}/values": "std_msgs/msg/Float32MultiArray",
                                f"{NODE}/{p}/policy_markers":
                                    "visualization_msgs/msg/MarkerArray"})

    def graph():
        services = dict((n, t) for n, t in ros.node.get_service_names_and_types())
        topics = dict((n, t) for n, t in ros.node.get_topic_names_and_types())
        ok = all(services.get(n) == [t] for n, t in expected_services.items()) and all(
            topics.get(n) == [t] for n, t in expected_topics.items())
        return ok and (services, topics)

    ros.wait_until(graph, what="the node's services and topics in the graph")
    for p in PROBLEMS:
        for name in ("risk_map", "safe_set", "values", "policy_markers"):
            infos = ros.node.get_publishers_info_by_topic(f"{NODE}/{p}/{name}")
            assert len(infos) == 1
            qos = infos[0].qos_profile
            assert qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
            assert qos.reliability == ReliabilityPolicy.RELIABLE


@pytest.mark.parametrize("problem", PROBLEMS)
def test_maps_equal_the_table_under_the_documented_rounding(ros, tables, problem):
    v = tables[problem].values_at(H)
    risk_topic = ros.wait_for_message(OccupancyGrid, f"{NODE}/{problem}/risk_map")
    safe_topic = ros.wait_for_message(OccupancyGrid, f"{NODE}/{problem}/safe_set")
    risk_srv = ros.call(GetMap, f"{NODE}/{problem}/get_risk_map", GetMap.Request()).map
    safe_srv = ros.call(GetMap, f"{NODE}/{problem}/get_safe_set", GetMap.Request()).map
    for msg in (risk_topic, safe_topic, risk_srv, safe_srv):
        assert (msg.info.width, msg.info.height) == (20, 20)
        assert msg.info.resolution == 1.0 and msg.header.frame_id == "map"
        assert (msg.info.origin.position.x, msg.info.origin.position.y) == (0.0, 0.0)
    for msg in (risk_topic, risk_srv):
        data = np.asarray(msg.data, np.int8).reshape(20, 20)
        assert np.array_equal(data, risk_percent(v))
        # conservative: never below 100 (1 - V), 0 only where V is 1
        assert np.all(data >= 100 * (1 - v) - 1e-9) and np.all(data < 100 * (1 - v) + 1)
        assert np.all(v[data == 0] > 1 - 1e-9)
    for msg in (safe_topic, safe_srv):
        data = np.asarray(msg.data, np.int8).reshape(20, 20)
        assert np.array_equal(data, safe_set_mask(v, P))
        assert np.array_equal(data == 0, v >= P)


@pytest.mark.parametrize("problem", PROBLEMS)
def test_values_and_markers_topics(ros, tables, problem):
    table = tables[problem]
    msg = ros.wait_for_message(Float32MultiArray, f"{NODE}/{problem}/values")
    values, horizon = values_from_msg(msg)
    assert horizon == H and values.shape == (20, 20)
    assert np.array_equal(values, table.values_at(H).astype(np.float32))
    markers = ros.wait_for_message(MarkerArray, f"{NODE}/{problem}/policy_markers")
    arrows = [m for m in markers.markers if m.action == m.ADD]
    assert markers.markers[0].action == markers.markers[0].DELETEALL
    assert len(arrows) == int((table.policy_at(H) >= 0).sum())
    for m in arrows:
        a = int(table.action_index_at(np.array([[m.pose.position.x, m.pose.position.y]]), H)[0])
        assert quaternion_yaw(m.pose.orientation) == pytest.approx(table.actions[a, 0])


@pytest.mark.parametrize("problem", PROBLEMS)
def test_get_plan_starts_with_the_optimal_yaw_and_follows_the_policy(ros, tables, model,
                                                                      problem):
    table = tables[problem]
    planner = Planner(table, model.system, yaw_actions=True)
    with_action = 0
    for x, y in _free_starts(table, 60):
        frame = "map" if with_action % 2 else ""  # empty frame means the node's frame
        plan = ros.call(GetPlan, f"{NODE}/{problem}/get_plan", _plan_request(x, y, frame)).plan
        assert plan.header.frame_id == "map" and plan.poses
        a = int(table.action_index_at(np.array([[x, y]]), H)[0])
        first = plan.poses[0]
        assert (first.pose.position.x, first.pose.position.y) == (x, y)
        if a < 0:
            assert len(plan.poses) == 1
            continue
        with_action += 1
        yaw = quaternion_yaw(first.pose.orientation)
        assert yaw == pytest.approx(table.actions[a, 0], abs=1e-9)
        assert yaw == pytest.approx(float(heading_to_yaw(model.system.actions[a, 0])), abs=1e-9)
        expected = planner.plan(x, y, H)
        assert len(plan.poses) == len(expected) >= 2
        for i, (pose, (ex, ey, eyaw)) in enumerate(zip(plan.poses, expected)):
            assert (pose.pose.position.x, pose.pose.position.y) == pytest.approx((ex, ey))
            assert quaternion_yaw(pose.pose.orientation) == pytest.approx(eyaw, abs=1e-9)
            assert pose.header.stamp.sec == i and pose.header.stamp.nanosec == 0  # 1 s steps
            assert pose.header.frame_id == "map"
    assert with_action >= 20


def test_get_plan_horizon_is_read_off_the_goal_stamp(ros, tables, model):
    table = tables["reach_avoid_max"]
    planner = Planner(table, model.system, yaw_actions=True)
    x, y = 5.5, 13.5
    lengths = []
    for h in (1, 5, 12, 0):
        req = _plan_request(x, y)
        req.start.header.stamp.sec = 100
        req.start.header.stamp.nanosec = 250_000_000
        req.goal.header.stamp.sec = 100 + h
        req.goal.header.stamp.nanosec = 250_000_000
        plan = ros.call(GetPlan, f"{NODE}/reach_avoid_max/get_plan", req).plan
        expected = planner.plan(x, y, h)
        assert len(plan.poses) == len(expected) <= h + 1
        assert np.allclose([(p.pose.position.x, p.pose.position.y) for p in plan.poses],
                           [(ex, ey) for ex, ey, _ in expected])
        assert plan.poses[0].header.stamp.sec == 100
        assert plan.poses[0].header.stamp.nanosec == 250_000_000
        lengths.append(len(plan.poses))
    assert lengths[0] == 2 and lengths[-1] == 1 and max(lengths) > 2


@pytest.mark.parametrize("url, horizon, p", [
    ("safe_set?p=0.99&horizon=20", 20, 0.99),
    ("safe_set?p=0.2&horizon=3", 3, 0.2),
    ("safe_set", H, P),
    ("risk?horizon=7", 7, None),
    ("risk", H, None),
    ("risk_map?horizon=0", 0, None),
])
def test_query_map_answers_the_requested_layer(ros, tables, url, horizon, p):
    for problem in PROBLEMS:
        res = ros.call(LoadMap, f"{NODE}/{problem}/query_map", LoadMap.Request(map_url=url))
        assert res.result == LoadMap.Response.RESULT_SUCCESS
        data = np.asarray(res.map.data, np.int8).reshape(20, 20)
        v = tables[problem].values_at(horizon)
        assert np.array_equal(data, risk_percent(v) if p is None else safe_set_mask(v, p))
        # the node-wide query_map takes <problem>/<layer>
        res2 = ros.call(LoadMap, f"{NODE}/query_map", LoadMap.Request(map_url=f"{problem}/{url}"))
        assert res2.result == LoadMap.Response.RESULT_SUCCESS
        assert np.array_equal(np.asarray(res2.map.data, np.int8).reshape(20, 20), data)


def test_diagnostics_report_the_served_tables(ros):
    msg = ros.wait_for_message(
        DiagnosticArray, "/diagnostics",
        predicate=lambda m: any(s.hardware_id == NODE for s in m.status), qos=10)
    status = next(s for s in msg.status if s.hardware_id == NODE)
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == DiagnosticStatus.OK
    assert values["generation"] == "1" and float(values["table_age_s"]) >= 0
    assert float(values["compute_time_s"]) >= 0 and "reach_avoid_max=" in values["sources"]


def test_late_subscribers_receive_the_latched_maps(node, tables):
    late = RosClient("reach_late_subscriber")  # a new participant, long after publication
    try:
        for problem in PROBLEMS:
            risk = late.wait_for_message(OccupancyGrid, f"{NODE}/{problem}/risk_map")
            assert np.array_equal(np.asarray(risk.data, np.int8).reshape(20, 20),
                                  risk_percent(tables[problem].values_at(H)))
            late.wait_for_message(OccupancyGrid, f"{NODE}/{problem}/safe_set")
            late.wait_for_message(Float32MultiArray, f"{NODE}/{problem}/values")
            late.wait_for_message(MarkerArray, f"{NODE}/{problem}/policy_markers")
    finally:
        late.close()


def test_four_concurrent_clients_of_500_calls_each(ros, tables, model):
    table = tables["reach_avoid_max"]
    planner = Planner(table, model.system, yaw_actions=True)
    starts = _free_starts(table, 50, seed=3)
    expected_plans = [len(planner.plan(x, y, H)) for x, y in starts]
    expected_map = safe_set_mask(table.values_at(10), 0.7)
    plan_srv = f"{NODE}/reach_avoid_max/get_plan"
    map_srv = f"{NODE}/reach_avoid_max/query_map"
    ros.client(GetPlan, plan_srv)
    ros.client(LoadMap, map_srv)
    failures: list[str] = []

    def work(worker: int) -> None:
        try:
            for i in range(500):
                if (i + worker) % 2:
                    k = (i * 7 + worker) % len(starts)
                    res = ros.call(GetPlan, plan_srv, _plan_request(*starts[k]), timeout=10)
                    if len(res.plan.poses) != expected_plans[k]:
                        failures.append(f"worker {worker} call {i}: plan length")
                else:
                    res = ros.call(LoadMap, map_srv,
                                   LoadMap.Request(map_url="safe_set?p=0.7&horizon=10"),
                                   timeout=10)
                    data = np.asarray(res.map.data, np.int8).reshape(20, 20)
                    if res.result != 0 or not np.array_equal(data, expected_map):
                        failures.append(f"worker {worker} call {i}: map")
        except AssertionError as exc:
            failures.append(f"worker {worker}: {exc}")

    threads = [threading.Thread(target=work, args=(w,)) for w in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    assert not any(t.is_alive() for t in threads)
    assert failures == []


def test_served_yaw_is_rep103(ros, tables):
    """A heading robot commanded north (paper heading 0) has yaw +pi/2 on the interface."""
    table = tables["reach_avoid_max"]
    north = int(np.argmin(np.abs(table.actions[:, 0] - math.pi / 2)))
    assert table.actions[north, 0] == pytest.approx(math.pi / 2)
    policy = table.policy_at(H)
    ii, jj = np.nonzero(policy == north)
    assert len(ii)
    x, y = jj[0] + 0.5, ii[0] + 0.5
    plan = ros.call(GetPlan, f"{NODE}/reach_avoid_max/get_plan", _plan_request(x, y)).plan
    assert quaternion_yaw(plan.poses[0].pose.orientation) == pytest.approx(math.pi / 2)
    assert plan.poses[1].pose.position.y - plan.poses[0].pose.position.y == pytest.approx(2.0)
