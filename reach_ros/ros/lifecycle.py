"""``reach_lifecycle_node``: ``reach_node`` as a managed (lifecycle) node, like nav2_map_server.

Nav2's lifecycle manager (or ``ros2 lifecycle set``, or any client of the ``lifecycle_msgs``
services ``~/change_state`` and ``~/get_state``) drives it through the standard states:

* **configure** (unconfigured -> inactive): validates the parameters (declared, with their
  descriptors, when the node is made), checks the size limits, loads the map file, creates the
  latched publishers, ``/diagnostics`` and every service (``~/recompute``, ``~/set_map`` and
  the query services on their own executor thread), and starts computing the tables (or
  loading them from the cache) in the background. A bad parameter value (in a file, a ``-p``
  override or set at run time) or map fails the transition: the node stays unconfigured, the
  reason is logged, and a ``configure`` after ``ros2 param set`` of a valid value succeeds.
  (A file that cannot be read or names an undeclared parameter still fails start-up, exit 2:
  no ``param set`` could repair it.)
* **activate** (inactive -> active): the services answer and the current tables are published.
* **deactivate** (active -> inactive): as nav2_map_server, the services stay and every call
  gets its failed answer (empty map or path, LoadMap code 255, ``success: false``) with a
  throttled warning "inactive", so that a caller never waits for a vanished service; the
  tables stay in memory, so the next activate serves at once (no recompute, no cache read).
* **cleanup** (inactive -> unconfigured): stops the worker, drops the tables, services,
  publishers and timer.
* **shutdown** (any state -> finalized) does the same and then ends the process (status 0)
  half a second after answering. nav2's own lifecycle nodes keep spinning in ``finalized``
  until launch stops them; the ROS 2 design makes finalized the state "immediately before
  being destroyed", from which no transition leads back, so this node does not linger in it.

A transition the current state does not have (``activate`` while unconfigured, sent by id as
a lifecycle manager does) is answered ``success: false`` with a warning; rclpy's own handler
would raise and end the node.

The plain ``reach_node`` stays the default executable; both share
:class:`reach_ros.ros.node.ReachServing`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from ..config import NODE_NAME, ConfigError
from ..mapio import MapFormatError
from .node import ReachServing, run_node
from .params import ParamsFiles
from .transitions import EXIT_AFTER_S, exit_soon, refuse_unavailable_transitions


class ReachLifecycleNode(ReachServing, LifecycleNode):
    """The managed node (module docstring)."""

    def __init__(self, files: ParamsFiles | None = None):
        LifecycleNode.__init__(self, NODE_NAME)
        self._init_serving(files, fatal_start_up=False)
        self._refuse_unavailable_transitions()
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)
        self._info("unconfigured; waiting for the lifecycle transitions "
                   "(configure, then activate)")

    def _refuse_unavailable_transitions(self) -> None:
        refuse_unavailable_transitions(
            self, lambda message: self._bad("change_state", message))

    # -- transitions ----------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.configure()
        except (ConfigError, MapFormatError, OSError) as exc:
            self._error(f"configure failed: {exc}")
            self.cleanup()
            return TransitionCallbackReturn.FAILURE
        self.log_interface()
        self.start_computing()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.activate()
        self._info("active: serving" + ("" if self.state.served is not None else
                                        f" (not ready yet: {self.state.not_ready_reason})"))
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.deactivate()
        self._info("inactive: the services answer 'inactive'; the tables stay in memory")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup()
        self._info("unconfigured: tables released")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup()
        self._info(f"finalized: the process exits in {EXIT_AFTER_S:g} s (a finalized node "
                   "cannot be configured again; start a new one)")
        exit_soon(self)
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup()
        return TransitionCallbackReturn.SUCCESS


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``reach_lifecycle_node`` (exit status 0; 2 when a parameters file cannot
    be read or names a parameter the node does not declare)."""
    return run_node(ReachLifecycleNode, argv, "reach_lifecycle_node", strict=False)


if __name__ == "__main__":
    sys.exit(main())
