"""The shield's DDS test helpers: its parameters file, a robot that publishes poses and
commands and collects the shield's output and state."""

from __future__ import annotations

import json
import math
import threading
import time

import yaml
from geometry_msgs.msg import PoseWithCovarianceStamped, Twist
from ros_helpers import NAMESPACE, REPO, TIMEOUT, RosClient
from shield_fixtures import COARSE
from std_msgs.msg import String

from reach_ros.ros.shield_node import CMD_QOS, LATCHED, POSE_QOS

SHIELD = f"{NAMESPACE}/reach_shield"


def shield_params(tmp, **shield):
    """The coarse room's parameters file for the shield (invariance, p = 0.8, H = 40), with
    ``shield`` overriding the shield's parameters; its table cache under ``tmp``."""
    doc = yaml.safe_load((REPO / "config" / "unicycle_room.yaml").read_text())
    params = doc["/**"]["ros__parameters"]
    params["grid"]["resolution"] = COARSE["grid.resolution"]
    params["grid"]["yaw_bins"] = COARSE["grid.yaw_bins"]
    params["horizon"] = params["default_horizon"] = COARSE["horizon"]
    params["system"]["dt"] = COARSE["system.dt"]
    params["plan"]["step_period"] = COARSE["plan.step_period"]
    params["cache_dir"] = str(tmp / "cache")
    # staying safe for a mission of 40 steps (20 s): the dock is too far for reach-avoid
    params["problems"] = ["invariance_max"]
    params["shield"] = {"threshold": 0.8, "horizon": 40, "pose_timeout": 1.0, **shield}
    path = tmp / "shield.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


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


def fresh_pose(robot, x, y, yaw):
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
