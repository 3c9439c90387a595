"""Dynamic programming for the six problems on a gridded kernel (paper section 3, eqs. (3)-(6)).

:func:`dp_step` is the pure Bellman step ``(V_{k+1}, sets, kernel) -> (V_k, Q_k)`` with no
hidden state, so that the same step can run on tiles, another array library or a distributed
engine (docs/design.md, "Performance shape"). :func:`solve_dp` is a loop over it from
k = N-1 down to 0, and a separate policy pass (:class:`.policy.PolicyPass`, the
one tie-breaking rule of every solver) reads the time-varying policy off the Q-functions as
they stream by.
"""

from __future__ import annotations

import numpy as np

from ..kernels import Kernel, validate_kernel
from ..tables import ValueTable, base_metadata
from .instance import ProblemInstance, Progress
from .policy import PolicyPass

__all__ = ["bellman_value", "dp_step", "solve_dp"]


def bellman_value(best: np.ndarray, ones: np.ndarray, cont: np.ndarray) -> np.ndarray:
    """``1_ones + 1_cont * clip(best, 0, 1)`` given the optimum of Q over actions.

    Parameters
    ----------
    best : numpy.ndarray
        max (or min) over actions of Q_k, grid-shaped.
    ones, cont : numpy.ndarray
        Boolean sets of the problem (:meth:`reach_ros.core.problems.Problem.sets`).

    Returns
    -------
    numpy.ndarray
        V_k, grid-shaped. The clip removes only floating-point round-off of the FFT path: a
        validated kernel keeps every expectation in [0, 1].
    """
    return np.where(ones, 1.0, np.where(cont, np.clip(best, 0.0, 1.0), 0.0))


def dp_step(
    v_next: np.ndarray,
    ones: np.ndarray,
    cont: np.ndarray,
    kernel: Kernel,
    maximise: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """One Bellman step, a pure function.

    Parameters
    ----------
    v_next : numpy.ndarray
        V_{k+1}, grid-shaped.
    ones, cont : numpy.ndarray
        Boolean sets of the problem (V = 1 on ``ones``; the optimum is taken on ``cont``).
    kernel : Kernel
        The transition kernel.
    maximise : bool
        True for the max-problems, False for the min-problems.

    Returns
    -------
    tuple of numpy.ndarray
        ``(V_k, Q_k)`` with ``Q_k(u) = E[V_{k+1}(x') | x, u]`` shaped ``(m, *grid.shape)`` and
        ``V_k = 1_ones + 1_cont * clip(opt_u Q_k(u), 0, 1)``.
    """
    q = kernel.expectation(v_next)
    best = q.max(axis=0) if maximise else q.min(axis=0)
    return bellman_value(best, ones, cont), q


def solve_dp(
    instance: ProblemInstance,
    actions: np.ndarray | None = None,
    metadata: dict | None = None,
    tie_tol: float = 1e-12,
    progress: Progress | None = None,
) -> ValueTable:
    """Value tables V_0..V_N and policies mu_0..mu_{N-1} by dynamic programming.

    Parameters
    ----------
    instance : ProblemInstance
        The problem, the kernel on the grid (validated first, :func:`validate_kernel`), the
        masks of A and T over the kernel's grid and the horizon N.
    actions : numpy.ndarray or None
        The action list stored in the table (default: the action indices).
    metadata : dict or None
        Extra metadata merged into the table's.
    tie_tol : float
        Tie tolerance of the policy rule (:mod:`reach_ros.core.solvers.policy`).
    progress : callable or None
        ``progress(done, total)`` after each stage.

    Returns
    -------
    ValueTable
        Values ``(N + 1, *grid.shape)``, policies ``(N, *grid.shape)``, method ``"dp"``.

    Raises
    ------
    ValueError
        A bad problem name, horizon or mask shape; :class:`reach_ros.core.kernels.KernelError`
        for a malformed kernel.
    """
    prob, kernel, horizon = instance.problem, instance.kernel, instance.horizon
    validate_kernel(kernel)
    grid = kernel.grid
    safe, target = instance.safe_mask, instance.target_mask
    final, ones, cont = instance.sets()
    values = np.empty((horizon + 1, *grid.shape))
    values[horizon] = final
    policies = PolicyPass(horizon, cont, prob.maximise, tie_tol)
    for k in range(horizon - 1, -1, -1):
        values[k], q = dp_step(values[k + 1], ones, cont, kernel, prob.maximise)
        policies.push(q)
        if progress is not None:
            progress(horizon - k, horizon)
    policy = policies.finish(kernel.expectation(values[0]) if horizon else None)
    if actions is None:
        actions = np.arange(kernel.n_actions, dtype=float)[:, None]
    meta = base_metadata(grid, prob.name, horizon, method="dp")
    meta["kernel"] = kernel.to_dict()
    meta.update(metadata or {})
    return ValueTable(values, policy, np.asarray(actions, float), safe, target, meta)
