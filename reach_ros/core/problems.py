"""The six problems (docs/design.md, "What the product is") as (final, ones, continue) cell sets.

Every problem's DP recursion has the form (paper section 3)

    V_N = 1_final,    V_k = 1_ones + 1_continue * opt_u  sum_c' T(c' | c, u) V_{k+1}(c')

* invariance (safe set A):      final = A, ones = {},  continue = A
* reach (target T):             final = T, ones = T,   continue = not T
* reach-avoid (A, T):           final = T, ones = T,   continue = A minus T

with opt = max or min. Mass leaving the grid contributes 0 (it leaves A and never reaches T).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PROBLEMS", "Problem", "as_problem", "check_horizon", "problem_sets"]

PROBLEMS = (
    "invariance_max",
    "invariance_min",
    "reach_max",
    "reach_min",
    "reach_avoid_max",
    "reach_avoid_min",
)


@dataclass(frozen=True)
class Problem:
    """A problem name split into its kind (``invariance``/``reach``/``reach_avoid``) and sense."""

    name: str

    def __post_init__(self) -> None:
        if self.name not in PROBLEMS:
            raise ValueError(
                f"unknown problem {self.name!r}; expected one of {', '.join(PROBLEMS)}"
            )

    @property
    def kind(self) -> str:
        return self.name.rsplit("_", 1)[0]

    @property
    def sense(self) -> str:
        return self.name.rsplit("_", 1)[1]

    @property
    def maximise(self) -> bool:
        return self.sense == "max"

    @property
    def uses_safe_set(self) -> bool:
        """Whether A enters the problem (all but the pure reach problems)."""
        return self.kind != "reach"

    def sets(
        self, safe_mask: np.ndarray, target_mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boolean ``(final, ones, continue)`` arrays for this problem."""
        safe = np.asarray(safe_mask, bool)
        target = np.asarray(target_mask, bool)
        if safe.shape != target.shape:
            raise ValueError(f"safe mask {safe.shape} and target mask {target.shape} differ")
        if self.kind == "invariance":
            return safe.copy(), np.zeros_like(safe), safe.copy()
        if self.kind == "reach":
            return target.copy(), target.copy(), ~target
        return target.copy(), target.copy(), safe & ~target


def as_problem(problem: str | Problem) -> Problem:
    """``problem`` as a :class:`Problem` (a name is checked against :data:`PROBLEMS`).

    Parameters
    ----------
    problem : str or Problem
        A problem name or a :class:`Problem`.

    Returns
    -------
    Problem
        The problem.
    """
    return problem if isinstance(problem, Problem) else Problem(problem)


def check_horizon(horizon: int) -> int:
    """The horizon N as an int; ``ValueError`` unless a non-negative integer (not a bool).

    Parameters
    ----------
    horizon : int
        N, the number of steps.

    Returns
    -------
    int
        N.
    """
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer, float)) or \
            int(horizon) != horizon or horizon < 0:
        raise ValueError(f"horizon must be a non-negative integer, got {horizon!r}")
    return int(horizon)


def problem_sets(
    problem: Problem, shape: tuple[int, ...], safe_mask: np.ndarray, target_mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The masks reshaped to the grid and the problem's ``(final, ones, continue)`` sets.

    Parameters
    ----------
    problem : Problem
        The problem.
    shape : tuple of int
        The grid's array shape.
    safe_mask, target_mask : numpy.ndarray
        Boolean A and T with ``prod(shape)`` entries.

    Returns
    -------
    tuple
        ``(safe, target, (final, ones, cont))``, all boolean and shaped ``shape``.
    """
    try:
        safe = np.asarray(safe_mask, bool).reshape(shape)
        target = np.asarray(target_mask, bool).reshape(shape)
    except ValueError as exc:
        raise ValueError(f"masks do not match the kernel's grid {shape}: {exc}") from None
    return safe, target, problem.sets(safe, target)
