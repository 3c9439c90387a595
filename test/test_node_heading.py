"""reach_node serves (x, y, yaw) unicycle tables (issue 10, item 5; docs/node.md, "Robots with
a heading"): plans from the start pose's yaw bin, refused orientations, ``query_map``'s
``yaw=`` / ``heading=``, the best and worst heading maps, the values' yaw dimension and the
markers at ``marker_yaw``; checked over DDS against the real node on a small room (1 m cells,
8 yaw bins, 6 actions, horizon 12) and against the table it caches."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import Quaternion
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap, GetPlan, LoadMap
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from ros_helpers import (
    NAMESPACE,
    NODE,
    REPO,
    NodeProcess,
    RosClient,
    serving_node,
    wait_ready,
)
from std_msgs.msg import Float32MultiArray
from visualization_msgs.msg import MarkerArray
from yaw_reference import true_bin, true_heading

from reach_ros.cache import TableCache
from reach_ros.config import flatten, validate
from reach_ros.model import build_model, table_key
from reach_ros.ros.convert import quaternion_yaw, values_from_msg, yaw_quaternion
from reach_ros.ros.headings import pose_yaw
from reach_ros.ros.layers import risk_percent, safe_set_mask
from reach_ros.ros.plan import PlanError
from reach_ros.ros.queries import QueryError, parse_map_url

pytestmark = pytest.mark.ros
PROBLEMS = ("reach_avoid_max", "reach_avoid_min")
H = 12
P = 0.5
BINS = 8
OK = LoadMap.Response.RESULT_SUCCESS
BAD = LoadMap.Response.RESULT_INVALID_MAP_METADATA


def unicycle_params(tmp) -> dict:
    """An 8 m x 6 m room at 1 m cells with 8 yaw bins, a wall and a target corner."""
    return {
        "problems": list(PROBLEMS), "horizon": H, "default_horizon": H, "threshold": P,
        "cache_dir": str(tmp / "cache"),
        "grid": {"origin": [0.0, 0.0], "size": [8.0, 6.0], "resolution": 1.0,
                 "yaw_bins": BINS},
        "system": {"type": "unicycle", "dt": 1.0, "speeds": [0.0, 1.0],
                   "turn_rates": [-0.8, 0.0, 0.8], "speed_noise_std": 0.1,
                   "turn_rate_noise_std": 0.1, "substeps": 4},
        "kernel": {"samples": 100},
        "obstacles": {"boxes": [4.0, 0.0, 5.0, 4.0]},
        "target": {"boxes": [6.0, 0.0, 8.0, 2.0]},
    }


# -- units ----------------------------------------------------------------------------------
def test_start_orientation_is_read_as_yaw_or_refused_with_the_reason():
    assert pose_yaw(yaw_quaternion(2.5)) == pytest.approx(2.5)
    assert pose_yaw(Quaternion(x=0.0, y=0.0, z=1.0, w=0.0)) == pytest.approx(math.pi)
    flipped = yaw_quaternion(-2.0)
    flipped.z, flipped.w = -flipped.z, -flipped.w  # -q is the same rotation
    assert pose_yaw(flipped) == pytest.approx(-2.0)
    tilt = 0.04  # a small roll is read as the yaw of the projected heading
    q = Quaternion(x=math.sin(tilt / 2) * math.cos(1.0), y=math.sin(tilt / 2) * math.sin(1.0),
                   z=0.0, w=math.cos(tilt / 2))
    assert pose_yaw(q) == pytest.approx(quaternion_yaw(q))
    for q, words in ((Quaternion(x=0.0, y=0.0, z=0.0, w=2.0), "not a unit quaternion"),
                     (Quaternion(x=0.0, y=0.0, z=0.0, w=0.0), "not a unit quaternion"),
                     (Quaternion(x=0.0, y=0.0, z=math.nan, w=1.0), "not finite"),
                     (Quaternion(x=math.sin(0.25), y=0.0, z=0.0, w=math.cos(0.25)), "tilted")):
        with pytest.raises(PlanError, match=words):
            pose_yaw(q)


def test_query_grammar_takes_a_yaw_or_a_heading_on_heading_tables_only():
    q = parse_map_url("safe_set?p=0.5&yaw=-3.1", 5, 0.9, 10, heading_table=True)
    assert (q.yaw, q.heading, q.p) == (-3.1, None, 0.5)
    assert parse_map_url("risk", 5, 0.9, 10, heading_table=True).heading == "best"
    assert parse_map_url("risk?heading=worst", 5, 0.9, 10, heading_table=True).heading == \
        "worst"
    assert parse_map_url("risk", 5, 0.9, 10).heading is None
    for url, table3 in (("risk?yaw=1", False), ("risk?heading=best", False),
                        ("risk?yaw=nan", True), ("risk?yaw=1e999", True),
                        ("risk?yaw=", True), ("risk?heading=sideways", True),
                        ("risk?yaw=1&heading=best", True)):
        with pytest.raises(QueryError) as err:
            parse_map_url(url, 5, 0.9, 10, heading_table=table3)
        assert err.value.kind == "bad_argument"


# -- the node on a unicycle room ------------------------------------------------------------
@pytest.fixture(scope="module")
def node(tmp_path_factory):
    yield from serving_node(tmp_path_factory, "heading_node", unicycle_params)


@pytest.fixture(scope="module")
def model(node):
    return build_model(validate(flatten(unicycle_params(node[1]))))


@pytest.fixture(scope="module")
def tables(node, model):
    cache = TableCache(node[1] / "cache")
    out = {p: cache.load(p, table_key(model, p)) for p in PROBLEMS}
    assert all(t is not None and t.values.shape == (H + 1, BINS, 6, 8) for t in out.values())
    return out


def _plan(ros, x: float, y: float, q: Quaternion, node: str = NODE):
    req = GetPlan.Request()
    req.start.header.frame_id = "map"
    req.start.pose.position.x, req.start.pose.position.y = x, y
    req.start.pose.orientation = q
    return ros.call(GetPlan, f"{node}/reach_avoid_max/get_plan", req).plan


def _poses(path) -> np.ndarray:
    return np.array([[p.pose.position.x, p.pose.position.y,
                      quaternion_yaw(p.pose.orientation)] for p in path.poses])


def _bin(table, x: float, y: float, yaw: float) -> int:
    """The flat (yaw, y, x) cell of a pose by the core grid's own lookup."""
    return int(table.grid.cell_index(np.array([[x, y, yaw]]))[0])


def _first_step(model, table, x: float, y: float, yaw: float, h: int = H) -> np.ndarray:
    """The pose after one step of the served policy from (x, y, yaw) with h steps to go: the
    exact arc of the action of its (yaw, y, x) cell."""
    a = table.policy_at(h).reshape(-1)[_bin(table, x, y, yaw)]
    assert a >= 0
    return model.system.next_state(np.array([[x, y, yaw]]), model.system.actions[a:a + 1],
                                   np.zeros((1, 2)))[0]


def _same_pose(got: np.ndarray, want: np.ndarray) -> bool:
    return bool(np.allclose(got[:2], want[:2], atol=1e-9)
                and abs(math.remainder(got[2] - want[2], 2 * math.pi)) < 1e-6)


def test_plans_start_from_the_pose_yaw_and_follow_the_unicycle_arcs(ros, model, tables):
    table = tables["reach_avoid_max"]
    east = _poses(_plan(ros, 1.5, 1.5, yaw_quaternion(0.3)))
    south = _poses(_plan(ros, 1.5, 1.5, yaw_quaternion(-1.4)))
    assert len(east) > 2 and len(south) > 2
    assert east[0, 2] == pytest.approx(0.3) and south[0, 2] == pytest.approx(-1.4)
    assert not np.allclose(east[1], south[1])  # the heading changes the plan
    for path in (east, south):
        for i in range(len(path) - 1):  # every step is the policy's arc at the robot's pose
            x, y, yaw = path[i]
            want = _first_step(model, table, x, y, yaw, H - i)
            assert _same_pose(path[i + 1], want), (i, path[i + 1], want)


def test_plan_uses_the_yaw_bin_of_the_quaternion_across_the_wrap_at_pi(ros, model, tables):
    table = tables["reach_avoid_max"]
    policy = table.policy_at(H)
    # a free cell where the last bin ([pi - d, pi)) and bin 0 ([-pi, -pi + d)) act differently
    cells = [(i, j) for i in range(6) for j in range(8)
             if table.safe_mask[0, i, j] and not table.target_mask[0, i, j]
             and policy[0, i, j] >= 0 and policy[BINS - 1, i, j] >= 0
             and policy[0, i, j] != policy[BINS - 1, i, j]]
    assert cells, "the table has no cell where the two bins at +-pi differ"
    i, j = cells[0]
    x, y = j + 0.5, i + 0.5
    half_turn = Quaternion(x=0.0, y=0.0, z=1.0, w=0.0)  # yaw pi exactly: bin 0
    for yaw, expected_bin in ((math.pi - 0.01, BINS - 1), (-math.pi + 0.01, 0),
                              (math.pi, 0), (math.pi + 0.01, 0), (-math.pi - 0.01, BINS - 1)):
        q = half_turn if yaw == math.pi else yaw_quaternion(yaw)
        path = _poses(_plan(ros, x, y, q))
        assert _bin(table, x, y, yaw) // 48 == expected_bin
        assert _same_pose(path[1], _first_step(model, table, x, y, yaw)), yaw
    upper = _poses(_plan(ros, x, y, yaw_quaternion(math.pi - 0.01)))
    lower = _poses(_plan(ros, x, y, yaw_quaternion(-math.pi + 0.01)))
    assert not _same_pose(upper[1] - upper[0], lower[1] - lower[0])


def test_client_plans_and_reads_values_at_the_start_yaw_it_is_given(ros, tables):
    from reach_ros.client import ReachClient

    table = tables["reach_avoid_max"]

    with ReachClient(problem="reach_avoid_max", node_name=NODE) as reach:
        plan = reach.plan(1.5, 1.5, yaw=-1.4)
        v = table.values_at(H)
        assert v[7, 3, 2] != v[0, 3, 2]
        assert reach.probability(2.5, 3.5, yaw=3.0) == pytest.approx(v[7, 3, 2], abs=1e-6)
        assert reach.probability(2.5, 3.5, yaw=-3.0) == pytest.approx(v[0, 3, 2], abs=1e-6)
        for yaw in (1e20, -1e308, 3.0 + 2e6 * math.pi):
            k = true_bin(yaw, BINS)
            assert reach.probability(2.5, 3.5, yaw=yaw) == pytest.approx(v[k, 3, 2], abs=1e-6)
        with pytest.raises(ValueError, match="yaw"):
            reach.probability(2.5, 3.5)
    served = _poses(_plan(ros, 1.5, 1.5, yaw_quaternion(-1.4)))
    assert np.allclose(plan.points, served[:, :2]) and np.allclose(plan.yaws, served[:, 2])
    assert plan.yaws[0] == pytest.approx(-1.4)


def test_bad_start_orientations_are_refused_and_the_node_keeps_serving(ros, node):
    proc = node[0]
    for q, words in ((Quaternion(x=0.0, y=0.0, z=0.0, w=2.0), "not a unit quaternion"),
                     (Quaternion(x=math.nan, y=0.0, z=0.0, w=1.0), "is not finite"),
                     (Quaternion(x=math.sin(0.3), y=0.0, z=0.0, w=math.cos(0.3)), "tilted")):
        path = _plan(ros, 1.5, 1.5, q)
        assert path.poses == [] and path.header.frame_id == "map"
        proc.wait_for_log(f"get_plan: start orientation .* {words}")
    assert len(_plan(ros, 1.5, 1.5, yaw_quaternion(0.0)).poses) > 1


def _grid(msg: OccupancyGrid) -> np.ndarray:
    return np.asarray(msg.data, np.int8).reshape(msg.info.height, msg.info.width)


def _query(ros, problem: str, url: str) -> LoadMap.Response:
    return ros.call(LoadMap, f"{NODE}/{problem}/query_map", LoadMap.Request(map_url=url))


@pytest.mark.parametrize("problem", PROBLEMS)
def test_query_map_with_yaw_is_the_slice_of_its_yaw_bin(ros, tables, problem):
    table = tables[problem]
    for yaw, k in ((0.0, 4), (3.0, 7), (-3.0, 0), (2 * math.pi + 0.1, 4), (math.pi, 0)):
        for h in (H, 5):
            values = table.values_at(h)[k]
            res = _query(ros, problem, f"safe_set?p=0.7&horizon={h}&yaw={yaw!r}")
            assert res.result == OK
            assert (res.map.info.width, res.map.info.height) == (8, 6)
            assert np.array_equal(_grid(res.map), safe_set_mask(values, 0.7))
            res = _query(ros, problem, f"risk?horizon={h}&yaw={yaw!r}")
            assert np.array_equal(_grid(res.map), risk_percent(values))
    assert not np.array_equal(table.values_at(H)[0], table.values_at(H)[4])
    for url in ("risk?yaw=nan", "risk?yaw=1&heading=worst", "risk?heading=left"):
        assert _query(ros, problem, url).result == BAD


def test_query_map_and_get_plan_wrap_a_huge_finite_yaw_to_its_exact_heading(ros, node, tables):
    """``yaw=1e308`` is the slice of its true heading's bin (not an OverflowError and 255);
    a start pose facing a huge yaw plans like the same heading written small."""
    table = tables["reach_avoid_max"]
    for yaw in (1e308, -1e308, 1.7976931348623157e308, 1e20, -7e15):
        k = true_bin(yaw, BINS)
        res = _query(ros, "reach_avoid_max", f"risk?horizon=5&yaw={yaw!r}")
        assert res.result == OK, yaw
        assert np.array_equal(_grid(res.map), risk_percent(table.values_at(5)[k]))
        small = float(true_heading(yaw))
        assert np.allclose(_poses(_plan(ros, 1.5, 1.5, yaw_quaternion(yaw)))[:, :2],
                           _poses(_plan(ros, 1.5, 1.5, yaw_quaternion(small)))[:, :2])
    assert "OverflowError" not in node[0].log()


@pytest.mark.parametrize("problem", PROBLEMS)
def test_heading_maps_are_the_best_and_the_worst_heading(ros, tables, problem):
    """best = the problem's own optimum over yaw (max for _max, min for _min), worst the
    other; the plain risk_map and safe_set are not published for a heading table."""
    table = tables[problem]
    v = table.values_at(H)
    best, worst = (v.max(0), v.min(0)) if problem.endswith("_max") else (v.min(0), v.max(0))
    assert not np.array_equal(best, worst)
    base = f"{NODE}/{problem}"
    for name, values in (("best", best), ("worst", worst)):
        risk = ros.wait_for_message(OccupancyGrid, f"{base}/risk_map_{name}_heading")
        safe = ros.wait_for_message(OccupancyGrid, f"{base}/safe_set_{name}_heading")
        assert np.array_equal(_grid(risk), risk_percent(values))
        assert np.array_equal(_grid(safe), safe_set_mask(values, P))
        res = _query(ros, problem, f"safe_set?heading={name}")
        assert np.array_equal(_grid(res.map), safe_set_mask(values, P))
    # without yaw or heading: the best heading, as the get_* services
    assert np.array_equal(_grid(_query(ros, problem, "risk").map), risk_percent(best))
    got = ros.call(GetMap, f"{base}/get_safe_set", GetMap.Request()).map
    assert np.array_equal(_grid(got), safe_set_mask(best, P))
    assert ros.node.get_publishers_info_by_topic(f"{base}/risk_map") == []
    assert ros.node.get_publishers_info_by_topic(f"{base}/safe_set") == []


def test_values_carry_the_yaw_dimension(ros, tables):
    table = tables["reach_avoid_max"]
    msg = ros.wait_for_message(Float32MultiArray, f"{NODE}/reach_avoid_max/values")
    dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
    assert dims == [(f"horizon={H}", 1, BINS * 48), ("yaw", BINS, BINS * 48), ("y", 6, 48),
                    ("x", 8, 8)]
    values, horizon = values_from_msg(msg)
    assert horizon == H
    assert np.array_equal(values, table.values_at(H).astype(np.float32))


def _arrows(msg: MarkerArray) -> dict[int, tuple[float, float, float]]:
    """Marker id -> (yaw, length, green) of every arrow."""
    return {m.id: (quaternion_yaw(m.pose.orientation), m.scale.x, m.color.g)
            for m in msg.markers if m.action == m.ADD}


def _expected_arrows(model, table, k: int) -> dict[int, tuple[float, float, float]]:
    """Per cell of bin k: the arc's chord from the bin's centre heading, one step of dt."""
    centre = -math.pi + (k + 0.5) * 2 * math.pi / BINS
    dt = model.config["system.dt"]
    out = {}
    policy, shade = table.policy_at(H)[k], table.values_at(H)[k]
    for i, j in zip(*np.nonzero(policy >= 0)):
        v, w = model.system.actions[policy[i, j]]
        length = abs(v * dt * np.sinc(w * dt / (2 * math.pi)))
        yaw = centre + (w * dt / 2 if length > 1e-9 else w * dt)
        out[int(i * 8 + j)] = (yaw, max(length, 0.2), float(np.clip(shade[i, j], 0, 1)))
    return out


def _arrows_match(got: dict, expected: dict) -> bool:
    return got.keys() == expected.keys() and all(
        abs(math.remainder(got[k][0] - expected[k][0], 2 * math.pi)) < 1e-6
        and abs(got[k][1] - expected[k][1]) < 1e-6 and abs(got[k][2] - expected[k][2]) < 1e-6
        for k in got)


def _set(ros, name: str, value) -> object:
    req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    return ros.call(SetParameters, f"{NODE}/set_parameters", req).results[0]


def test_policy_markers_show_the_arcs_of_the_marker_yaw_bin(ros, model, tables):
    table = tables["reach_avoid_max"]
    topic = f"{NODE}/reach_avoid_max/policy_markers"
    at_zero = _expected_arrows(model, table, 4)  # marker_yaw 0.0: bin [0, pi / 4)
    at_two = _expected_arrows(model, table, 6)  # 2.0 rad: bin [pi / 2, 3 pi / 4)
    assert at_zero and at_zero != at_two
    ros.wait_for_message(MarkerArray, topic, lambda m: _arrows_match(_arrows(m), at_zero))
    try:
        assert _set(ros, "marker_yaw", 2.0).successful
        ros.wait_for_message(MarkerArray, topic, lambda m: _arrows_match(_arrows(m), at_two))
        assert not _set(ros, "marker_yaw", 7.0).successful  # outside [-2 pi, 2 pi]
    finally:
        assert _set(ros, "marker_yaw", 0.0).successful
    ros.wait_for_message(MarkerArray, topic, lambda m: _arrows_match(_arrows(m), at_zero))


def test_node_serves_the_shipped_unicycle_config(tmp_path):
    """config/unicycle_room.yaml starts (coarsened on the command line so that it computes in
    seconds) and serves plans and heading maps (its certified bounds:
    test_node_unicycle_bounds.py)."""
    cfg = REPO / "config" / "unicycle_room.yaml"
    shipped = f"{NAMESPACE}/reach_shipped"
    quick = ["-r", "__node:=reach_shipped", "-p", "grid.resolution:=5.0",
             "-p", "grid.yaw_bins:=8", "-p", "horizon:=4", "-p", "default_horizon:=4",
             "-p", "kernel.samples:=50",
             "-p", "robot.radius:=0.0", "-p", f"cache_dir:={tmp_path / 'cache'}"]
    proc = NodeProcess(cfg, tmp_path / "node.log", *quick)
    try:
        wait_ready(proc)
        client = RosClient("reach_test_shipped")
        try:
            msg = client.wait_for_message(
                OccupancyGrid, f"{shipped}/reach_avoid_max/safe_set_worst_heading")
            assert (msg.info.width, msg.info.height) == (10, 10)
            assert len(_plan(client, 37.5, 7.5, yaw_quaternion(1.0), shipped).poses) >= 1
        finally:
            client.close()
    finally:
        assert proc.stop() == 0, proc.log()
