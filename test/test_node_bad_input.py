"""Bad input: each gets a defined answer and a logged reason, and the node keeps serving;
a bad parameters file fails start-up with a message naming the field."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from nav_msgs.srv import GetPlan, LoadMap, SetMap
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from ros_helpers import (
    NODE,
    REPO,
    occupancy_grid_msg,
    small_params,
    start_node,
    wait_ready,
    write_params,
)

pytestmark = pytest.mark.ros
PLAN = f"{NODE}/reach_avoid_max/get_plan"
QUERY = f"{NODE}/reach_avoid_max/query_map"


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad_input")
    proc = start_node(tmp)
    wait_ready(proc)
    yield proc
    assert proc.stop() == 0, proc.log()


def _serving(ros) -> bool:
    """A good request still gets a good answer."""
    req = GetPlan.Request()
    req.start.pose.position.x, req.start.pose.position.y = 5.5, 13.5
    return len(ros.call(GetPlan, PLAN, req).plan.poses) >= 2


def _plan(ros, x: float, y: float, frame: str = "", start_s: int = 0, goal_s: int = 0):
    req = GetPlan.Request()
    req.start.header.frame_id = frame
    req.start.pose.position.x, req.start.pose.position.y = x, y
    req.start.header.stamp.sec, req.goal.header.stamp.sec = start_s, goal_s
    return ros.call(GetPlan, PLAN, req).plan


@pytest.mark.parametrize("x, y, frame, start_s, goal_s, logged", [
    (math.nan, 5.0, "", 0, 0, "not finite"),
    (5.0, math.inf, "", 0, 0, "not finite"),
    (-math.inf, 5.0, "", 0, 0, "not finite"),
    (25.0, 5.0, "", 0, 0, "off the grid"),
    (5.0, -0.1, "", 0, 0, "off the grid"),
    (8.5, 5.5, "", 0, 0, "inside a wall"),
    (5.5, 13.5, "odom", 0, 0, "frame_id 'odom' is not the node's frame 'map'"),
    (5.5, 13.5, "", 10, 31, "horizon 21"),  # deadline 21 steps away: above N = 20
    (5.5, 13.5, "", 10, 9, "horizon -1"),  # deadline before the start
])
def test_get_plan_refuses_with_an_empty_plan(node, ros, x, y, frame, start_s, goal_s, logged):
    seen = node.count(f"get_plan: .*{logged}")
    plan = _plan(ros, x, y, frame, start_s, goal_s)
    assert plan.poses == [] and plan.header.frame_id == "map"
    node.wait_for_log(f"get_plan: .*{logged}", count=seen + 1)
    assert _serving(ros)


@pytest.mark.parametrize("url, code, logged", [
    ("values?horizon=3", LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST, "unknown layer 'values'"),
    ("", LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST, "unknown layer ''"),
    ("safe_set?p=1.01", LoadMap.Response.RESULT_INVALID_MAP_METADATA, "p must be in"),
    ("safe_set?p=-1", LoadMap.Response.RESULT_INVALID_MAP_METADATA, "p must be in"),
    ("safe_set?p=nan", LoadMap.Response.RESULT_INVALID_MAP_METADATA, "p must be in"),
    ("risk?horizon=21", LoadMap.Response.RESULT_INVALID_MAP_METADATA, r"must be in \[0, 20\]"),
    ("risk?horizon=-3", LoadMap.Response.RESULT_INVALID_MAP_METADATA, "horizon must be in"),
    ("risk?horizon=x", LoadMap.Response.RESULT_INVALID_MAP_METADATA, "must be an integer"),
])
def test_query_map_answers_bad_queries_with_load_map_codes(node, ros, url, code, logged):
    seen = node.count(f"query_map: map_url .*{logged}")
    res = ros.call(LoadMap, QUERY, LoadMap.Request(map_url=url))
    assert res.result == code and res.map.info.width == 0 and len(res.map.data) == 0
    node.wait_for_log(f"query_map: map_url .*{logged}", count=seen + 1)
    assert _serving(ros)


def test_unknown_problem_is_answered_by_the_node_wide_query(node, ros):
    res = ros.call(LoadMap, f"{NODE}/query_map", LoadMap.Request(map_url="reach_min/risk"))
    assert res.result == LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
    res = ros.call(LoadMap, f"{NODE}/query_map", LoadMap.Request(map_url="risk"))
    assert res.result == LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
    node.wait_for_log("unknown problem 'reach_min'")
    res = ros.call(LoadMap, f"{NODE}/query_map",
                   LoadMap.Request(map_url="invariance_max/nope"))
    assert res.result == LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
    assert _serving(ros)



def _moved(msg, x: float, y: float):
    """``msg`` with its origin at (x, y)."""
    msg.info.origin.position.x, msg.info.origin.position.y = x, y
    return msg


@pytest.mark.parametrize("msg, logged", [
    (occupancy_grid_msg(20, 20, [0] * 399), "differs from the data length 399"),
    (occupancy_grid_msg(20, 20, [0] * 400, resolution=0.0), "resolution must be positive"),
    (occupancy_grid_msg(20, 20, [0] * 400, resolution=-0.5), "resolution must be positive"),
    (occupancy_grid_msg(20, 20, [-1] * 400), "entirely unknown"),
    (occupancy_grid_msg(20, 20, [0] * 400, frame="odom"), "frame_id 'odom'"),
    (occupancy_grid_msg(20, 20, [100] * 400), "no free cell"),
    (_moved(occupancy_grid_msg(20, 20, [0] * 400), 100.0, 100.0),
     r"no free cell .*the map \(x 100\.\.120, y 100\.\.120\) and the grid \(x 0\.\.20, "
     r"y 0\.\.20\) do not overlap"),
])
def test_set_map_refuses_bad_maps(node, ros, msg, logged):
    seen = node.count(f"set_map: refused: .*{logged}")
    res = ros.call(SetMap, f"{NODE}/set_map", SetMap.Request(map=msg))
    assert res.success is False
    node.wait_for_log(f"set_map: refused: .*{logged}", count=seen + 1)
    assert _serving(ros)
    assert "generation 2" not in node.log()  # nothing was recomputed


@pytest.mark.parametrize("name, value", [
    ("threshold", 1.5),
    ("threshold", -0.1),
    ("threshold", math.nan),
    ("default_horizon", 21),
    ("default_horizon", -1),
    ("threshold", "high"),
    ("plan.step_period", 0.0),
])
def test_invalid_parameter_values_are_rejected_with_a_reason(ros, name, value):
    msg = Parameter(name, value=value).to_parameter_msg()
    res = ros.call(SetParameters, f"{NODE}/set_parameters", SetParameters.Request(
        parameters=[msg]))
    assert res.results[0].successful is False
    reason = res.results[0].reason
    assert name in reason or "range" in reason or "Wrong parameter type" in reason
    assert _serving(ros)


def test_read_only_parameters_cannot_change(ros):
    msg: ParameterMsg = Parameter("horizon", value=5).to_parameter_msg()
    res = ros.call(SetParameters, f"{NODE}/set_parameters",
                   SetParameters.Request(parameters=[msg]))
    assert res.results[0].successful is False and "read-only" in res.results[0].reason


def _start(tmp_path, params: dict, name: str = "bad") -> subprocess.CompletedProcess:
    path = write_params(tmp_path / f"{name}.yaml", params)
    return subprocess.run([sys.executable, "-m", "reach_ros.ros.node", "--ros-args",
                           "--params-file", str(path)], capture_output=True, text=True,
                          cwd=REPO, timeout=60)


@pytest.mark.parametrize("change, field", [
    ({"grid": {"resolutoin": 1.0}}, "grid.resolutoin"),  # misspelt: rclpy would ignore it
    ({"horizon": "long"}, "horizon"),
    ({"horizon": 2.5}, "horizon"),
    ({"threshold": [0.5]}, "threshold"),
    ({"problems": ["reach_sometimes"]}, "problems"),
    ({"default_horizon": 30}, "default_horizon"),
    ({"target": {"boxes": [0, 1, 2]}}, "target.boxes"),
    ({"obstacles": {"boxes": [5, 5, 1, 1]}}, "obstacles.boxes"),
    ({"map": {"yaml_file": "missing_map.yaml"}}, "missing_map.yaml"),
    # certified (x, y, yaw) bounds whose memory estimate (about 280 GB) cannot fit: refused
    # before any work, naming the field
    ({"system": {"type": "unicycle"}, "grid": {"yaw_bins": 128},
      "bounds": {"mode": "lower", "subboxes": 16, "yaw_subboxes": 16}}, "parameter 'bounds.mode'"),
    # a system whose bounds cannot be certified
    ({"system": {"type": "point_robot"}, "bounds": {"mode": "lower"}}, "parameter 'bounds.mode'"),
])
def test_bad_parameters_file_fails_start_up_naming_the_field(tmp_path, change, field):
    params = small_params(tmp_path)
    for key, value in change.items():
        if isinstance(value, dict) and isinstance(params.get(key), dict):
            params[key] = {**params[key], **value}
        else:
            params[key] = value
    result = _start(tmp_path, params)
    assert result.returncode == 2, result.stdout + result.stderr
    assert field in result.stderr and "reach_node: error:" in result.stderr


def test_map_file_with_a_missing_field_names_it(tmp_path):
    (tmp_path / "m.pgm").write_bytes(b"P5\n2 2\n255\n" + bytes([254] * 4))
    (tmp_path / "m.yaml").write_text("image: m.pgm\norigin: [0, 0, 0]\n")
    result = _start(tmp_path, {**small_params(tmp_path), "map": {"yaml_file": "m.yaml"}})
    assert result.returncode == 2
    assert "'resolution' is missing" in result.stderr


def test_params_file_without_a_section_for_the_node(tmp_path):
    path = write_params(tmp_path / "other.yaml", small_params(tmp_path), node="other_node")
    result = subprocess.run([sys.executable, "-m", "reach_ros.ros.node", "--ros-args",
                             "--params-file", str(path)], capture_output=True, text=True,
                            cwd=REPO, timeout=60)
    assert result.returncode == 2 and "reach_node" in result.stderr
    # a section keyed for the root namespace does not apply to a namespaced node
    path = write_params(tmp_path / "root.yaml", small_params(tmp_path), node="reach_node")
    result = subprocess.run([sys.executable, "-m", "reach_ros.ros.node", "--ros-args", "-r",
                             "__ns:=/elsewhere", "--params-file", str(path)],
                            capture_output=True, text=True, cwd=REPO, timeout=60)
    assert result.returncode == 2 and "/**/reach_node" in result.stderr


@pytest.mark.parametrize("override, words", [
    ("threshold:=2.0", "parameter 'threshold': expected a number in [0, 1], got 2.0"),
    ("default_horizon:=21", "'default_horizon': expected an integer in [0, 20]"),
    ("horizon:=abc", "parameter 'horizon': expected an integer"),
])
def test_bad_command_line_override_fails_start_up(tmp_path, override, words):
    path = write_params(tmp_path / "ok.yaml", small_params(tmp_path))
    result = subprocess.run([sys.executable, "-m", "reach_ros.ros.node", "--ros-args",
                             "--params-file", str(path), "-p", override],
                            capture_output=True, text=True, cwd=REPO, timeout=60)
    assert result.returncode == 2 and words in result.stderr
