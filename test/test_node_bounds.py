"""reach_node serves the sound bounds (issue 9, item 3; docs/bounds.md, docs/node.md): the
certified layers of V_low, ``query_map``'s ``bound`` argument, ``get_plan`` under
``plan.policy: robust`` and the gap on /diagnostics; checked over DDS against the real node
(the paper room at 2 m cells, short horizon, coarse bounds) and one without bounds."""

from __future__ import annotations

import time

import numpy as np
import pytest
import yaml
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap, GetPlan, LoadMap
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from ros_helpers import (
    NODE,
    REPO,
    NodeProcess,
    diagnostic_values,
    serving_node,
    small_params,
    wait_ready,
    write_params,
)
from visualization_msgs.msg import MarkerArray

from reach_ros.cache import TableCache
from reach_ros.config import ConfigError, flatten, validate
from reach_ros.model import build_model, table_key
from reach_ros.ros.convert import quaternion_yaw
from reach_ros.ros.layers import bound_values, risk_percent, safe_set_mask
from reach_ros.ros.plan import Planner
from reach_ros.ros.queries import QueryError, parse_map_url

pytestmark = pytest.mark.ros
PROBLEMS = ("reach_avoid_max", "invariance_max")
H = 12  # default_horizon of the bounded configuration
P = 0.9
OK = LoadMap.Response.RESULT_SUCCESS
MISSING = LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
BAD = LoadMap.Response.RESULT_INVALID_MAP_METADATA


def bounded_params(tmp) -> dict:
    """The paper room (config/paper_room.yaml) at 2 m cells, horizon 15, bounds ``both``."""
    doc = yaml.safe_load((REPO / "config" / "paper_room.yaml").read_text())
    params = doc["/**"]["ros__parameters"]
    params.update(horizon=15, default_horizon=H, threshold=P, cache_dir=str(tmp / "cache"),
                  bounds={"mode": "both", "subboxes": 2, "intervals": 64})
    params["grid"]["resolution"] = 2.0
    params["system"]["num_actions"] = 8
    return params


# -- units ----------------------------------------------------------------------------------
def test_query_grammar_takes_a_bound():
    assert parse_map_url("risk", 5, 0.9, 10).bound == "nominal"
    q = parse_map_url("safe_set?p=0.5&bound=lower&horizon=3", 5, 0.9, 10)
    assert (q.layer, q.horizon, q.p, q.bound) == ("safe_set", 3, 0.5, "lower")
    assert parse_map_url("risk_map?bound=upper", 5, 0.9, 10).bound == "upper"
    for url in ("risk?bound=sideways", "safe_set?bound=", "risk?bound=lower&bound=upper"):
        with pytest.raises(QueryError) as err:
            parse_map_url(url, 5, 0.9, 10)
        assert err.value.kind == "bad_argument" and "bound" in err.value.reason


def test_robust_plan_policy_needs_bounds():
    with pytest.raises(ConfigError, match="plan.policy"):
        validate({"plan.policy": "robust"})
    assert validate({"plan.policy": "robust", "bounds.mode": "lower"})["plan.policy"] == "robust"
    with pytest.raises(ConfigError, match="plan.policy"):
        validate({"plan.policy": "optimistic"})


# -- the node with bounds -------------------------------------------------------------------
@pytest.fixture(scope="module")
def node(tmp_path_factory):
    yield from serving_node(tmp_path_factory, "bounds", bounded_params)


@pytest.fixture(scope="module")
def model(node):
    return build_model(validate(flatten(bounded_params(node[1]))))


@pytest.fixture(scope="module")
def tables(node, model):
    cache = TableCache(node[1] / "cache")
    out = {}
    for problem in PROBLEMS:
        table = cache.load(problem, table_key(model, problem))
        assert table is not None and table.values_lower is not None
        assert table.values_upper is not None and table.policy_robust is not None
        out[problem] = table
    return out


def _publishers(ros, topic: str, timeout: float = 15.0):
    """The topic's publishers once discovery has seen one (a loaded machine is slow)."""
    deadline = time.monotonic() + timeout
    infos = ros.node.get_publishers_info_by_topic(topic)
    while not infos and time.monotonic() < deadline:
        time.sleep(0.05)
        infos = ros.node.get_publishers_info_by_topic(topic)
    return infos


def _query(ros, problem: str, url: str):
    return ros.call(LoadMap, f"{NODE}/{problem}/query_map", LoadMap.Request(map_url=url))


def _grid(msg: OccupancyGrid, table) -> np.ndarray:
    return np.asarray(msg.data, np.int8).reshape(table.grid.counts[::-1])


@pytest.mark.parametrize("problem", PROBLEMS)
def test_certified_layers_are_published_latched_from_v_low(ros, tables, problem):
    table = tables[problem]
    low = table.values_lower[table.horizon - H]
    for name in ("certified_risk_map", "certified_safe_set"):
        infos = _publishers(ros, f"{NODE}/{problem}/{name}")
        assert len(infos) == 1
        assert infos[0].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert infos[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    risk = ros.wait_for_message(OccupancyGrid, f"{NODE}/{problem}/certified_risk_map")
    safe = ros.wait_for_message(OccupancyGrid, f"{NODE}/{problem}/certified_safe_set")
    assert np.array_equal(_grid(risk, table), risk_percent(low))
    assert np.array_equal(_grid(safe, table), safe_set_mask(low, P))
    nominal = ros.wait_for_message(OccupancyGrid, f"{NODE}/{problem}/risk_map")
    assert np.array_equal(_grid(nominal, table), risk_percent(table.values_at(H)))
    # certified: never less risk than the nominal map, Omega_low inside Omega
    assert (_grid(risk, table) >= _grid(nominal, table)).all()
    assert not ((_grid(safe, table) == 0) & (safe_set_mask(table.values_at(H), P) == 100)).any()


@pytest.mark.parametrize("problem", PROBLEMS)
def test_certified_get_map_services_answer_the_v_low_layers(ros, tables, problem):
    table = tables[problem]
    low = table.values_lower[table.horizon - H]
    risk = ros.call(GetMap, f"{NODE}/{problem}/get_certified_risk_map", GetMap.Request()).map
    safe = ros.call(GetMap, f"{NODE}/{problem}/get_certified_safe_set", GetMap.Request()).map
    assert np.array_equal(_grid(risk, table), risk_percent(low))
    assert np.array_equal(_grid(safe, table), safe_set_mask(low, P))
    nominal = ros.call(GetMap, f"{NODE}/{problem}/get_risk_map", GetMap.Request()).map
    assert np.array_equal(_grid(nominal, table), risk_percent(table.values_at(H)))


def _arrows(msg: MarkerArray) -> dict[int, tuple[float, float]]:
    """Marker id -> (yaw, green) of every arrow."""
    return {m.id: (quaternion_yaw(m.pose.orientation), m.color.g)
            for m in msg.markers if m.action == m.ADD}


def _expected_arrows(table, policy: np.ndarray, shade: np.ndarray) -> dict[int, tuple]:
    yaws = table.actions[:, 0]
    nx = table.grid.counts[0]
    return {int(i * nx + j): (float(np.arctan2(np.sin(yaws[policy[i, j]]),
                                               np.cos(yaws[policy[i, j]]))),
                              float(np.clip(shade[i, j], 0, 1)))
            for i, j in zip(*np.nonzero(policy >= 0))}


def _arrows_match(got: dict, expected: dict) -> bool:
    return got.keys() == expected.keys() and all(
        abs(np.angle(np.exp(1j * (got[k][0] - expected[k][0])))) < 1e-6
        and abs(got[k][1] - expected[k][1]) < 1e-6 for k in got)


def test_policy_markers_show_the_policy_that_plan_policy_selects(ros, tables):
    problem = "reach_avoid_max"
    table = tables[problem]
    stage = table.horizon - H
    robust = _expected_arrows(table, table.policy_robust[stage], table.values_lower[stage])
    nominal = _expected_arrows(table, table.policy_at(H), table.values_at(H))
    assert robust != nominal  # otherwise the test could not tell them apart
    topic = f"{NODE}/{problem}/policy_markers"
    try:
        assert _set(ros, "plan.policy", "robust").successful
        ros.wait_for_message(MarkerArray, topic, lambda m: _arrows_match(_arrows(m), robust))
    finally:
        assert _set(ros, "plan.policy", "nominal").successful
    ros.wait_for_message(MarkerArray, topic, lambda m: _arrows_match(_arrows(m), nominal))


@pytest.mark.parametrize("bound", ["lower", "nominal", "upper"])
@pytest.mark.parametrize("problem", PROBLEMS)
def test_query_map_serves_each_bound(ros, tables, problem, bound):
    table = tables[problem]
    for h, p in ((H, P), (4, 0.5), (15, 0.2)):
        values = bound_values(table, bound, h)
        res = _query(ros, problem, f"safe_set?p={p}&horizon={h}&bound={bound}")
        assert res.result == OK
        assert np.array_equal(_grid(res.map, table), safe_set_mask(values, p))
        res = _query(ros, problem, f"risk?horizon={h}&bound={bound}")
        assert res.result == OK
        assert np.array_equal(_grid(res.map, table), risk_percent(values))
    whole = ros.call(LoadMap, f"{NODE}/query_map",
                     LoadMap.Request(map_url=f"{problem}/risk_map?bound={bound}"))
    assert whole.result == OK
    assert np.array_equal(_grid(whole.map, table), risk_percent(bound_values(table, bound, H)))
    lo, up = table.values_lower, table.values_upper
    assert (lo <= table.values + 1e-12).all() and (table.values <= up + 1e-12).all()


def test_query_map_refuses_an_unknown_bound(node, ros):
    assert _query(ros, "reach_avoid_max", "risk?bound=sideways").result == BAD
    node[0].wait_for_log("bound must be one of nominal, lower, upper")


def _set(ros, name: str, value):
    msg = Parameter(name, value=value).to_parameter_msg()
    return ros.call(SetParameters, f"{NODE}/set_parameters",
                    SetParameters.Request(parameters=[msg])).results[0]


def _plan(ros, problem: str, x: float, y: float) -> list[tuple[float, float]]:
    req = GetPlan.Request()
    req.start.pose.position.x, req.start.pose.position.y = float(x), float(y)
    plan = ros.call(GetPlan, f"{NODE}/{problem}/get_plan", req).plan
    return [(p.pose.position.x, p.pose.position.y) for p in plan.poses]


def _same(got: list[tuple[float, float]], expected: list) -> bool:
    return len(got) == len(expected) and np.allclose(got, [(ex, ey) for ex, ey, _ in expected])


def _starts(table, n: int) -> np.ndarray:
    rng = np.random.default_rng(1)
    cells = table.grid.centres()[table.safe_mask.ravel()]
    picks = cells[rng.integers(len(cells), size=n)]
    return picks + rng.uniform(-0.9, 0.9, size=picks.shape)


@pytest.mark.parametrize("problem", PROBLEMS)
def test_get_plan_follows_the_policy_that_plan_policy_selects(ros, tables, model, problem):
    table = tables[problem]
    nominal = Planner(table, model.system, yaw_actions=True)
    robust = Planner(table, model.system, yaw_actions=True, robust=True)
    starts = _starts(table, 40)
    differ = 0
    try:
        for policy, planner in (("robust", robust), ("nominal", nominal)):
            assert _set(ros, "plan.policy", policy).successful
            for x, y in starts:
                got = _plan(ros, problem, x, y)
                assert _same(got, planner.plan(x, y, H)), (policy, x, y)
                if policy == "robust":
                    differ += not _same(got, nominal.plan(x, y, H))
    finally:
        _set(ros, "plan.policy", "nominal")
    if problem == "reach_avoid_max":
        assert differ > 0  # the robust policy is not the nominal one here


def test_diagnostics_report_the_gap(ros, tables):
    values = diagnostic_values(ros, NODE, "certified_share")
    for problem, table in tables.items():
        stage = table.horizon - H
        gap = (table.values_upper[stage] - table.values_lower[stage])[table.safe_mask]
        assert values[f"{problem}.bound_gap"] == "upper - lower"
        assert float(values[f"{problem}.bound_gap_mean"]) == pytest.approx(gap.mean(), rel=1e-3,
                                                                           abs=1e-6)
        assert float(values[f"{problem}.bound_gap_max"]) == pytest.approx(gap.max(), rel=1e-3,
                                                                          abs=1e-6)
        nominal = int((table.values[stage] >= P).sum())
        certified = int((table.values_lower[stage] >= P).sum())
        assert values[f"{problem}.safe_set_cells"] == str(nominal)
        assert values[f"{problem}.certified_safe_set_cells"] == str(certified)
        if nominal:
            assert float(values[f"{problem}.certified_share"]) == pytest.approx(
                certified / nominal, rel=1e-3)
    assert values["plan_policy"] in ("nominal", "robust")


# -- a node without bounds ------------------------------------------------------------------
@pytest.fixture(scope="module")
def plain(tmp_path_factory, node):
    """A second node (without bounds) under another name, after the bounded one is up."""
    tmp = tmp_path_factory.mktemp("plain")
    path = write_params(tmp / "plain.yaml", small_params(tmp), node="/**")
    proc = NodeProcess(path, tmp / "plain.log", "-r", "__node:=plain_node")
    wait_ready(proc)
    yield proc
    assert proc.stop() == 0, proc.log()


def test_a_node_without_bounds_refuses_them_and_keeps_serving(plain, ros):
    base = NODE.rsplit("/", 1)[0] + "/plain_node"
    service = f"{base}/reach_avoid_max/query_map"
    for bound in ("lower", "upper"):
        res = ros.call(LoadMap, service, LoadMap.Request(map_url=f"safe_set?bound={bound}"))
        assert res.result == MISSING
        plain.wait_for_log(f"no {bound} bound in this table")
    res = ros.call(LoadMap, service, LoadMap.Request(map_url="risk?bound=nominal"))
    assert res.result == OK
    empty = ros.call(GetMap, f"{base}/reach_avoid_max/get_certified_risk_map",
                     GetMap.Request()).map
    assert empty.info.width == 0 and len(empty.data) == 0
    plain.wait_for_log(r"has no certified bound \(bounds.mode is 'none'")
    topics = {n for n, _ in ros.node.get_topic_names_and_types()}
    assert f"{base}/reach_avoid_max/risk_map" in topics
    assert not any(n.startswith(base) and "certified" in n for n in topics)
    msg = Parameter("plan.policy", value="robust").to_parameter_msg()
    result = ros.call(SetParameters, f"{base}/set_parameters",
                      SetParameters.Request(parameters=[msg])).results[0]
    assert not result.successful and "plan.policy" in result.reason
