"""Quiet signals from the first line of ``reach_node`` and ``reach_lifecycle_node``.

The entry points (:mod:`reach_ros.ros.entry`) install these handlers *before* numpy, scipy and
rclpy are imported (about half a second), so that SIGINT or SIGTERM at any moment ends the
process with status 0 and one line on stderr, never with -2 / -15 and a traceback:

* ``starting`` (imports, parameter-file checks; nothing to clean up): exit 0 at once;
* ``running`` (after ``rclpy.init``): rclpy's own handler shuts the context down and the
  executors return; the Python-level handler here does nothing more;
* ``closing`` (stopping the worker, destroying the node): further signals are acknowledged and
  ignored, so that a double Ctrl-C cannot interrupt the clean-up half-way.

A shutdown watchdog covers the rare case where the executor does not return after rclpy ended
the context (measured here: about one run in a few hundred blocks in its wait set): a thread
woken by the signal itself (``signal.set_wakeup_fd``, written at C level even while the main
thread waits in C) ends the context again after :data:`WATCHDOG_S` seconds and, if the node is
still not closing 5 s later, says so on stderr and exits with status 0.

:data:`STARTED` is the wall-clock time the entry point was entered; the node's "tables ready"
log line measures from it (not from the process start, which would count a shell's bootstrap
that ``exec``-ed the node).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

STARTED: float | None = None
_PHASE = "starting"
_NAME = "reach_node"
#: seconds after SIGINT/SIGTERM before the watchdog ends the context again
WATCHDOG_S = 10.0
_WATCHDOG: threading.Thread | None = None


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


def _watch(read_fd: int) -> None:
    """Wait for a signal byte, then make sure a running node closes (module docstring)."""
    try:
        os.read(read_fd, 1)
    except OSError:
        return
    time.sleep(WATCHDOG_S)
    if _PHASE != "running":
        return
    try:
        import rclpy

        rclpy.try_shutdown()
    except Exception:  # noqa: BLE001 - best effort; the exit below is the guarantee
        pass
    time.sleep(5.0)
    if _PHASE == "running":
        print(f"{_NAME}: the executor did not return within {WATCHDOG_S + 5:g} s of the "
              "signal; exiting", file=sys.stderr, flush=True)
        os._exit(0)


def _start_watchdog() -> None:
    global _WATCHDOG
    if _WATCHDOG is not None:
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    try:
        signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    except ValueError:  # not the main thread
        os.close(read_fd)
        os.close(write_fd)
        return
    _WATCHDOG = threading.Thread(target=_watch, args=(read_fd,), name="shutdown-watchdog",
                                 daemon=True)
    _WATCHDOG.start()


def set_phase(phase: str) -> None:
    """``starting``, ``running`` or ``closing`` (module docstring); ``running`` starts the
    shutdown watchdog, ``closing`` re-installs the handler, in case rclpy's replaced it."""
    global _PHASE
    _PHASE = phase
    if phase == "running":
        _start_watchdog()
    if phase == "closing":
        try:
            signal.signal(signal.SIGINT, _handler)
            signal.signal(signal.SIGTERM, _handler)
        except ValueError:
            pass
