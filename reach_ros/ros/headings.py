"""Serving (x, y, yaw) tables (issue 10): pose orientation -> yaw bin, 2-D views, arrows.

A heading table's arrays are ``(n_yaw, n_y, n_x)`` (docs/design.md, "Heading tables"); every
2-D answer of the node is one of these views of the V at a horizon:

* a **yaw slice**: the bin holding a yaw (``query_map``'s ``yaw=``, the markers'
  ``marker_yaw``); yaw wraps, bin k covers [-pi + k d, -pi + (k + 1) d), d = 2 pi / n_yaw;
* the **best heading**: the problem's own optimum over yaw as well (max over yaw for the
  ``_max`` problems, min for the ``_min`` ones): what the robot gets where it may pick its
  heading at the start;
* the **worst heading**: the other extreme (min over yaw for ``_max`` problems, max for
  ``_min``): what it gets whatever its heading.

A start pose's orientation is read as REP 103 yaw (CCW from +x) only when it is a unit
quaternion (norm within :data:`QUATERNION_TOL` of 1, finite) whose rotation is about z up to
:data:`TILT_TOL` (the angle between the body's z axis and the world's); its yaw is then the
heading of the body's x axis projected onto the plane. Anything else is refused with the reason
(:class:`~reach_ros.ros.plan.PlanError`).
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Quaternion

from ..core.grid import Grid
from ..core.problems import Problem
from ..core.systems import System
from ..core.tables import ValueTable
from .plan import PlanError, bin_of

__all__ = ["HEADINGS", "TILT_TOL", "arc_arrows", "heading_markers", "heading_view",
           "is_heading_grid", "pose_yaw", "yaw_bin"]

#: how far from 1 the norm of a start pose's quaternion may be
QUATERNION_TOL = 1e-3
#: the largest tilt (roll/pitch: angle between body z and world z) of a start pose, radians
TILT_TOL = 0.05
#: the reductions over yaw that a heading table's 2-D maps are made of
HEADINGS = ("best", "worst")


def is_heading_grid(grid: Grid) -> bool:
    """Whether ``grid`` is an (x, y, yaw) grid (third axis periodic)."""
    return grid.ndim == 3 and grid.periodic == (False, False, True)


def pose_yaw(q: Quaternion) -> float:
    """The REP 103 yaw of a start pose's orientation, in (-pi, pi] (module docstring).

    Raises :class:`PlanError` saying why for a quaternion that is not finite, not of unit norm
    (within :data:`QUATERNION_TOL`) or tilted by more than :data:`TILT_TOL` out of the plane.
    """
    parts = (q.x, q.y, q.z, q.w)
    if not all(math.isfinite(v) for v in parts):
        raise PlanError(f"start orientation {_shown(q)} is not finite")
    norm = math.sqrt(sum(v * v for v in parts))
    if abs(norm - 1.0) > QUATERNION_TOL:
        raise PlanError(f"start orientation {_shown(q)} is not a unit quaternion (norm "
                        f"{norm:.6g}; a yaw about z is x = y = 0, z = sin(yaw / 2), "
                        "w = cos(yaw / 2))")
    # body z axis in the world: its z component is 1 - 2 (x^2 + y^2) = cos(tilt)
    tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (q.x * q.x + q.y * q.y))))
    if tilt > TILT_TOL:
        raise PlanError(f"start orientation {_shown(q)} is tilted {tilt:.3g} rad out of the "
                        f"plane (roll/pitch); at most {TILT_TOL:g} rad is read as a yaw")
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _shown(q: Quaternion) -> str:
    return f"(x {q.x:.6g}, y {q.y:.6g}, z {q.z:.6g}, w {q.w:.6g})"


def yaw_bin(grid: Grid, yaw: float) -> int:
    """The yaw bin of a finite ``yaw`` (radians, any value: it wraps) on an (x, y, yaw) grid."""
    return bin_of(yaw, grid.origin[2], grid.resolution[2], grid.counts[2])


def heading_view(values: np.ndarray, grid: Grid, problem: str, yaw: float | None,
                 heading: str | None) -> np.ndarray:
    """The (n_y, n_x) view of a heading table's ``values`` (n_yaw, n_y, n_x): the slice of the
    bin of ``yaw``, or else the ``heading`` (``best`` / ``worst``) reduction over yaw."""
    if yaw is not None:
        return values[yaw_bin(grid, yaw)]
    if heading not in HEADINGS:
        raise ValueError(f"heading must be one of {HEADINGS} without a yaw, got {heading!r}")
    best = Problem(problem).maximise == (heading == "best")
    return values.max(axis=0) if best else values.min(axis=0)


def arc_arrows(system: System, grid: Grid, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Per action, the direction (yaw) and length of the arrow that shows its nominal motion
    from a cell centre at the centre of ``yaw``'s bin: from the start to the end of one step
    (noise zero). An action that does not move (speed 0) points along the heading it turns to."""
    k = yaw_bin(grid, yaw)
    centre = grid.origin[2] + (k + 0.5) * grid.resolution[2]
    m = system.n_actions
    start = np.tile([0.0, 0.0, centre], (m, 1))
    end = system.next_state(start, system.actions, np.zeros((m, system.noise_dim)))
    length = np.hypot(end[:, 0], end[:, 1])
    moved = np.arctan2(end[:, 1], end[:, 0])
    return np.where(length > 1e-9, moved, end[:, 2]), length


def heading_markers(table: ValueTable, system: System, horizon: int, yaw: float
                    ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
    """What ``policy_markers`` draws for a heading table at the bin of ``yaw``: the policy's
    action indices and the values of that slice (no policy at horizon 0: None), and per action
    the arrow's direction and length (:func:`arc_arrows`)."""
    grid = table.grid
    k = yaw_bin(grid, yaw)
    shade = table.values_at(horizon)[k]
    policy = table.policy_at(horizon)[k] if horizon >= 1 else None
    yaws, lengths = arc_arrows(system, grid, yaw)
    return policy, shade, yaws, lengths
