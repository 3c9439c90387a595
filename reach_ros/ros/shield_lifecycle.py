"""``reach_lifecycle_shield``: ``reach_shield`` as a managed (lifecycle) node, for Nav2's
lifecycle manager (like ``reach_lifecycle_node`` for ``reach_node``).

The standard states, driven by ``~/change_state`` (``ros2 lifecycle set``, or Nav2's
lifecycle manager):

* **unconfigured** (at start): the parameters are declared (with their descriptors); no
  topic exists, so nothing reaches ``cmd_vel_out``.
* **configure** (unconfigured -> inactive): validates the parameters (the table's schema and
  ``shield.*``; a refused value fails the transition with the reason, and a ``configure``
  after ``ros2 param set`` of a valid value succeeds), makes the topics, ``~/state`` and
  ``/diagnostics``, and starts loading the table from the cache or computing it, in the
  background.
* **inactive**: every ``cmd_vel_in`` is answered with **zero velocity** on ``cmd_vel_out``
  (``stopped``, reason ``inactive``): an inactive safety filter must not let commands
  through, and a base that holds its last command (or a velocity smoother upstream that keeps
  publishing) must still be told to stand still. ``deactivate`` publishes one zero velocity
  at once for the same reason.
* **activate** (inactive -> active): commands go through the shield (zero velocity until the
  table is ready, as in the plain node).
* **cleanup** (inactive -> unconfigured): drops the topics, timers and the table (a table
  still being computed is dropped when it is done).
* **shutdown** (any state -> finalized): the same, then the process exits with status 0 half a
  second after answering (as ``reach_lifecycle_node``).

A transition the current state does not have is answered ``success: false`` with a warning
(rclpy's own handler would raise and end the node).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from ..config import ConfigError
from .shield_node import NODE_NAME, ShieldServing, run_shield
from .transitions import EXIT_AFTER_S, exit_soon, refuse_unavailable_transitions


class ShieldLifecycleNode(ShieldServing, LifecycleNode):
    """The managed shield (module docstring)."""

    def __init__(self, files: tuple[str, Path] | None = None):
        LifecycleNode.__init__(self, NODE_NAME)
        self._init_shield(files, strict=False)
        for error in self._refused.values():
            self.get_logger().error(f"{error}: not applied; configure fails until it is set to "
                                    "a valid value")
        refuse_unavailable_transitions(self, self._warn)
        self.get_logger().info("unconfigured; waiting for the lifecycle transitions "
                               "(configure, then activate)")

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.configure()
        except (ConfigError, ValueError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            self.cleanup()
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.activate()
        self.get_logger().info("active: shielding cmd_vel_in -> cmd_vel_out")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.deactivate()
        self.get_logger().info("inactive: every command gets zero velocity")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup()
        self.get_logger().info("unconfigured: topics and table released")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.deactivate()
        self.cleanup()
        self.get_logger().info(f"finalized: the process exits in {EXIT_AFTER_S:g} s")
        exit_soon(self)
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup()
        return TransitionCallbackReturn.SUCCESS


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``reach_lifecycle_shield`` (0; 2 when a parameters file cannot be read
    or names a parameter the shield does not declare)."""
    return run_shield(ShieldLifecycleNode, argv, "reach_lifecycle_shield", strict=False)


if __name__ == "__main__":
    sys.exit(main())
