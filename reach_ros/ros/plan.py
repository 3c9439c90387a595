"""Nominal closed-loop plans under a table's time-varying policy (what ``get_plan`` returns).

The policy is the table's optimal ``policy``, or with ``robust=True`` its ``policy_robust``
(tables with sound bounds, docs/bounds.md; ``get_plan`` under ``plan.policy: robust``).

From a start state x_0 with horizon h (steps remaining), the plan applies the table's optimal
action mu_{N-h}(x_0), moves by the noise-free dynamics x_1 = f(x_0, u, w = 0), applies
mu_{N-h+1}(x_1), and so on. It stops after h steps, on entering a cell where the problem's
value is fixed (the target, or outside the safe set: the problem's "continue" set ends), on
leaving the grid, or where no action matters (policy -1); :data:`STOP_REASONS` names each
case and :meth:`Planner.plan_with_reason` returns which one ended a plan. Each point carries
the yaw of the action applied there; the last point carries the yaw it was reached with, and a
point where no action is applied and that was not reached by one carries None.

On an (x, y, yaw) table (a unicycle, issue 10) the state is the pose: the start's yaw picks its
yaw bin (any finite yaw wraps, :func:`wrap_yaw`; bin k covers [-pi + k d, -pi + (k + 1) d)),
each step moves along the exact arc of the chosen (speed, turn rate) with noise zero
(``system.next_state``), and every point carries the robot's yaw (the start's own, then the
arc's end), not an action's.

Coordinates may be any float: the cell lookup compares the scaled offset with the grid's
extent before converting it to an integer, so huge, infinite or NaN coordinates are simply off
the grid (``math.floor`` of an infinite offset would raise OverflowError).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.chunked import ChunkedTable
from ..core.grid import reduce_turns
from ..core.motion import path_clear, segment_cells_2d
from ..core.problems import Problem
from ..core.systems import System
from ..core.tables import ValueTable

PlanPoint = tuple[float, float, float | None]

#: why a plan ended, by code (the codes are what :meth:`Planner.plan_with_reason` returns)
STOP_REASONS = {
    "horizon": "the horizon was reached (every step of it planned)",
    "target": "entered the target set (the value is fixed there)",
    "unsafe": "left the safe set (the value is fixed there)",
    "off_grid": "left the grid",
    "no_action": "no action matters here (policy -1: every action is equally good)",
    "blocked": "the next nominal motion would cross an (inflated) obstacle or leave the safe "
               "set (swept semantics): the plan stops before it, at the last pose",
}


def wrap_yaw(yaw: float) -> float:
    """A finite ``yaw`` (radians, any magnitude) as the same heading: as is within
    :data:`~reach_ros.core.grid.DIRECT_ANGLE` (the bin formula is accurate there: its
    round-off is below 1e-13 rad), beyond it reduced exactly through sin and cos
    (:func:`~reach_ros.core.grid.reduce_turns`, the rule the grid's own lookups use). Raises
    ValueError for a NaN or infinite yaw.
    """
    if not math.isfinite(yaw):
        raise ValueError(f"yaw {yaw} is not finite")
    return float(reduce_turns(yaw))


def bin_of(yaw: float, origin: float, width: float, n: int) -> int:
    """The bin of a finite ``yaw`` on a periodic axis of ``n`` bins of ``width`` from
    ``origin`` (any finite value wraps, :func:`wrap_yaw`; an integer floor, so no round-off
    can give bin n). Raises ValueError for a NaN or infinite yaw."""
    return math.floor((wrap_yaw(yaw) - origin) / width) % n


class PlanError(ValueError):
    """The start cannot be planned from (off the grid, in a wall, bad horizon); says why."""


class Planner:
    """Plans for one table; holds flat lookups so that a plan is a few list/array reads."""

    def __init__(self, table: ValueTable, system: System, yaw_actions: bool,
                 robust: bool = False):
        """``robust``: follow ``table.policy_robust`` (the policy the certified V_low is for,
        docs/bounds.md) instead of the nominal ``table.policy``."""
        grid = table.grid
        self.heading = grid.ndim == 3 and grid.periodic == (False, False, True)
        if grid.ndim != 2 and not self.heading:
            raise ValueError(f"plans need an (x, y) or (x, y, yaw) grid, got {grid.ndim}-D")
        self._ox, self._oy = grid.origin[:2]
        self._rx, self._ry = grid.resolution[:2]
        self._nx, self._ny = grid.counts[:2]
        if self.heading:
            self._oyaw, self._ryaw, self._nyaw = grid.origin[2], grid.resolution[2], \
                grid.counts[2]
        self._n = table.horizon
        self._safe = table.safe_mask.ravel().tolist()
        cont = Problem(table.problem).sets(table.safe_mask, table.target_mask)[2]
        self._cont = cont.ravel().tolist()
        if isinstance(table, ChunkedTable):
            if robust:
                raise ValueError("the table has no robust policy (a chunked table holds none)")
            self._action = table.policy_entry  # one chunk read per (stage, chunk), cached
        else:
            policy = table.policy_robust if robust else table.policy
            if policy is None:
                raise ValueError("the table has no robust policy (bounds.mode none)")
            flat = policy.reshape(self._n, -1)
            self._action = lambda k, c: int(flat[k, c])
        self._yaw = table.actions[:, 0].tolist() if yaw_actions else None
        self._system = system
        m = system.n_actions
        if system.translation_invariant:
            zero = np.zeros((m, system.state_dim))
            disp = system.next_state(zero, system.actions, np.zeros((m, system.noise_dim)))
            self._disp: list[tuple[float, float]] | None = [(float(d[0]), float(d[1]))
                                                           for d in disp]
        else:
            self._disp = None
        safety = table.metadata.get("safety", {})
        self._swept = safety.get("path") == "swept"
        self._substeps = int(safety.get("substeps", 1))
        # swept checks run on the (x, y) plane: a cell is traversable where it is safe at
        # every yaw (obstacles are planar, so the same in every bin)
        self._grid = grid.planar()
        self._planar_safe = (table.safe_mask.all(axis=0) if self.heading
                             else table.safe_mask).ravel().tolist()

    @property
    def horizon(self) -> int:
        return self._n

    def cell(self, x: float, y: float, yaw: float | None = None) -> int:
        """Flat cell index of (x, y) (and, on a heading table, of the finite ``yaw``'s bin),
        -1 off the grid (or not finite)."""
        fx = (x - self._ox) / self._rx
        fy = (y - self._oy) / self._ry
        # compared as floats first: NaN fails both tests, and no infinity reaches int()
        if 0.0 <= fx < self._nx and 0.0 <= fy < self._ny:
            c = min(int(fy), self._ny - 1) * self._nx + min(int(fx), self._nx - 1)
            if self.heading:
                c += self.yaw_bin(yaw) * self._nx * self._ny
            return c
        return -1

    def yaw_bin(self, yaw: float) -> int:
        """The bin of a finite yaw (radians, wrapped) on a heading table."""
        return bin_of(yaw, self._oyaw, self._ryaw, self._nyaw)

    def _step(self, x: float, y: float, yaw: float | None, a: int
              ) -> tuple[float, float, float | None]:
        if self._disp is not None:
            dx, dy = self._disp[a]
            return x + dx, y + dy, yaw
        system = self._system
        state = [x, y] if yaw is None else [x, y, yaw]
        nxt = system.next_state(np.array([state]), system.actions[a : a + 1],
                                np.zeros((1, system.noise_dim)))
        return float(nxt[0, 0]), float(nxt[0, 1]), None if yaw is None else float(nxt[0, 2])

    def _motion_clear(self, x: float, y: float, yaw: float | None, a: int, nx: float,
                      ny: float) -> bool:
        """Swept semantics: the nominal motion from (x, y) under action a meets only safe
        cells (the exact segment for straight motions, else ``system.path``'s polyline; on a
        heading table its (x, y) trace)."""
        if self._system.straight_motion:
            cells = segment_cells_2d(self._grid, x, y, nx, ny)
            return all(c >= 0 and self._planar_safe[c] for c in cells)
        system = self._system
        state = [x, y] if yaw is None else [x, y, yaw]
        states = system.path(np.array([state]), system.actions[a : a + 1],
                             np.zeros((1, system.noise_dim)), self._substeps)
        safe = np.reshape(self._planar_safe, self._grid.shape)
        return bool(path_clear(self._grid, safe, states[..., :2])[0])

    def check_start(self, x: float, y: float, yaw: float | None = None) -> int:
        """The start's cell, or :class:`PlanError` if it is not finite, off the grid or unsafe
        (a heading table needs the start's finite ``yaw``)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PlanError(f"start ({x}, {y}) is not finite")
        if self.heading and (yaw is None or not math.isfinite(yaw)):
            raise PlanError(f"start yaw {yaw} is not finite (an (x, y, yaw) table needs one)")
        c = self.cell(x, y, yaw)
        if c < 0:
            raise PlanError(
                f"start ({x:g}, {y:g}) is off the grid [{self._ox:g}, "
                f"{self._ox + self._nx * self._rx:g}) x [{self._oy:g}, "
                f"{self._oy + self._ny * self._ry:g})"
            )
        if not self._safe[c]:
            raise PlanError(f"start ({x:g}, {y:g}) is inside a wall (outside the safe set)")
        return c

    def plan(self, x: float, y: float, horizon: int,
             yaw: float | None = None) -> list[PlanPoint]:
        """The nominal plan from (x, y) (and ``yaw`` on a heading table) with ``horizon``
        steps remaining (module docstring)."""
        return self.plan_with_reason(x, y, horizon, yaw)[0]

    def plan_with_reason(self, x: float, y: float, horizon: int,
                         yaw: float | None = None) -> tuple[list[PlanPoint], str]:
        """The plan and why it ended: a key of :data:`STOP_REASONS`."""
        if not 0 <= horizon <= self._n:
            raise PlanError(f"horizon must be in [0, {self._n}], got {horizon}")
        c = self.check_start(x, y, yaw)
        if not self.heading:
            yaw = None
        points: list[list] = [[x, y, yaw]]
        h = horizon
        reason = "horizon"
        while h > 0:
            if not self._cont[c]:
                reason = "unsafe" if not self._safe[c] else "target"
                break
            a = self._action(self._n - h, c)
            if a < 0:
                reason = "no_action"
                break
            if self._yaw is not None:
                points[-1][2] = self._yaw[a]
            nx, ny, nyaw = self._step(x, y, yaw, a)
            if self._swept and not self._motion_clear(x, y, yaw, a, nx, ny):
                reason = "blocked"
                break
            x, y, yaw = nx, ny, nyaw
            points.append([x, y, self._yaw[a] if self._yaw is not None else yaw])
            h -= 1
            c = self.cell(x, y, yaw)
            if c < 0:
                reason = "off_grid"
                break
        if h == 0 and reason == "horizon" and c >= 0 and not self._cont[c] and len(points) > 1:
            reason = "unsafe" if not self._safe[c] else "target"
        return [(p[0], p[1], p[2]) for p in points], reason
