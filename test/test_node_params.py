"""Parameters as ROS users write them, over DDS against the real node: a launch-style shared
file (``/**:`` with ``use_sim_time``, other nodes' sections), a ``ros2 param dump`` fed back
with ``--params-file``, misspelt ``-p`` overrides, and typed descriptors whose ranges and texts
come from the schema."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rclpy.parameter import parameter_value_to_python
from ros_helpers import NODE, REPO, NodeProcess, small_params, wait_ready, write_params
from rosgraph_msgs.msg import Clock

from reach_ros.config import ConfigError, load_params_file
from reach_ros.ros import params as ros_params

pytestmark = pytest.mark.ros
SIM_SEC = 4242


def _shared_launch_file(path, params):
    """A file as simulation launches share it: a ``/**`` section for every node with
    ``use_sim_time`` (here also this node's parameters, as the shipped files put them) and
    another node's section."""
    doc = {
        "/**": {"ros__parameters": {"use_sim_time": True, **params}},
        "map_server": {"ros__parameters": {"yaml_filename": "elsewhere.yaml"}},
    }
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("params")
    params = small_params(tmp)  # grid.resolution: 1, an integer where a number is expected
    proc = NodeProcess(_shared_launch_file(tmp / "shared.yaml", params), tmp / "node.log")
    wait_ready(proc)
    yield proc
    assert proc.stop() == 0, proc.log()


def _get(ros, names: list[str]) -> list[ParameterValue]:
    return ros.call(GetParameters, f"{NODE}/get_parameters",
                    GetParameters.Request(names=names)).values


def _set(ros, name: str, value: ParameterValue):
    req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)])
    return ros.call(SetParameters, f"{NODE}/set_parameters", req).results[0]


def _describe(ros, name: str):
    req = DescribeParameters.Request(names=[name])
    return ros.call(DescribeParameters, f"{NODE}/describe_parameters", req).descriptors[0]


def test_a_shared_launch_file_with_use_sim_time_starts_the_node(node, ros):
    (sim_time,) = _get(ros, ["use_sim_time"])
    assert sim_time.type == ParameterType.PARAMETER_BOOL and sim_time.bool_value is True
    assert "error" not in node.log().lower()


def test_stamps_follow_the_clock_topic_under_use_sim_time(node, ros):
    clock = ros.node.create_publisher(Clock, "/clock", 10)
    timer = ros.node.create_timer(0.05, lambda: clock.publish(Clock(clock=Time(sec=SIM_SEC))))
    try:
        diag = ros.wait_for_message(
            DiagnosticArray, "/diagnostics", qos=10,
            predicate=lambda m: any(s.hardware_id == NODE for s in m.status)
            and m.header.stamp.sec == SIM_SEC)
    finally:
        ros.node.destroy_timer(timer)
        ros.node.destroy_publisher(clock)
    assert diag.header.stamp.sec == SIM_SEC  # not the wall clock


def test_numbers_given_as_integers_stay_doubles(node, ros):
    (resolution,) = _get(ros, ["grid.resolution"])  # the file says 1
    assert resolution.type == ParameterType.PARAMETER_DOUBLE
    assert resolution.double_value == 1.0
    assert _describe(ros, "threshold").type == ParameterType.PARAMETER_DOUBLE
    one = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=1)
    try:
        assert _set(ros, "threshold", one).successful  # `ros2 param set ... threshold 1`
        (threshold,) = _get(ros, ["threshold"])
        assert threshold.type == ParameterType.PARAMETER_DOUBLE
        assert threshold.double_value == 1.0
        assert _describe(ros, "threshold").type == ParameterType.PARAMETER_DOUBLE
        text = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="high")
        refused = _set(ros, "threshold", text)
        assert not refused.successful and "type" in refused.reason.lower()
        node.wait_for_log("rejected parameter change: parameter set: parameter 'threshold': "
                          "expected a number in \\[0, 1\\], got 'high'")
    finally:
        back = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.9)
        assert _set(ros, "threshold", back).successful


def test_default_horizons_range_and_text_say_the_same(node, ros):
    desc = _describe(ros, "default_horizon")  # horizon is 20 in the file
    assert desc.type == ParameterType.PARAMETER_INTEGER
    assert (desc.integer_range[0].from_value, desc.integer_range[0].to_value) == (0, 20)
    assert "an integer in [0, 20] (at most horizon)" in desc.additional_constraints
    threshold = _describe(ros, "threshold")
    assert threshold.floating_point_range[0].to_value == 1.0
    assert "a number in [0, 1]" in threshold.additional_constraints


def _dump(ros) -> dict:
    """What ``ros2 param dump`` writes: every listed parameter, nested at the dots, under the
    node's fully qualified name."""
    names = ros.call(ListParameters, f"{NODE}/list_parameters",
                     ListParameters.Request()).result.names
    tree: dict = {}
    for name, value in zip(names, _get(ros, list(names)), strict=True):
        python = parameter_value_to_python(value)
        if not isinstance(python, (bool, int, float, str)) and python is not None:
            python = list(python)
        *groups, leaf = name.split(".")
        branch = tree
        for group in groups:
            branch = branch.setdefault(group, {})
        branch[leaf] = python
    return {NODE: {"ros__parameters": tree}}


def test_a_dumped_parameters_file_starts_the_same_node(node, ros, tmp_path):
    dumped = _dump(ros)
    listed = dumped[NODE]["ros__parameters"]
    assert {"use_sim_time", "start_type_description_service"} <= set(listed)
    assert listed["safe_set"]["boxes"] == []  # an empty list, not a "not set" null
    path = tmp_path / "dump.yaml"
    path.write_text(yaml.dump(dumped, default_flow_style=False))
    twin = NodeProcess(path, tmp_path / "twin.log")  # same name and namespace
    try:
        text = wait_ready(twin)
    finally:
        assert twin.stop() == 0, twin.log()
    # every parameter a table depends on came back the same: both tables from the cache
    assert "reach_avoid_max cache, invariance_max cache" in text


def test_a_misspelt_command_line_override_fails_start_up(tmp_path):
    path = write_params(tmp_path / "ok.yaml", small_params(tmp_path))
    result = subprocess.run([sys.executable, "-m", "reach_ros.ros.node", "--ros-args",
                             "--params-file", str(path), "-p", "grid.resolutoin:=2.0"],
                            capture_output=True, text=True, cwd=REPO, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "command line (-p grid.resolutoin:=2.0)" in result.stderr
    assert "parameter 'grid.resolutoin'" in result.stderr
    assert "did you mean 'grid.resolution'?" in result.stderr


def test_every_section_that_applies_is_read_as_rcl_reads_them(tmp_path):
    path = tmp_path / "shared.yaml"
    path.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"use_sim_time": True, "horizon": 30}},
        "/robot1/reach_node": {"ros__parameters": {"default_horizon": 25}},
        "/robot2/reach_node": {"ros__parameters": {"grid": {"resolutoin": 2.0}}},
        "/*/reach_node": {"ros__parameters": {"threshold": 0.8}},
    }, sort_keys=False))
    argv = ["reach_node", "--ros-args", "-r", "__ns:=/robot1", "--params-file", str(path)]
    files = ros_params.check_params_files(argv)
    assert files.names == {"horizon", "default_horizon", "threshold"}
    assert files.sections == ("/**", "/robot1/reach_node", "/*/reach_node")
    with pytest.raises(ConfigError, match="did you mean 'grid.resolution'"):
        ros_params.check_params_files(["reach_node", "--ros-args", "-r", "__ns:=/robot2",
                            "--params-file", str(path)])
    assert ros_params.section_applies("reach_node", "/reach_node")
    assert not ros_params.section_applies("reach_node", "/robot1/reach_node")
    assert ros_params.section_applies("/**", "/a/b/reach_node")
    assert ros_params.section_applies("**", "/reach_node")
    assert not ros_params.section_applies("/*/reach_node", "/a/b/reach_node")


def test_the_cli_reads_a_shared_file_and_leaves_rclpys_parameters_to_rclpy(tmp_path):
    path = tmp_path / "shared.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "use_sim_time": True, "start_type_description_service": False, "threshold": 0.5}}}))
    cfg = load_params_file(path)
    assert cfg["threshold"] == 0.5 and "use_sim_time" not in cfg.params
