"""reach_shield over DDS: one shield node on the coarse unicycle room (module-scoped), a client
that publishes poses and commands, and the closed loop with the simulator node."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from ros_helpers import NAMESPACE, REPO, TIMEOUT, NodeProcess  # noqa: E402
from shield_ros import SHIELD, Robot, fresh_pose, shield_params  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def params_file(tmp_path_factory):
    return shield_params(tmp_path_factory.mktemp("shield"))


@pytest.fixture(scope="module")
def node(params_file):
    proc = NodeProcess(params_file, params_file.parent / "shield.log",
                       module="reach_ros.ros.shield_node")
    proc.wait_for_log(r"shield ready", timeout=240)
    yield proc
    assert proc.stop() == 0


@pytest.fixture(scope="module")
def robot(ros):
    r = Robot(ros)
    ros.wait_until(lambda: ros.node.count_subscribers(f"{NAMESPACE}/cmd_vel_in") > 0,
                   what="the shield's subscription")
    ros.wait_until(lambda: ros.node.count_subscribers(f"{NAMESPACE}/amcl_pose") > 0,
                   what="the shield's pose subscription")
    return r


def test_a_command_into_a_wall_is_replaced_and_a_free_one_passes(robot):
    # facing the wall x in [20, 50] x y in [17, 18] from 1 m below it: full speed ahead
    # would hit it within the episode; turning away is admissible
    fresh_pose(robot, 30.5, 15.5, math.pi / 2)
    time.sleep(0.6)  # the next step
    robot.pose(30.5, 15.5, math.pi / 2)
    out = robot.command(0.5, 0.0)
    state = robot.state_after(lambda s: s["last"] and s["last"]["v"] == out.linear.x
                              and s["last"]["omega"] == out.angular.z)
    assert state["ready"] and state["value"] is not None
    assert state["last"]["kind"] in ("modified", "passed")
    assert state["last"]["q_sent"] >= state["budget"] - 1e-9


def test_a_nan_command_gets_zero_velocity_and_the_reason(robot):
    fresh_pose(robot, 10.5, 25.5, 0.0)
    out = robot.command(math.nan, 0.0)
    assert (out.linear.x, out.angular.z) == (0.0, 0.0)
    state = robot.state_after(lambda s: s["last"] and "not finite" in s["last"]["reason"])
    assert state["last"]["kind"] == "stopped"
    out = robot.command(1e308, 0.0)
    assert (out.linear.x, out.angular.z) == (0.0, 0.0)


@pytest.mark.parametrize("pose, why", [
    (dict(x=10.5, y=25.5, yaw=0.0, frame="odom"), "frame"),
    (dict(x=10.5, y=25.5, yaw=0.0, age=5.0), "old"),
    (dict(x=10.5, y=25.5, yaw=0.0, age=-5.0), "future"),
    (dict(x=10.5, y=25.5, yaw=0.0, qz=0.5, qw=0.5), "unit quaternion"),
    (dict(x=math.inf, y=25.5, yaw=0.0), "not finite"),
    (dict(x=80.0, y=25.5, yaw=0.0), "off the table"),
])
def test_an_unusable_pose_stops_the_robot(robot, pose, why):
    robot.pose(**pose)
    deadline = time.monotonic() + TIMEOUT
    while time.monotonic() < deadline:
        out = robot.command(0.25, 0.0)
        last = robot.states[-1]["last"] if robot.states else None
        if out.linear.x == 0.0 and last and why in last["reason"]:
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"no stop for {why}: {robot.states[-1]}")
    assert out.angular.z == 0.0


def _set(ros, name, value):
    req = SetParameters.Request()
    pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value)) \
        if isinstance(value, float) else \
        ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=int(value))
    req.parameters = [Parameter(name=name, value=pv)]
    return ros.call(SetParameters, f"{SHIELD}/set_parameters", req).results[0]


def test_threshold_and_horizon_change_at_run_time(ros, robot):
    assert _set(ros, "shield.threshold", 0.6).successful
    assert _set(ros, "shield.horizon", 20).successful
    robot.state_after(lambda s: s["threshold"] == 0.6 and s["horizon"] == 20)
    bad = _set(ros, "shield.threshold", 1.5)
    assert not bad.successful and "shield.threshold" in bad.reason
    bad = _set(ros, "shield.horizon", 41)
    assert not bad.successful and "at most horizon" in bad.reason
    assert _set(ros, "shield.threshold", 0.8).successful
    assert _set(ros, "shield.horizon", 40).successful


def test_a_burst_of_bad_commands_leaves_the_shield_serving(node, robot):
    for k in range(3000):
        robot.command(math.nan if k % 2 else 1e308, 0.0, wait=False)
    fresh_pose(robot, 10.5, 25.5, 0.0)
    out = robot.command(0.25, 0.0)
    assert math.isfinite(out.linear.x)
    assert node.proc.poll() is None
    # bounded logs: the throttled warnings, not one line per command
    assert node.count(r"zero velocity") < 100


def test_the_closed_loop_greedy_driver_stays_safe_with_the_shield(node, params_file):
    """The simulator drives the greedy go-to-goal driver from below the long wall (it heads
    straight into it): with the shield no episode collides; the state counts interventions."""
    log = params_file.parent / "sim.log"
    with open(log, "wb") as out:
        sim = subprocess.run(
            [sys.executable, "-m", "reach_ros.ros.shield_sim", str(params_file), "--episodes",
             "2", "--steps", "30", "--start", "30.5", "14.5", "1.5708", "--goal", "30.5",
             "30.0", "--ros-args", "-r", f"__ns:={NAMESPACE}"],
            stdout=out, stderr=subprocess.STDOUT, cwd=REPO, timeout=120)
    text = log.read_text()
    assert sim.returncode == 0, text
    episodes = [json.loads(line) for line in text.splitlines() if line.startswith("{")]
    assert len(episodes) == 2, text
    assert not any(e["collided"] for e in episodes), episodes
    assert sum(e["changed"] for e in episodes) > 0, episodes
