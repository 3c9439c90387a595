"""Shared helpers for the ROS tests: an isolated ROS graph, a node subprocess, a client node.

Isolation: this module sets a ``ROS_DOMAIN_ID`` derived from the test process id (1..100) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` before rclpy starts, and every node subprocess runs
in a namespace unique to the test process, so parallel test runs do not see each other's nodes.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 100)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from nav_msgs.msg import OccupancyGrid  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from reach_ros.ros.spinner import SpinningNode  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
NAMESPACE = f"/t{os.getpid()}"
#: fully qualified name of the node under test
NODE = f"{NAMESPACE}/reach_node"
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TIMEOUT = 30.0

#: a small, fast configuration: 20 x 20 cells, a wall with a gap, a target corner
SMALL = {
    "problems": ["reach_avoid_max", "invariance_max"],
    "horizon": 20,
    "default_horizon": 20,
    "threshold": 0.9,
    "grid": {"origin": [0, 0], "size": [20, 20], "resolution": 1},
    "system": {"num_actions": 8, "step_length": 2.0, "heading_noise_std": 0.8},
    "obstacles": {"boxes": [8.0, 0.0, 9.0, 12.0]},
    "target": {"boxes": [0, 16, 4, 20]},
}


def write_params(path: Path, params: dict[str, Any], node: str = "/**/reach_node") -> Path:
    """A ROS 2 parameters file with ``params`` (nested dicts) for ``node`` (any namespace)."""
    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}, sort_keys=False))
    return path


def small_params(tmp: Path, **changes: Any) -> dict[str, Any]:
    """:data:`SMALL` with a cache under ``tmp`` and top-level ``changes``."""
    params = {**SMALL, "cache_dir": str(tmp / "cache")}
    params.update(changes)
    return params


class NodeProcess:
    """``reach_node`` in a subprocess (in :data:`NAMESPACE`), its output in a log file."""

    def __init__(self, params_file: Path | None, log_path: Path, *extra: str,
                 module: str = "reach_ros.ros.node"):
        self.log_path = log_path
        args = [sys.executable, "-m", module, "--ros-args", "-r", f"__ns:={NAMESPACE}"]
        if params_file is not None:
            args += ["--params-file", str(params_file)]
        args += list(extra)
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT, cwd=REPO,
                                     env={**os.environ, "RCUTILS_COLORIZED_OUTPUT": "0"})

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def count(self, pattern: str) -> int:
        """How often ``pattern`` (regex) occurs in the log so far."""
        return len(re.findall(pattern, self.log()))

    def wait_for_log(self, pattern: str, timeout: float = TIMEOUT, count: int = 1) -> str:
        """Wait until ``pattern`` (regex) occurs ``count`` times in the log; the log."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            text = self.log()
            if len(re.findall(pattern, text)) >= count:
                return text
            if self.proc.poll() is not None:
                raise AssertionError(f"node exited ({self.proc.returncode}) before {pattern!r}:"
                                     f"\n{self.log()}")
            time.sleep(0.02)
        raise AssertionError(f"timed out waiting for {pattern!r} in the node log:\n{self.log()}")

    def stop(self, sig: int = signal.SIGINT, timeout: float = TIMEOUT) -> int:
        """Send ``sig`` and wait; the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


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
        box: list[Any] = []
        got = threading.Event()

        def on_msg(msg: Any) -> None:
            if not got.is_set() and (predicate is None or predicate(msg)):
                box.append(msg)
                got.set()

        sub = self.node.create_subscription(msg_type, topic, on_msg, qos)
        try:
            if not got.wait(timeout):
                raise AssertionError(f"no matching message on {topic} within {timeout} s")
        finally:
            self.node.destroy_subscription(sub)
        return box[0]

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
    """Write ``params`` (default: :func:`small_params`) and start the node (``module``: the
    executable's module, e.g. ``reach_ros.ros.lifecycle``) on them."""
    params = small_params(tmp) if params is None else params
    path = write_params(tmp / f"{name}.yaml", params)
    return NodeProcess(path, tmp / f"{name}.log", *extra, module=module)


def wait_ready(proc: NodeProcess, count: int = 1) -> str:
    """Wait for the ``count``-th "tables ready" line of the node's log."""
    return proc.wait_for_log(r"tables ready: generation", count=count)


def occupancy_grid_msg(width: int, height: int, data: list[int], resolution: float = 1.0,
                       frame: str = "map") -> OccupancyGrid:
    """A nav_msgs/OccupancyGrid with the given size, data, resolution and frame."""
    msg = OccupancyGrid()
    msg.header.frame_id = frame
    msg.info.width, msg.info.height, msg.info.resolution = width, height, resolution
    msg.info.origin.orientation.w = 1.0
    msg.data = data
    return msg
