"""``reach_lifecycle_node``: the lifecycle transitions over DDS (lifecycle_msgs services), as
Nav2's lifecycle manager drives them, each with its failure: bad parameter values fail
configure until they are set, the services stay while inactive and answer "inactive", tables
survive deactivate / activate, and shutdown ends the process."""

from __future__ import annotations

import pytest
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetPlan
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from ros_helpers import NODE, RosClient, small_params, start_node
from std_srvs.srv import Trigger

pytestmark = pytest.mark.ros
PLAN = f"{NODE}/reach_avoid_max/get_plan"


def _state(ros) -> int:
    return ros.call(GetState, f"{NODE}/get_state", GetState.Request()).current_state.id


def _change(ros, transition: int) -> bool:
    req = ChangeState.Request(transition=Transition(id=transition))
    return ros.call(ChangeState, f"{NODE}/change_state", req, timeout=60).success


def _served(ros, name: str = PLAN) -> bool:
    """Whether a server (not just a client, which the graph lists too) offers ``name``."""
    return ros.node.count_services(name) > 0


def _plan(ros) -> list:
    req = GetPlan.Request()
    req.start.pose.position.x, req.start.pose.position.y = 5.5, 13.5
    return ros.call(GetPlan, PLAN, req).plan.poses


def test_a_bad_map_file_fails_configure_and_the_node_stays_up(tmp_path):
    """(Runs first, with a client of its own: the module's node is not started yet.)"""
    ros = RosClient("reach_managed_bad")
    params = small_params(tmp_path, map={"yaml_file": str(tmp_path / "missing.yaml")})
    proc = start_node(tmp_path, params, name="bad", module="reach_ros.ros.lifecycle")
    try:
        proc.wait_for_log("unconfigured; waiting")
        assert _change(ros, Transition.TRANSITION_CONFIGURE) is False
        proc.wait_for_log("configure failed: .*missing.yaml")
        assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    finally:
        ros.close()
        assert proc.stop() == 0, proc.log()


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    """The managed node, started with two bad values: ``threshold`` in the file and
    ``default_horizon`` on the command line (the plain node would exit with status 2)."""
    tmp = tmp_path_factory.mktemp("managed")
    proc = start_node(tmp, small_params(tmp, threshold=1.5), "-p", "default_horizon:=500",
                      module="reach_ros.ros.lifecycle")
    proc.wait_for_log("unconfigured; waiting")
    yield proc
    assert proc.stop() == 0, proc.log()


def _set(ros, name: str, value: ParameterValue) -> bool:
    req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)])
    return ros.call(SetParameters, f"{NODE}/set_parameters", req).results[0].successful


def test_bad_parameter_values_fail_configure_until_they_are_set(node, ros):
    """(Runs before the transitions test, which starts from the values set here.)"""
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    assert _change(ros, Transition.TRANSITION_CONFIGURE) is False
    text = node.wait_for_log("configure failed: ")
    failed = text.split("configure failed: ")[1].splitlines()[0]
    assert "node.yaml: parameter 'threshold': expected a number in [0, 1], got 1.5" in failed
    assert ("command line (-p default_horizon:=500): parameter 'default_horizon': expected an "
            "integer in [0, 20] (at most horizon), got 500") in failed
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    assert _set(ros, "threshold", ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                 double_value=0.9))
    assert _change(ros, Transition.TRANSITION_CONFIGURE) is False  # default_horizon still bad
    assert node.count("configure failed: .*default_horizon") == 2
    assert node.count("configure failed: .*threshold") == 1
    assert _set(ros, "default_horizon", ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                       integer_value=20))
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED


def _inactive_answers(ros) -> None:
    """Every service is there and answers its failure (the warning is logged, throttled)."""
    assert _served(ros) and _served(ros, f"{NODE}/recompute")
    assert _plan(ros) == []
    answer = ros.call(Trigger, f"{NODE}/recompute", Trigger.Request())
    assert not answer.success and "inactive" in answer.message


def test_transitions_and_their_failures_from_configure_to_shutdown(node, ros):
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    assert not _served(ros) and "tables ready" not in node.log()
    assert _change(ros, Transition.TRANSITION_ACTIVATE) is False  # not configured yet
    assert _change(ros, Transition.TRANSITION_CLEANUP) is False

    assert _change(ros, Transition.TRANSITION_CONFIGURE)
    assert _state(ros) == State.PRIMARY_STATE_INACTIVE
    node.wait_for_log(r"tables ready: generation 1 \(start-up; reach_avoid_max computed")
    _inactive_answers(ros)  # inactive: nothing served yet
    node.wait_for_log(r"get_plan: inactive: activate the node")
    assert _change(ros, Transition.TRANSITION_CONFIGURE) is False  # already configured
    node.wait_for_log("change_state: transition 1 .* is not available in state inactive")

    assert _change(ros, Transition.TRANSITION_ACTIVATE)
    assert _state(ros) == State.PRIMARY_STATE_ACTIVE
    assert len(_plan(ros)) >= 2
    grid = ros.wait_for_message(OccupancyGrid, f"{NODE}/reach_avoid_max/risk_map")
    assert grid.info.width == 20
    assert _change(ros, Transition.TRANSITION_CLEANUP) is False  # deactivate first

    assert _change(ros, Transition.TRANSITION_DEACTIVATE)
    assert _state(ros) == State.PRIMARY_STATE_INACTIVE
    _inactive_answers(ros)  # the services stay and say why they refuse

    assert _change(ros, Transition.TRANSITION_ACTIVATE)  # the tables survived
    assert len(_plan(ros)) >= 2
    assert node.count("tables ready") == 1 and "cache" not in node.log().split("tables ready")[1]

    assert _change(ros, Transition.TRANSITION_DEACTIVATE)
    assert _change(ros, Transition.TRANSITION_CLEANUP)
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    ros.wait_until(lambda: not _served(ros), what="get_plan to go with cleanup")
    assert _change(ros, Transition.TRANSITION_CONFIGURE)  # the disk cache serves the rebuild
    node.wait_for_log(r"tables ready: generation 1 \(start-up; reach_avoid_max cache, "
                      r"invariance_max cache\)")
    assert _change(ros, Transition.TRANSITION_ACTIVATE)
    assert len(_plan(ros)) >= 2

    assert _change(ros, Transition.TRANSITION_ACTIVE_SHUTDOWN)  # answered, then the exit
    node.proc.wait(30)
    assert node.proc.returncode == 0, node.log()
    assert "finalized: the process exits" in node.log()
