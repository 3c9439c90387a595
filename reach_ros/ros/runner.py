"""How an executable of this package runs its node: check the parameters files, init rclpy,
make the node, spin, close quietly; the exit status says how it went (0, or 2 on a bad
start-up, the reason on stderr). ``reach_node``, ``reach_shield`` and their managed variants
all run through :func:`run_executable`."""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException

from ..config import ConfigError
from . import signals

__all__ = ["run_executable"]


def run_executable(make: Callable[[Any], Any], argv: Sequence[str] | None, name: str,
                   check: Callable[[list[str]], Any],
                   refused: tuple[type[BaseException], ...]) -> int:
    """Run the node ``make(check(args))`` makes until a signal or shutdown ends it.

    Parameters
    ----------
    make : callable
        ``make(files) -> node``; the node has ``spin()``, ``close()`` and ``context``, and
        may have ``fatal`` (a reason the node ended with: exit status 2).
    argv : sequence of str or None
        The command line (default ``sys.argv``).
    name : str
        The executable's name, for messages and :func:`signals.install`.
    check : callable
        ``check(args) -> files``: the parameters files checked before rclpy starts
        (:class:`ConfigError`: exit status 2).
    refused : tuple of exception types
        What ``make`` raises for a start-up to refuse with exit status 2.

    Returns
    -------
    int
        0, or 2 on a bad start-up.
    """
    signals.install(name)
    args = list(sys.argv if argv is None else argv)
    try:
        files = check(args)
    except ConfigError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=args)
    signals.set_phase("running")
    try:
        node = make(files)
    except refused as exc:
        signals.set_phase("closing")
        print(f"{name}: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except Exception:
        if rclpy.ok():
            raise
        signals.set_phase("closing")  # a signal ended the context while the node was made
        rclpy.try_shutdown()
        return 0
    try:
        node.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # a signal can end the context while the executor builds its wait set ("context is
        # not valid"): that is a shutdown, not a failure
        if node.context.ok():
            raise
    finally:
        signals.set_phase("closing")
        node.close()
        rclpy.try_shutdown()
    fatal = getattr(node, "fatal", None)
    if fatal:
        print(f"{name}: error: {fatal}", file=sys.stderr)
        return 2
    return 0
