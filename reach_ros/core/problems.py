"""The six problems of DESIGN.md section 1 as (final, ones, continue) cell sets.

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
