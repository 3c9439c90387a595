"""The node's pieces without a ROS graph: queries, layers, plans, conversions, params, worker."""

from __future__ import annotations

import math
import threading
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import LoadMap
from rclpy.serialization import deserialize_message, serialize_message
from ros_helpers import occupancy_grid_msg

from reach_ros.cache import TableCache
from reach_ros.config import PARAMETERS, ConfigError, validate
from reach_ros.core.grid import Grid
from reach_ros.frames import heading_to_yaw
from reach_ros.model import build_model, solve
from reach_ros.ros import convert, layers, params
from reach_ros.ros.plan import PlanError, Planner
from reach_ros.ros.queries import MapQuery, QueryError, parse_map_url
from reach_ros.ros.server import QUERY_CODES
from reach_ros.ros.worker import Worker

CFG = {
    "problems": ["reach_avoid_max", "invariance_max"],
    "horizon": 12,
    "default_horizon": 12,
    "grid.size": [12.0, 12.0],
    "system.num_actions": 8,
    "system.step_length": 2.0,
    "system.heading_noise_std": 0.3,
    "target.boxes": [0.0, 9.0, 3.0, 12.0],
    "obstacles.boxes": [6.0, 0.0, 7.0, 8.0],
}


@pytest.fixture(scope="module")
def model():
    return build_model(validate(CFG))


@pytest.fixture(scope="module")
def table(model):
    return solve(model, "reach_avoid_max")


# -- queries ----------------------------------------------------------------------------------
@pytest.mark.parametrize("url, expected", [
    ("safe_set?p=0.99&horizon=20", MapQuery("safe_set", 20, 0.99)),
    ("safe_set", MapQuery("safe_set", 7, 0.5)),
    (" risk?horizon=40 ", MapQuery("risk", 40, 0.5)),
    ("risk_map", MapQuery("risk", 7, 0.5)),
    ("safe_set?horizon=0&p=1", MapQuery("safe_set", 0, 1.0)),
])
def test_map_url_grammar(url, expected):
    assert parse_map_url(url, default_horizon=7, default_p=0.5, max_horizon=50) == expected


@pytest.mark.parametrize("url, kind", [
    ("", "unknown_layer"),
    ("values", "unknown_layer"),
    ("safe_set?p=1.5", "bad_argument"),
    ("safe_set?p=-0.1", "bad_argument"),
    ("safe_set?p=nan", "bad_argument"),
    ("safe_set?p=inf", "bad_argument"),
    ("safe_set?p=abc", "bad_argument"),
    ("risk?horizon=51", "bad_argument"),
    ("risk?horizon=-1", "bad_argument"),
    ("risk?horizon=2.5", "bad_argument"),
    ("risk?p=0.5", "bad_argument"),
    ("risk?horizon=1&horizon=2", "bad_argument"),
    ("risk?horizon", "bad_argument"),
    ("safe_set?q=1", "bad_argument"),
])
def test_bad_map_urls_name_their_reason(url, kind):
    with pytest.raises(QueryError) as err:
        parse_map_url(url, default_horizon=7, default_p=0.5, max_horizon=50)
    assert err.value.kind == kind and err.value.reason


def test_query_error_kinds_map_to_load_map_codes():
    assert QUERY_CODES == {"unknown_layer": LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST,
                           "bad_argument": LoadMap.Response.RESULT_INVALID_MAP_METADATA}


# -- layers -----------------------------------------------------------------------------------
def test_risk_rounds_up_and_never_looks_safer():
    v = np.array([[1.0, 1.0 - 1e-15, 0.99, 0.985, 0.5, 0.0, 0.001, 0.9999]])
    risk = layers.risk_percent(v)
    assert risk.dtype == np.int8
    assert risk.tolist() == [[0, 0, 1, 2, 50, 100, 100, 1]]
    rng = np.random.default_rng(1)
    many = rng.random(10000)
    r = layers.risk_percent(many).astype(float)
    assert np.all(r >= 100 * (1 - many) - layers.RISK_TOL)
    assert np.all(r < 100 * (1 - many) + 1)


def test_safe_set_mask_is_the_level_set(table):
    v = table.values_at(12)
    for p in (0.0, 0.5, 0.9, 1.0):
        mask = layers.safe_set_mask(v, p)
        assert set(np.unique(mask)) <= {0, 100}
        assert np.array_equal(mask == 0, table.level_set(p, 12))


# -- plans ------------------------------------------------------------------------------------
def test_plan_follows_the_time_varying_policy(model, table):
    planner = Planner(table, model.system, yaw_actions=True)
    grid = table.grid
    starts = grid.centres()[table.safe_mask.ravel()] + 0.21
    checked = 0
    for x, y in starts:
        points = planner.plan(float(x), float(y), 12)
        a0 = int(table.action_index_at(np.array([[x, y]]), 12)[0])
        if a0 < 0:
            assert len(points) == 1 and points[0][2] is None
            continue
        checked += 1
        # pose 0: the table's optimal action, as yaw, equal to the converted paper heading
        assert points[0][2] == table.actions[a0, 0]
        assert math.isclose(points[0][2], float(heading_to_yaw(model.system.actions[a0, 0])))
        # every later step is the noise-free dynamics under mu_{N-h}
        for i in range(len(points) - 1):
            (x0, y0, yaw), (x1, y1, _) = points[i], points[i + 1]
            a = int(table.action_index_at(np.array([[x0, y0]]), 12 - i)[0])
            nxt = model.system.next_state(np.array([[x0, y0]]), model.system.actions[a], [0.0])
            assert np.allclose(nxt[0], [x1, y1]) and yaw == table.actions[a, 0]
        last = points[-1]
        idx = int(grid.cell_index(np.array(last[:2]))[0])
        stopped = (len(points) == 13 or idx < 0 or table.target_mask.ravel()[idx]
                   or not table.safe_mask.ravel()[idx]
                   or table.action_index_at(np.array([last[:2]]), 13 - len(points))[0] < 0)
        assert stopped
    assert checked > 20


def test_plan_rejects_unusable_starts(model, table):
    planner = Planner(table, model.system, yaw_actions=True)
    for x, y, words in [(math.nan, 1.0, "not finite"), (1.0, math.inf, "not finite"),
                        (-0.5, 1.0, "off the grid"), (5.0, 12.0, "off the grid"),
                        (6.5, 3.5, "inside a wall")]:
        with pytest.raises(PlanError, match=words):
            planner.plan(x, y, 5)
    for h in (-1, 13):
        with pytest.raises(PlanError, match="horizon"):
            planner.plan(1.5, 1.5, h)
    assert planner.plan(1.5, 1.5, 0) == [(1.5, 1.5, None)]


@pytest.mark.slow
def test_plan_of_a_system_without_headings_follows_its_dynamics():
    cfg = validate({"problems": ["invariance_max"], "horizon": 6, "default_horizon": 6,
                    "system.type": "double_integrator", "grid.origin": [-2.0, -2.0],
                    "grid.size": [4.0, 4.0], "grid.resolution": 0.25,
                    "safe_set.boxes": [-1.5, -1.5, 1.5, 1.5]})
    model = build_model(cfg)
    table = solve(model, "invariance_max")
    assert table.metadata["action_units"] == "input"
    planner = Planner(table, model.system, yaw_actions=False)
    points = planner.plan(1.1, 0.6, 6)
    assert len(points) >= 2 and all(p[2] is None for p in points)
    a = int(table.action_index_at(np.array([[1.1, 0.6]]), 6)[0])
    nxt = model.system.next_state(np.array([[1.1, 0.6]]), model.system.actions[a : a + 1],
                                  np.zeros((1, 2)))
    assert np.allclose(points[1][:2], nxt[0])


# -- conversions ------------------------------------------------------------------------------
def test_yaw_quaternion_round_trip():
    for yaw in np.linspace(-math.pi + 1e-9, math.pi, 37):
        assert math.isclose(convert.quaternion_yaw(convert.yaw_quaternion(yaw)), yaw,
                            abs_tol=1e-12)


def test_occupancy_grid_layout_and_round_trip(table):
    grid = table.grid
    data = layers.risk_percent(table.values_at(5))
    msg = convert.occupancy_grid(data, grid, "map", convert.time_msg(3.5))
    back = deserialize_message(serialize_message(msg), OccupancyGrid)
    assert (back.info.width, back.info.height) == grid.counts
    assert back.info.resolution == pytest.approx(grid.resolution[0])
    assert (back.info.origin.position.x, back.info.origin.position.y) == grid.origin
    assert back.header.stamp.sec == 3 and back.header.stamp.nanosec == 500_000_000
    i, j = 7, 2  # data[i * width + j] is cell (row i, column j)
    assert back.data[i * grid.counts[0] + j] == data[i, j]
    assert convert.grid_from_info(back.info) == grid
    occ = convert.occupancy_from_msg(back, "map")
    assert np.array_equal(occ.data, data) and occ.grid == grid


def test_values_message_layout(table):
    v = table.values_at(4)
    msg = convert.values_msg(v, 4)
    dims = msg.layout.dim
    assert [d.label for d in dims] == ["horizon=4", "y", "x"]
    assert [d.size for d in dims] == [1, v.shape[0], v.shape[1]]
    assert [d.stride for d in dims] == [v.size, v.size, v.shape[1]]
    back, h = convert.values_from_msg(msg)
    assert h == 4 and np.array_equal(back, v.astype(np.float32))


def test_path_message_stamps_and_orientations():
    points = [(1.0, 2.0, 0.5), (3.0, 4.0, -2.0), (5.0, 6.0, None)]
    msg = convert.path_msg(points, "map", start_ns=10_700_000_000, step_ns=250_000_000)
    back = deserialize_message(serialize_message(msg), type(msg))
    assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in back.poses] == \
        [10_700_000_000, 10_950_000_000, 11_200_000_000]
    assert [convert.quaternion_yaw(p.pose.orientation) for p in back.poses[:2]] == \
        pytest.approx([0.5, -2.0])
    assert back.poses[2].pose.orientation.w == 1.0
    assert all(p.header.frame_id == "map" for p in back.poses)


def test_policy_markers_are_arrows_along_the_policy(table):
    policy = table.policy_at(12)
    msg = convert.policy_markers(policy, table.actions[:, 0], table.values_at(12), table.grid,
                                 "map", convert.time_msg(1.0), "reach_avoid_max")
    first, arrows = msg.markers[0], msg.markers[1:]
    assert first.action == first.DELETEALL
    assert len(arrows) == int((policy >= 0).sum())
    for m in arrows[::7]:
        x, y = m.pose.position.x, m.pose.position.y
        a = int(table.action_index_at(np.array([[x, y]]), 12)[0])
        assert m.type == m.ARROW and m.header.frame_id == "map"
        assert convert.quaternion_yaw(m.pose.orientation) == pytest.approx(table.actions[a, 0])
    none = convert.policy_markers(None, table.actions[:, 0], table.values_at(0), table.grid,
                                  "map", convert.time_msg(1.0), "x")
    assert len(none.markers) == 1



_grid_msg = partial(occupancy_grid_msg, frame="")  # empty frame: the node's own


@pytest.mark.parametrize("msg, words", [
    (_grid_msg(3, 2, [0] * 5), "differs from the data length"),
    (_grid_msg(0, 0, []), "empty"),
    (_grid_msg(2, 2, [0] * 4, resolution=0.0), "resolution"),
    (_grid_msg(2, 2, [0] * 4, resolution=-1.0), "resolution"),
    (_grid_msg(2, 2, [0] * 4, resolution=math.nan), "resolution"),
    (_grid_msg(2, 2, [-1] * 4), "unknown"),
    (_grid_msg(2, 2, [0] * 4, frame="odom"), "frame_id"),
    (_grid_msg(2, 2, [0, 0, 0, 101]), "outside"),
])
def test_bad_occupancy_messages_say_why(msg, words):
    with pytest.raises(convert.InputError, match=words):
        convert.occupancy_from_msg(msg, "map")


def test_rotated_map_is_refused():
    msg = _grid_msg(2, 2, [0] * 4)
    msg.info.origin.orientation.z, msg.info.origin.orientation.w = math.sin(0.2), math.cos(0.2)
    with pytest.raises(convert.InputError, match="rotated"):
        convert.occupancy_from_msg(msg, "map")


# -- parameters -------------------------------------------------------------------------------
def test_descriptors_carry_the_schema():
    for spec in PARAMETERS:
        d = params.descriptor(spec, max_horizon=40)
        assert d.description == spec.description and d.read_only == spec.read_only
        assert d.type == params.ROS_TYPES[spec.kind].value and not d.dynamic_typing
        assert params.expected_text(spec, 40) in d.additional_constraints
        if spec.kind == "int" and spec.minimum is not None:
            assert d.integer_range[0].from_value == spec.minimum
        if spec.kind == "double" and spec.maximum is not None:
            assert d.floating_point_range[0].to_value == spec.maximum
    dh = next(s for s in PARAMETERS if s.name == "default_horizon")
    assert params.descriptor(dh, max_horizon=40).integer_range[0].to_value == 40
    threshold = next(s for s in PARAMETERS if s.name == "threshold")
    assert not threshold.read_only and not params.descriptor(threshold).read_only


def test_every_parameter_is_documented():
    text = (Path(__file__).resolve().parents[1] / "docs" / "node.md").read_text()
    missing = [s.name for s in PARAMETERS if f"`{s.name}`" not in text]
    assert missing == []


def test_ros_argument_parsing(tmp_path):
    argv = ["reach_node", "--foo", "--ros-args", "-r", "__node:=robot_reach", "--params-file",
            "a.yaml", "-p", "x:=1", "--", "--params-file", "ignored.yaml", "--ros-args",
            "--params-file", "b.yaml"]
    assert params.params_files(argv) == [type(tmp_path)("a.yaml"), type(tmp_path)("b.yaml")]
    assert params.node_name(argv) == "robot_reach"
    assert params.node_name(["x", "--ros-args", "-r", "reach_node:__node:=other"]) == "other"
    assert params.node_name(["x"]) == "reach_node"


def test_params_file_check_names_the_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("reach_node:\n  ros__parameters:\n    grid:\n      resolutoin: 1.0\n")
    with pytest.raises(ConfigError, match="grid.resolutoin"):
        params.check_params_files(["reach_node", "--ros-args", "--params-file", str(bad)])
    good = tmp_path / "good.yaml"
    good.write_text("reach_node:\n  ros__parameters:\n    map:\n      yaml_file: m.yaml\n")
    files = params.check_params_files(["n", "--ros-args", "--params-file", str(good)])
    assert files.source == str(good) and files.base_dir == tmp_path.resolve()
    assert files.names == {"map.yaml_file"}


# -- worker -----------------------------------------------------------------------------------
def test_worker_newest_request_wins_and_uses_the_cache(tmp_path):
    ready, errors, log = [], [], []
    done = threading.Event()

    def on_ready(snapshot):
        ready.append(snapshot)
        done.set()

    worker = Worker(TableCache(tmp_path, log=log.append), on_ready,
                    lambda job, msg: errors.append(msg), log.append)
    try:
        cfg = validate(CFG)
        big = validate({**CFG, "horizon": 400, "default_horizon": 10})
        worker.request(big, None, "slow")
        gen = worker.request(cfg, None, "fast")
        assert done.wait(60)
        worker.stop()
        assert [s.generation for s in ready] == [gen] and not errors
        assert ready[0].sources == {"reach_avoid_max": "computed", "invariance_max": "computed"}
        files = sorted(p.name for p in tmp_path.iterdir())
        assert len(files) == 2 and all(not f.startswith(".") for f in files)
        # a second worker on the same cache serves both tables from it
        done.clear()
        worker = Worker(TableCache(tmp_path, log=log.append), on_ready,
                        lambda job, msg: errors.append(msg), log.append)
        worker.request(cfg, None, "again")
        assert done.wait(60)
        assert ready[-1].sources == {"reach_avoid_max": "cache", "invariance_max": "cache"}
        assert np.array_equal(ready[-1].tables["reach_avoid_max"].values,
                              ready[0].tables["reach_avoid_max"].values)
    finally:
        worker.stop()


def test_worker_reports_errors_and_keeps_running(tmp_path):
    ready, errors = [], []
    done = threading.Event()
    worker = Worker(None, lambda s: (ready.append(s), done.set()),
                    lambda job, msg: (errors.append((job.reason, msg)), done.set()), print)
    try:
        walls = validate({**CFG, "obstacles.boxes": [0.0, 0.0, 12.0, 12.0]})
        worker.request(walls, None, "all walls")
        assert done.wait(30)
        assert errors and errors[0][0] == "all walls" and "safe" in errors[0][1]
        done.clear()
        worker.request(validate(CFG), None, "fine")
        assert done.wait(30) and ready and ready[0].reason == "fine"
    finally:
        assert worker.stop()


def test_grid_helper_matches_the_grid_type():
    assert convert.grid_from_info(convert.map_info(Grid((1.0, 2.0), (0.5, 0.5), (4, 3)),
                                                   convert.time_msg(0))) == \
        Grid((1.0, 2.0), (0.5, 0.5), (4, 3))
