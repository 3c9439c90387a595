"""``reach_lifecycle_node``: ``reach_node`` as a managed (lifecycle) node, like nav2_map_server.

Nav2's lifecycle manager (or ``ros2 lifecycle set``, or any client of the ``lifecycle_msgs``
services ``~/change_state`` and ``~/get_state``) drives it through the standard states:

* **configure** (unconfigured -> inactive): validates the parameters (declared, with their
  descriptors, when the node is made), checks the size limits, loads the map file, creates the
  latched publishers and ``/diagnostics``, and starts computing the tables (or loading them
  from the cache) in the background. A bad parameter or map fails the transition (the node
  stays unconfigured, the reason is logged) instead of ending the process.
* **activate** (inactive -> active): creates every service (``~/recompute``, ``~/set_map`` and
  the query services on their own executor thread) and publishes the current tables.
* **deactivate** (active -> inactive): removes the services; the tables stay in memory, so
  the next activate serves at once (no recompute, no cache read).
* **cleanup** (inactive -> unconfigured): stops the worker, drops the tables, publishers and
  timer. **shutdown** from any state does the same.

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


class ReachLifecycleNode(ReachServing, LifecycleNode):
    """The managed node (module docstring)."""

    def __init__(self, files: ParamsFiles | None = None):
        LifecycleNode.__init__(self, NODE_NAME)
        self._init_serving(files, fatal_start_up=False)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)
        self._info("unconfigured; waiting for the lifecycle transitions "
                   "(configure, then activate)")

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
        self._info("inactive: services removed; the tables stay in memory")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup()
        self._info("unconfigured: tables released")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup()
        return TransitionCallbackReturn.SUCCESS



def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``reach_lifecycle_node`` (exit status 0, or 2 on bad parameters)."""
    return run_node(ReachLifecycleNode, argv, "reach_lifecycle_node")


if __name__ == "__main__":
    sys.exit(main())
