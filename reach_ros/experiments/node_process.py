"""A ``reach_node`` in a subprocess, for the node benches and the node tests.

:class:`NodeProcess` starts the node (or the lifecycle node) on a parameters file in a
namespace, logs its output to a file and waits for log lines; :func:`start_node` writes the
parameters first. :data:`SMALL` is a small, fast configuration (20 x 20 cells).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

__all__ = ["SMALL", "NodeProcess", "small_params", "start_node", "wait_ready", "write_params"]

TIMEOUT = 30.0
#: namespace of the nodes this process starts (one per process: parallel runs stay apart)
NAMESPACE = f"/t{os.getpid()}"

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
    """``reach_node`` in a subprocess (in ``namespace``), its output in a log file."""

    def __init__(self, params_file: Path | None, log_path: Path, *extra: str,
                 module: str = "reach_ros.ros.node", namespace: str = NAMESPACE,
                 cwd: Path | None = None):
        self.log_path = log_path
        args = [sys.executable, "-m", module, "--ros-args", "-r", f"__ns:={namespace}"]
        if params_file is not None:
            args += ["--params-file", str(params_file)]
        args += list(extra)
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT, cwd=cwd,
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


def start_node(tmp: Path, params: dict[str, Any] | None = None, *extra: str,
               name: str = "node", module: str = "reach_ros.ros.node",
               namespace: str = NAMESPACE, cwd: Path | None = None) -> NodeProcess:
    """Write ``params`` (default: :func:`small_params`) and start the node (``module``: the
    executable's module, e.g. ``reach_ros.ros.lifecycle``) on them."""
    params = small_params(tmp) if params is None else params
    path = write_params(tmp / f"{name}.yaml", params)
    return NodeProcess(path, tmp / f"{name}.log", *extra, module=module, namespace=namespace,
                       cwd=cwd)


def wait_ready(proc: NodeProcess, count: int = 1) -> str:
    """Wait for the ``count``-th "tables ready" line of the node's log."""
    return proc.wait_for_log(r"tables ready: generation", count=count)
