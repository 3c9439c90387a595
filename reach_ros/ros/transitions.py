"""What both managed nodes (``reach_lifecycle_node``, ``reach_lifecycle_shield``) do alike on
their lifecycle transitions: refuse a transition the current state does not have instead of
raising, and ending the process a moment after ``shutdown``."""

from __future__ import annotations

from collections.abc import Callable

import rclpy
from lifecycle_msgs.srv import ChangeState
from rclpy._rclpy_pybind11 import RCLError
from rclpy.lifecycle import LifecycleNode

__all__ = ["EXIT_AFTER_S", "exit_soon", "refuse_unavailable_transitions"]

#: seconds between the answer to ``shutdown`` and the end of the process (time for the
#: ``change_state`` response to reach the caller)
EXIT_AFTER_S = 0.5


def refuse_unavailable_transitions(node: LifecycleNode, report: Callable[[str], None]) -> None:
    """Answer ``success: false`` (and ``report`` why) to a transition the current state does
    not have (e.g. ``activate`` while unconfigured, as a lifecycle manager may send by id):
    rclpy's own ``~/change_state`` handler raises there, which would end the executor and the
    node."""
    service = node._service_change_state
    change_state = service.callback

    def guarded_change_state(request: ChangeState.Request, response: ChangeState.Response):
        try:
            return change_state(request, response)
        except RCLError:
            state = node._state_machine.current_state[1]
            report(f"change_state: transition {request.transition.id} "
                   f"{request.transition.label!r} is not available in state {state}")
            response.success = False
            return response

    service.callback = guarded_change_state


def exit_soon(node: LifecycleNode) -> None:
    """End ``node``'s context :data:`EXIT_AFTER_S` seconds from now (``shutdown``'s answer
    has gone out by then): the executor returns and the process exits with status 0."""

    def end() -> None:
        node.destroy_timer(timer)
        rclpy.try_shutdown(context=node.context)

    timer = node.create_timer(EXIT_AFTER_S, end)
