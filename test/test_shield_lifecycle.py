"""``reach_lifecycle_shield`` over DDS: the lifecycle transitions as Nav2's lifecycle manager
drives them. A bad value fails configure until it is set; no topic before configure; inactive,
every command gets zero velocity (and deactivate sends one at once); active, the shield
judges commands; cleanup drops the topics; shutdown ends the process with status 0."""

from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from ros_helpers import NAMESPACE, NodeProcess  # noqa: E402
from shield_ros import SHIELD, Robot, fresh_pose, shield_params  # noqa: E402

pytestmark = pytest.mark.ros
CMD_IN = f"{NAMESPACE}/cmd_vel_in"


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    """The managed shield, started with a threshold the plain one would refuse (exit 2)."""
    tmp = tmp_path_factory.mktemp("shield_managed")
    params = shield_params(tmp, threshold=1.5)
    proc = NodeProcess(params, tmp / "shield.log", module="reach_ros.ros.shield_lifecycle")
    proc.wait_for_log("unconfigured; waiting")
    yield proc
    if proc.proc.poll() is None:
        assert proc.stop() == 0, proc.log()


def _state(ros) -> int:
    return ros.call(GetState, f"{SHIELD}/get_state", GetState.Request()).current_state.id


def _change(ros, transition: int) -> bool:
    req = ChangeState.Request(transition=Transition(id=transition))
    return ros.call(ChangeState, f"{SHIELD}/change_state", req, timeout=60).success


def _set_threshold(ros, value: float):
    req = SetParameters.Request(parameters=[Parameter(name="shield.threshold", value=ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
    return ros.call(SetParameters, f"{SHIELD}/set_parameters", req).results[0]


def _passes(robot, v, w, within: float = 5.0) -> bool:
    """Whether (v, w) from a free pose comes out unchanged within ``within`` seconds (the
    step begun by an earlier command holds its action for dt)."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        robot.pose(10.5, 25.5, 0.0)
        out = robot.command(v, w)
        if (out.linear.x, out.angular.z) == (v, w):
            return True
        time.sleep(0.05)
    return False


def test_unconfigured_there_is_no_topic_and_a_bad_value_fails_configure(node, ros):
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    assert ros.node.count_subscribers(CMD_IN) == 0
    assert _change(ros, Transition.TRANSITION_ACTIVATE) is False  # not available: refused
    assert node.proc.poll() is None
    assert _change(ros, Transition.TRANSITION_CONFIGURE) is False
    text = node.wait_for_log("configure failed: ")
    assert "shield.threshold" in text.split("configure failed: ")[1].splitlines()[0]
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    assert not _set_threshold(ros, 2.0).successful
    assert _set_threshold(ros, 0.8).successful


def test_inactive_zero_active_shielded_then_cleanup_and_shutdown(node, ros):
    assert _change(ros, Transition.TRANSITION_CONFIGURE) is True
    assert _state(ros) == State.PRIMARY_STATE_INACTIVE
    robot = Robot(ros)
    ros.wait_until(lambda: ros.node.count_subscribers(CMD_IN) > 0, what="the subscription")
    node.wait_for_log("shield ready", timeout=240)
    # inactive: a free command at a safe pose still gets zero velocity, reason "inactive"
    robot.pose(10.5, 25.5, 0.0)
    out = robot.command(0.25, 0.0)
    assert (out.linear.x, out.angular.z) == (0.0, 0.0)
    state = robot.state_after(lambda s: s.get("last") and s["last"]["reason"] == "inactive")
    assert state["active"] is False and state["ready"] is True
    # active: the same command passes
    assert _change(ros, Transition.TRANSITION_ACTIVATE) is True
    fresh_pose(robot, 10.5, 25.5, 0.0)
    assert _passes(robot, 0.25, 0.0)
    # deactivate: one zero velocity at once, unasked, then zero for every command
    seen = len(robot.out)
    assert _change(ros, Transition.TRANSITION_DEACTIVATE) is True
    ros.wait_until(lambda: len(robot.out) > seen, what="the zero velocity of deactivate")
    assert (robot.out[seen].linear.x, robot.out[seen].angular.z) == (0.0, 0.0)
    robot.pose(10.5, 25.5, 0.0)
    out = robot.command(0.25, 0.0)
    assert (out.linear.x, out.angular.z) == (0.0, 0.0)
    # cleanup: the topics go
    assert _change(ros, Transition.TRANSITION_CLEANUP) is True
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    ros.wait_until(lambda: ros.node.count_subscribers(CMD_IN) == 0, what="no subscription")
    # shutdown: the process ends with status 0
    assert _change(ros, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN) is True
    assert node.proc.wait(30) == 0, node.log()
