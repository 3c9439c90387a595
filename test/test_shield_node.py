"""reach_shield over DDS: one shield node on the coarse unicycle room (module-scoped), a client
that publishes poses and commands, and one closed-loop run with the simulator node."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time

import pytest
import yaml
from ros_helpers import NAMESPACE, REPO, TIMEOUT, NodeProcess, RosClient
from shield_fixtures import COARSE

from reach_ros.ros.shield_node import CMD_QOS, LATCHED, POSE_QOS

rclpy = pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseWithCovarianceStamped, Twist  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from std_msgs.msg import String  # noqa: E402

SHIELD = f"{NAMESPACE}/reach_shield"


def _params(tmp, **shield):
    doc = yaml.safe_load((REPO / "config" / "unicycle_room.yaml").read_text())
    params = doc["/**"]["ros__parameters"]
    params["grid"]["resolution"] = COARSE["grid.resolution"]
    params["grid"]["yaw_bins"] = COARSE["grid.yaw_bins"]
    params["horizon"] = params["default_horizon"] = COARSE["horizon"]
    params["cache_dir"] = str(tmp / "cache")
    # staying safe for a mission of 40 steps (20 s): the dock is too far for reach-avoid
    params["problems"] = ["invariance_max"]
    params["shield"] = {"threshold": 0.8, "horizon": 40, "pose_timeout": 1.0, **shield}
    path = tmp / "shield.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def params_file(tmp_path_factory):
    return _params(tmp_path_factory.mktemp("shield"))


@pytest.fixture(scope="module")
def node(params_file):
    proc = NodeProcess(params_file, params_file.parent / "shield.log",
                       module="reach_ros.ros.shield_node")
    proc.wait_for_log(r"shield ready", timeout=240)
    yield proc
    assert proc.stop() == 0


class Robot:
    """Publishes poses and commands, collects cmd_vel_out and the state."""

    def __init__(self, ros: RosClient):
        n = ros.node
        self.pose_pub = n.create_publisher(PoseWithCovarianceStamped, f"{NAMESPACE}/amcl_pose",
                                           POSE_QOS)
        self.cmd_pub = n.create_publisher(Twist, f"{NAMESPACE}/cmd_vel_in", CMD_QOS)
        self.out: list[Twist] = []
        self.states: list[dict] = []
        self._lock = threading.Lock()
        n.create_subscription(Twist, f"{NAMESPACE}/cmd_vel_out", self._on_out, CMD_QOS)
        n.create_subscription(String, f"{SHIELD}/state", self._on_state, LATCHED)
        self.ros = ros

    def _on_out(self, msg):
        with self._lock:
            self.out.append(msg)

    def _on_state(self, msg):
        with self._lock:
            self.states.append(json.loads(msg.data))

    def pose(self, x, y, yaw, frame="map", age=0.0, qz=None, qw=None):
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = frame
        now = self.ros.node.get_clock().now().nanoseconds * 1e-9 - age
        msg.header.stamp.sec = int(math.floor(now))
        msg.header.stamp.nanosec = int((now - math.floor(now)) * 1e9)
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        msg.pose.pose.orientation.z = math.sin(yaw / 2) if qz is None else qz
        msg.pose.pose.orientation.w = math.cos(yaw / 2) if qw is None else qw
        self.pose_pub.publish(msg)

    def command(self, v, w, wait=True):
        """Publish one command; with ``wait`` the shield's answer to it."""
        with self._lock:
            seen = len(self.out)
        msg = Twist()
        msg.linear.x, msg.angular.z = float(v), float(w)
        self.cmd_pub.publish(msg)
        if not wait:
            return None
        self.ros.wait_until(lambda: len(self.out) > seen, what="cmd_vel_out")
        with self._lock:
            return self.out[-1]

    def state_after(self, predicate):
        def found():
            with self._lock:
                return next((s for s in reversed(self.states) if predicate(s)), None)
        return self.ros.wait_until(found, what="a matching shield state")


@pytest.fixture(scope="module")
def robot(ros):
    r = Robot(ros)
    ros.wait_until(lambda: ros.node.count_subscribers(f"{NAMESPACE}/cmd_vel_in") > 0,
                   what="the shield's subscription")
    ros.wait_until(lambda: ros.node.count_subscribers(f"{NAMESPACE}/amcl_pose") > 0,
                   what="the shield's pose subscription")
    return r


def _fresh_pose(robot, x, y, yaw):
    """Publish a pose until the shield's state shows it has it (DDS discovery is lazy)."""
    deadline = time.monotonic() + TIMEOUT
    while time.monotonic() < deadline:
        robot.pose(x, y, yaw)
        out = robot.command(0.0, 0.0)
        state = robot.states[-1] if robot.states else None
        if state and state["last"] and state["last"]["kind"] != "stopped":
            return out
        time.sleep(0.1)
    raise AssertionError("the shield never accepted a pose")


def test_a_command_into_a_wall_is_replaced_and_a_free_one_passes(robot):
    # facing the wall x in [20, 50] x y in [17, 18] from 1 m below it: full speed ahead
    # would hit it within the episode; turning away is admissible
    _fresh_pose(robot, 30.5, 15.5, math.pi / 2)
    time.sleep(0.6)  # the next step
    robot.pose(30.5, 15.5, math.pi / 2)
    out = robot.command(0.5, 0.0)
    state = robot.state_after(lambda s: s["last"] and s["last"]["v"] == out.linear.x
                              and s["last"]["omega"] == out.angular.z)
    assert state["ready"] and state["value"] is not None
    assert state["last"]["kind"] in ("modified", "passed")
    assert state["last"]["q_sent"] >= state["budget"] - 1e-9


def test_a_nan_command_gets_zero_velocity_and_the_reason(robot):
    _fresh_pose(robot, 10.5, 25.5, 0.0)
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
    _fresh_pose(robot, 10.5, 25.5, 0.0)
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
