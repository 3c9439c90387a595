"""Shared helpers for the ROS tests: an isolated ROS graph, a node subprocess, a client node.

Isolation: this module sets a ``ROS_DOMAIN_ID`` derived from the test process id (1..100) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` before rclpy starts, and every node subprocess runs
in a namespace unique to the test process, so parallel test runs do not see each other's nodes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 100)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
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
#: a small room with a wall for the worker and cache tests, as flat validated parameters
WORKER_PARAMS = {
    "problems": ["reach_avoid_max"],
    "horizon": 6,
    "default_horizon": 4,
    "grid.size": [12.0, 12.0],
    "grid.resolution": 0.5,
    "system.num_actions": 8,
    "kernel.samples": 200,
    "target.boxes": [0.0, 8.0, 3.0, 12.0],
    "obstacles.boxes": [5.0, 0.0, 6.0, 7.0],
}

#: queries, which can be sent again without changing anything (see :meth:`RosClient.call`)
IDEMPOTENT = frozenset({"GetMap", "LoadMap", "GetPlan", "GetParameters", "DescribeParameters",
                        "ListParameters", "GetState", "GetAvailableTransitions"})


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
        self._answered: set[tuple[type, str]] = set()

    def client(self, srv_type: type, name: str, timeout: float = TIMEOUT, **kwargs: Any):
        """A (cached) service client, after waiting for the service."""
        try:
            return super().client(srv_type, name, timeout, **kwargs)
        except TimeoutError as exc:
            raise AssertionError(str(exc)) from None

    def call(self, srv_type: type, name: str, request: Any, timeout: float = TIMEOUT) -> Any:
        """One service call (waits for the service first).

        The first query to a server is sent a second time when its first try times out:
        ``wait_for_service`` returns once this client has discovered the server, which may
        not yet have matched this client's endpoints, and DDS then drops the request or the
        answer (seen about once in 900 node tests). Only the first call of a client, only
        queries (:data:`IDEMPOTENT`): a server that stops answering later still fails."""
        client = self.client(srv_type, name, timeout)
        first = (srv_type, name) not in self._answered
        tries = 2 if first and srv_type.__name__ in IDEMPOTENT else 1
        for _ in range(tries):
            try:
                response = self.call_client(client, request, timeout)
            except TimeoutError:
                continue
            self._answered.add((srv_type, name))
            return response
        raise AssertionError(f"call to {name} timed out")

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


def serving_node(factory, name: str, params_for: Callable[[Path], dict[str, Any]]
                 ) -> Iterator[tuple[NodeProcess, Path]]:
    """The body of a module fixture: a node started on ``params_for(tmp)`` in a fresh
    ``tmp`` (``factory`` is pytest's ``tmp_path_factory``), yielded as ``(proc, tmp)`` once it
    serves, and checked to stop cleanly."""
    tmp = factory.mktemp(name)
    proc = start_node(tmp, params_for(tmp))
    wait_ready(proc)
    yield proc, tmp
    assert proc.stop() == 0, proc.log()


def diagnostic_values(ros: Any, node: str, suffix: str) -> dict[str, str]:
    """The key/value pairs of ``node``'s first /diagnostics status that has a key ending in
    ``suffix`` (waited for over DDS through ``ros``, the shared client fixture)."""
    msg = ros.wait_for_message(
        DiagnosticArray, "/diagnostics",
        lambda m: any(s.hardware_id == node and any(kv.key.endswith(suffix) for kv in s.values)
                      for s in m.status),
        qos=10)
    return {kv.key: kv.value for s in msg.status if s.hardware_id == node for kv in s.values}


def occupancy_grid_msg(width: int, height: int, data: list[int], resolution: float = 1.0,
                       frame: str = "map") -> OccupancyGrid:
    """A nav_msgs/OccupancyGrid with the given size, data, resolution and frame."""
    msg = OccupancyGrid()
    msg.header.frame_id = frame
    msg.info.width, msg.info.height, msg.info.resolution = width, height, resolution
    msg.info.origin.orientation.w = 1.0
    msg.data = data
    return msg
