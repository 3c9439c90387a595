"""Shared helpers for the ROS tests: an isolated ROS graph, a node subprocess, a client node.

Isolation: this module sets a ``ROS_DOMAIN_ID`` derived from the test process id (1..100) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` before rclpy starts, and every node subprocess runs
in a namespace unique to the test process, so parallel test runs do not see each other's nodes.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 100)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from nav_msgs.msg import OccupancyGrid  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from reach_ros.experiments.node_process import (  # noqa: E402, F401 - re-exported for the tests
    SMALL,
    small_params,
    wait_ready,
    write_params,
)
from reach_ros.experiments.node_process import NodeProcess as _NodeProcess  # noqa: E402
from reach_ros.experiments.node_process import start_node as _start_node  # noqa: E402
from reach_ros.ros.spinner import SpinningNode  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
NAMESPACE = f"/t{os.getpid()}"
#: fully qualified name of the node under test
NODE = f"{NAMESPACE}/reach_node"
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TIMEOUT = 30.0

class NodeProcess(_NodeProcess):
    """The node in a subprocess, in this test process's :data:`NAMESPACE`, from the
    repository root."""

    def __init__(self, params_file: Path | None, log_path: Path, *extra: str,
                 module: str = "reach_ros.ros.node"):
        super().__init__(params_file, log_path, *extra, module=module, namespace=NAMESPACE,
                         cwd=REPO)


class RosClient(SpinningNode):
    """The package's :class:`SpinningNode` with test-style failures (AssertionError) and
    message and condition waits."""

    def __init__(self, name: str = "reach_test_client"):
        super().__init__(name)

    def client(self, srv_type: type, name: str, timeout: float = TIMEOUT, **kwargs: Any):
        """A (cached) service client, after waiting for the service."""
        try:
            return super().client(srv_type, name, timeout, **kwargs)
        except TimeoutError as exc:
            raise AssertionError(str(exc)) from None

    def call(self, srv_type: type, name: str, request: Any, timeout: float = TIMEOUT) -> Any:
        """One service call (waits for the service first)."""
        try:
            return self.call_client(self.client(srv_type, name, timeout), request, timeout)
        except TimeoutError:
            raise AssertionError(f"call to {name} timed out") from None

    def wait_for_message(self, msg_type: type, topic: str, predicate=None,
                         timeout: float = TIMEOUT, qos: QoSProfile = LATCHED) -> Any:
        """The first message on ``topic`` satisfying ``predicate`` (a fresh subscription)."""
        msg = self.first_message(msg_type, topic, timeout, predicate, qos)
        if msg is None:
            raise AssertionError(f"no matching message on {topic} within {timeout} s")
        return msg

    def wait_until(self, condition, timeout: float = TIMEOUT, what: str = "condition") -> Any:
        """Poll ``condition()`` until it returns something truthy; that value."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = condition()
            if value:
                return value
            time.sleep(0.02)
        raise AssertionError(f"timed out waiting for {what}")


def start_node(tmp: Path, params: dict[str, Any] | None = None, *extra: str,
               name: str = "node", module: str = "reach_ros.ros.node") -> NodeProcess:
    """:func:`reach_ros.experiments.node_process.start_node` in :data:`NAMESPACE`, from the
    repository root."""
    return _start_node(tmp, params, *extra, name=name, module=module, namespace=NAMESPACE,
                       cwd=REPO)


def occupancy_grid_msg(width: int, height: int, data: list[int], resolution: float = 1.0,
                       frame: str = "map") -> OccupancyGrid:
    """A nav_msgs/OccupancyGrid with the given size, data, resolution and frame."""
    msg = OccupancyGrid()
    msg.header.frame_id = frame
    msg.info.width, msg.info.height, msg.info.resolution = width, height, resolution
    msg.info.origin.orientation.w = 1.0
    msg.data = data
    return msg
