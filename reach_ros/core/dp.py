"""Dynamic programming for the six problems on a gridded kernel (paper section 3, eqs. (3)-(6)).

:func:`dp_step` is the pure Bellman step ``(V_{k+1}, sets, kernel) -> (V_k, Q_k)`` with no
hidden state, so that the same step can run on tiles, another array library or a distributed
engine (DESIGN.md section 5). :func:`solve_dp` runs it from k = N-1 down to 0 and reads the
time-varying policy off the Q-functions.

Tie-breaking rule for the policy (deterministic, and one that makes progress): at stage k the
candidates are the actions within ``tie_tol`` of the optimum of Q_k (against V_{k+1}). Among
them, first keep those that are best at the shorter horizons, by sum_{i>k} Q_i (the expected
V_{k+2} + ... + V_N of the successor; no extra expectation is needed, it is a running sum):
this prefers the action that attains the value sooner, e.g. stepping into the target instead
of waiting next to it; then
take the one that is best one step further from the horizon (against V_k, one more step to go:
far from the target, where every action has value 0, this is the action that heads towards
it); only if that still ties is the lowest index taken. The policy is -1 where no action
matters: outside the continue set (the value is fixed there) and where all actions tie at all
three stages.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .kernel import Kernel
from .problems import Problem
from .tables import ValueTable, base_metadata

ProgressFn = Callable[[int, int], None]


def dp_step(
    v_next: np.ndarray,
    ones: np.ndarray,
    cont: np.ndarray,
    kernel: Kernel,
    maximise: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """One Bellman step: returns ``V_k`` and ``Q_k`` (shape (m, *grid.shape)).

    ``V_k = 1_ones + 1_cont * clip(opt_u Q_k(u), 0, 1)`` with ``Q_k(u) = E[V_{k+1}(x') | x, u]``;
    the clip removes only floating-point round-off of the FFT path.
    """
    q = kernel.expectation(v_next)
    best = q.max(axis=0) if maximise else q.min(axis=0)
    return bellman_value(best, ones, cont), q


def bellman_value(best: np.ndarray, ones: np.ndarray, cont: np.ndarray) -> np.ndarray:
    """``1_ones + 1_cont * clip(best, 0, 1)`` given the optimum of Q over actions."""
    return np.where(ones, 1.0, np.where(cont, np.clip(best, 0.0, 1.0), 0.0))


def q_spread(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell max and min of a Q-function over actions."""
    return q.max(axis=0), q.min(axis=0)


def select_policy(
    q: np.ndarray,
    q_further: np.ndarray,
    cont: np.ndarray,
    maximise: bool,
    tie_tol: float,
    stats: tuple[np.ndarray, np.ndarray] | None = None,
    stats_further: tuple[np.ndarray, np.ndarray] | None = None,
    q_sooner: np.ndarray | None = None,
) -> np.ndarray:
    """Policy of one stage from its Q-function and its neighbours in time.

    ``q`` is Q_k (against V_{k+1}); ``q_sooner`` is sum_{i>k} Q_i (against V_{k+2} + ... +
    V_N, the shorter horizons; None at k = N-1) and ``q_further`` is Q_{k-1} (against V_k,
    one step more to go).
    See the module docstring for the rule; ``stats*`` are optional precomputed
    :func:`q_spread` results.
    """
    qmax, qmin = stats if stats is not None else q_spread(q)
    fmax, fmin = stats_further if stats_further is not None else q_spread(q_further)
    m = q.shape[0]
    flat_cont = np.asarray(cont).reshape(-1)
    indifferent = ((qmax - qmin <= tie_tol) & (fmax - fmin <= tie_tol)).reshape(-1) & flat_cont
    if q_sooner is not None and indifferent.any():
        # only cells tied at both neighbours need the (full-width) sooner spread
        cells = np.flatnonzero(indifferent)
        block = q_sooner.reshape(m, -1)[:, cells]
        indifferent[cells] = block.max(axis=0) - block.min(axis=0) <= tie_tol
    policy = np.full(q.shape[1:], -1, np.int16)
    live = np.flatnonzero(flat_cont & ~indifferent)
    if live.size == 0:
        return policy
    sign = 1.0 if maximise else -1.0

    def rows(arr: np.ndarray, cells: np.ndarray) -> np.ndarray:
        # (n, m), contiguous along actions: argmax over the last axis is fast
        return np.ascontiguousarray(sign * arr.reshape(m, -1)[:, cells].T)

    score = rows(q, live)
    best = score.argmax(axis=1)
    tied = score >= score.max(axis=1, keepdims=True) - tie_tol
    multi = np.flatnonzero(tied.sum(axis=1) > 1)
    if multi.size:
        cells = live[multi]
        tied_m = tied[multi]
        if q_sooner is not None:
            sooner = np.where(tied_m, rows(q_sooner, cells), -np.inf)
            tied_m &= sooner >= sooner.max(axis=1, keepdims=True) - tie_tol
        further = np.where(tied_m, rows(q_further, cells), -np.inf)
        best[multi] = further.argmax(axis=1)
    policy.reshape(-1)[live] = best
    return policy


def solve_dp(
    problem: str | Problem,
    kernel: Kernel,
    safe_mask: np.ndarray,
    target_mask: np.ndarray,
    horizon: int,
    actions: np.ndarray | None = None,
    metadata: dict | None = None,
    tie_tol: float = 1e-12,
    progress: ProgressFn | None = None,
) -> ValueTable:
    """Value tables ``V_0..V_N`` and policies ``mu_0..mu_{N-1}`` by dynamic programming."""
    prob = problem if isinstance(problem, Problem) else Problem(problem)
    if int(horizon) != horizon or horizon < 0:
        raise ValueError(f"horizon must be a non-negative integer, got {horizon}")
    horizon = int(horizon)
    grid = kernel.grid
    shape = grid.shape
    safe = np.asarray(safe_mask, bool).reshape(shape)
    target = np.asarray(target_mask, bool).reshape(shape)
    final, ones, cont = prob.sets(safe, target)
    values = np.empty((horizon + 1, *shape))
    policy = np.full((horizon, *shape), -1, np.int16)
    values[horizon] = final
    pending: tuple[int, np.ndarray, tuple[np.ndarray, np.ndarray]] | None = None
    sooner: np.ndarray | None = None  # sum of Q_i over the stages i after the pending one
    for k in range(horizon - 1, -1, -1):
        # dp_step, unrolled so that the max/min over actions is computed once per stage
        q = kernel.expectation(values[k + 1])
        stats = q_spread(q)
        values[k] = bellman_value(stats[0] if prob.maximise else stats[1], ones, cont)
        if pending is not None:
            j, q_j, stats_j = pending
            policy[j] = select_policy(q_j, q, cont, prob.maximise, tie_tol, stats_j, stats,
                                      sooner)
            sooner = q_j.copy() if sooner is None else np.add(sooner, q_j, out=sooner)
        pending = (k, q, stats)
        if progress is not None:
            progress(horizon - k, horizon)
    if pending is not None:
        j, q_j, stats_j = pending
        q_further = kernel.expectation(values[0])
        policy[j] = select_policy(q_j, q_further, cont, prob.maximise, tie_tol, stats_j, None,
                                  sooner)
    if actions is None:
        actions = np.arange(kernel.n_actions, dtype=float)[:, None]
    meta = base_metadata(grid, prob.name, horizon, method="dp")
    meta["kernel"] = kernel.to_dict()
    meta.update(metadata or {})
    return ValueTable(values, policy, np.asarray(actions, float), safe, target, meta)
