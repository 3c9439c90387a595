"""ROS conventions at the edge of the core: REP 103 yaw and the actions tables publish.

The heading robot keeps the paper's heading theta (from +y, clockwise: x' = x + L sin theta,
y' = y + L cos theta) inside :mod:`reach_ros.core`; every table, topic and service speaks REP
103 yaw (from +x, counter-clockwise), yaw = pi/2 - theta (docs/design.md, "Conventions").
"""

from __future__ import annotations

import numpy as np

from .core.systems import System
from .core.tables import ActionUnits

__all__ = ["heading_to_yaw", "interface_actions", "yaw_to_heading"]


def heading_to_yaw(theta: np.ndarray) -> np.ndarray:
    """Paper heading (from +y, clockwise) to REP 103 yaw, wrapped to [-pi, pi)."""
    return np.mod(np.pi / 2 - np.asarray(theta, float) + np.pi, 2 * np.pi) - np.pi


def yaw_to_heading(yaw: np.ndarray) -> np.ndarray:
    """REP 103 yaw to the paper's heading, wrapped to [0, 2 pi)."""
    return np.mod(np.pi / 2 - np.asarray(yaw, float), 2 * np.pi)


def interface_actions(system: System) -> tuple[np.ndarray, ActionUnits]:
    """The action list as tables and ROS interfaces publish it, and its units.

    A system whose actions are headings (``capabilities.action_units`` yaw, the heading robot)
    has them converted from the paper's heading to yaw in radians; any other system's inputs
    are published as they are, shape (m, input dimension).
    """
    actions = np.asarray(system.actions, float).reshape(system.n_actions, -1)
    units = system.capabilities.action_units
    if units is ActionUnits.YAW_RAD:
        return heading_to_yaw(actions), units
    return actions, units
