"""Monte-Carlo rollouts of the continuous system under a table's policy.

The state evolves by the system's own ``next_state`` (not the grid kernel); at each step the
action is the table's policy at the cell containing the current state, so the rollout measures
what the served policy achieves on the real, continuous dynamics. Success is judged with the
continuous regions when given (else with the grid masks at the containing cell), and only on
the grid: a target region beyond it counts as not reached, as for the DP. The success rate
comes with a Wilson score interval.

Under swept semantics (the table's ``metadata['safety']['path']``, or ``path``) every step's
motion (``system.path``) is checked along its length, at points at most ``path_spacing`` apart
on each chord: a motion that meets the unsafe set fails the rollout there, even when it lands
in a safe place. With ``path_spacing`` a few centimetres this stands for the continuous check
(a wall inflated by the robot's radius is missed only by a graze shallower than about
spacing^2 / (8 radius)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .problems import Problem
from .regions import Region
from .systems import System
from .tables import ValueTable

__all__ = ["RolloutResult", "rollout", "wilson_interval"]


@dataclass(frozen=True)
class RolloutResult:
    success_rate: np.ndarray  # (n_starts,)
    ci_low: np.ndarray
    ci_high: np.ndarray
    n_rollouts: int
    z: float


def wilson_interval(
    successes: np.ndarray, n: int, z: float = 1.96
) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval for a binomial proportion.

    Parameters
    ----------
    successes : numpy.ndarray
        Successes per start.
    n : int
        Trials per start.
    z : float
        Normal quantile of the confidence level (1.96: 95 %).

    Returns
    -------
    tuple of numpy.ndarray
        Lower and upper bounds, clipped to [0, 1].
    """
    p = np.asarray(successes, float) / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return np.clip(centre - half, 0, 1), np.clip(centre + half, 0, 1)


def _motion_safe(states: np.ndarray, in_safe, spacing: float,
                 measured: np.ndarray | None = None) -> np.ndarray:
    """True where every point of the polyline ``states`` (S + 1, n, d), sampled at most
    ``spacing`` apart on each chord, is safe (the end points included). ``measured`` selects
    the axes whose distance counts (default all; a periodic yaw is not a distance: the
    unicycle's safe set is planar, so its points are spaced in (x, y))."""
    ok = np.ones(states.shape[1], bool)
    axes = slice(None) if measured is None else measured
    for a, b in zip(states[:-1], states[1:]):
        length = np.linalg.norm((b - a)[:, axes], axis=1)
        pieces = int(np.ceil(np.max(length, initial=0.0) / spacing))
        for t in np.linspace(0.0, 1.0, max(pieces, 1) + 1)[1:]:
            live = np.flatnonzero(ok)
            if live.size == 0:
                return ok
            ok[live] = in_safe(a[live] + t * (b[live] - a[live]))
    return ok


def rollout(
    table: ValueTable,
    system: System,
    starts: np.ndarray,
    n_rollouts: int = 1000,
    seed: int = 0,
    safe_region: Region | None = None,
    target_region: Region | None = None,
    horizon: int | None = None,
    z: float = 1.96,
    path: str | None = None,
    path_spacing: float | None = None,
    substeps: int | None = None,
) -> RolloutResult:
    """Success rate of the policy from each start over ``horizon`` steps (default N).

    Vectorised over all rollouts; the only loop is over time steps. ``path`` (default: the
    table's semantics) ``swept`` checks each motion at points ``path_spacing`` apart (default
    a twentieth of the smallest cell side; distances leave periodic axes such as yaw out)
    through ``substeps`` states of ``system.path`` (default: the table's).

    Parameters
    ----------
    table : ValueTable
        The served table (its policy, grid, masks and metadata).
    system : System
        The continuous dynamics to roll out.
    starts : numpy.ndarray
        ``(n_starts, d)`` start states.
    n_rollouts : int
        Rollouts per start.
    seed : int
        Seed of the noise draws.
    safe_region, target_region : Region or None
        Continuous A and T (default: the table's masks at the containing cell).
    horizon : int or None
        Steps (default N).
    z : float
        Normal quantile of the Wilson interval.
    path : str or None
        ``"landing"`` or ``"swept"`` (default: the table's semantics).
    path_spacing : float or None
        Spacing of the swept check's points.
    substeps : int or None
        States of ``system.path`` per step (default: the table's).

    Returns
    -------
    RolloutResult
        Success rate per start with its Wilson interval.
    """
    prob = Problem(table.problem)
    grid = table.grid
    n_steps = table.horizon if horizon is None else int(horizon)
    safety = table.metadata.get("safety", {})
    path = path or safety.get("path", "landing")
    substeps = int(substeps or safety.get("substeps", 1))
    spacing = path_spacing or min(r for r, p in zip(grid.resolution, grid.periodic)
                                  if not p) / 20
    starts = np.asarray(starts, float).reshape(-1, grid.ndim)
    rng = np.random.default_rng(seed)
    x = np.repeat(starts, n_rollouts, axis=0)
    n = len(x)

    def in_safe(pts: np.ndarray) -> np.ndarray:
        idx = grid.cell_index(pts)
        on = idx >= 0
        if safe_region is not None:
            return on & safe_region.contains(pts)
        return on & table.safe_mask.reshape(-1)[np.maximum(idx, 0)]

    def in_target(pts: np.ndarray) -> np.ndarray:
        # only the grid exists for the table: a target beyond it is never reached (the DP
        # cannot see it, and a rollout must not count what the table did not plan for)
        idx = grid.cell_index(pts)
        on = idx >= 0
        if target_region is not None:
            return on & target_region.contains(pts)
        return on & table.target_mask.reshape(-1)[np.maximum(idx, 0)]

    alive = np.ones(n, bool)
    success = np.zeros(n, bool)
    for step in range(n_steps + 1):
        h = n_steps - step
        safe = in_safe(x)
        target = in_target(x) if prob.kind != "invariance" else np.zeros(n, bool)
        if h == 0:
            final = safe if prob.kind == "invariance" else target
            success |= alive & final
            break
        if prob.kind == "invariance":
            alive &= safe
        else:
            hit = alive & target
            success |= hit
            alive &= ~hit
            if prob.kind == "reach_avoid":
                alive &= safe
            else:
                alive &= grid.cell_index(x) >= 0
        if not alive.any():
            break
        live = np.flatnonzero(alive)
        a = table.action_index_at(x[live], h)
        a = np.where(a < 0, 0, a)
        w = system.sample_noise(rng, len(live))
        if path == "swept":
            states = system.path(x[live], system.actions[a], w, substeps)
            measured = np.flatnonzero(~np.asarray(grid.periodic))
            alive[live[~_motion_safe(states, in_safe, spacing, measured)]] = False
            x[live] = states[-1]
        else:
            x[live] = system.next_state(x[live], system.actions[a], w)
    succ = success.reshape(len(starts), n_rollouts).sum(axis=1)
    lo, hi = wilson_interval(succ, n_rollouts, z)
    return RolloutResult(succ / n_rollouts, lo, hi, n_rollouts, z)
