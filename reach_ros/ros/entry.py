"""Entry points of ``reach_node`` and ``reach_lifecycle_node``: quiet signals from the first line.

The executables start here, *before* numpy, scipy and rclpy are imported (about half a second),
so that SIGINT or SIGTERM at any moment ends the process with status 0 and one line on stderr,
never with -2 / -15 and a traceback:

* ``starting`` (imports, parameter-file checks; nothing to clean up): exit 0 at once;
* ``running`` (after ``rclpy.init``): rclpy's own handler shuts the context down and the
  executors return; the Python-level handler here does nothing more;
* ``closing`` (stopping the worker, destroying the node): further signals are acknowledged and
  ignored, so that a double Ctrl-C cannot interrupt the clean-up half-way.

:data:`STARTED` is the wall-clock time the entry point was entered; the node's "tables ready"
log line measures from it (not from the process start, which would count a shell's bootstrap
that ``exec``-ed the node).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Sequence

STARTED: float | None = None
_PHASE = "starting"
_NAME = "reach_node"


def _handler(signum: int, frame: object) -> None:
    name = signal.Signals(signum).name
    if _PHASE == "starting":
        try:
            print(f"{_NAME}: {name} while starting; exiting", file=sys.stderr, flush=True)
        finally:
            os._exit(0)
    elif _PHASE == "closing":
        print(f"{_NAME}: {name} received; already shutting down", file=sys.stderr, flush=True)
    # running: rclpy's handler (which calls this one after its own) has shut the context down


def install(name: str = "reach_node") -> None:
    """Install the quiet SIGINT/SIGTERM handler (main thread only; elsewhere a no-op)."""
    global STARTED, _NAME
    if STARTED is None:
        STARTED = time.time()
    _NAME = name
    if not os.environ.get("AMENT_PREFIX_PATH") and os.path.isdir(
            os.path.join(sys.prefix, "share", "ament_index")):
        os.environ["AMENT_PREFIX_PATH"] = sys.prefix  # an install's own index, unsourced
    try:
        signal.signal(signal.SIGINT, _handler)
        signal.signal(signal.SIGTERM, _handler)
    except ValueError:  # not the main thread
        pass


def set_phase(phase: str) -> None:
    """``starting``, ``running`` or ``closing`` (module docstring); ``closing`` re-installs the
    handler, in case rclpy's replaced it."""
    global _PHASE
    _PHASE = phase
    if phase == "closing":
        try:
            signal.signal(signal.SIGINT, _handler)
            signal.signal(signal.SIGTERM, _handler)
        except ValueError:
            pass


def main(argv: Sequence[str] | None = None) -> int:
    """``reach_node``: the plain node (the default executable)."""
    install("reach_node")
    from .node import main as node_main

    return node_main(argv)


def lifecycle_main(argv: Sequence[str] | None = None) -> int:
    """``reach_lifecycle_node``: the managed (lifecycle) node."""
    install("reach_lifecycle_node")
    from .lifecycle import main as lifecycle_node_main

    return lifecycle_node_main(argv)


if __name__ == "__main__":
    sys.exit(main())
