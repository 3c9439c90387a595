"""One problem on one gridded system, as every grid solver reads it, and the progress callback.

A :class:`ProblemInstance` is the problem, the kernel (on the grid the solver works on: the
whole grid, or the box of a crop), the safe and target masks on that grid and the horizon N,
checked once where it is made. :data:`Progress` is the one progress-callback type of every
solver: ``progress(done, total)`` after each stage.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..grid import Grid
from ..kernels import Kernel
from ..problems import Problem, as_problem, check_horizon

__all__ = ["Progress", "ProblemInstance"]

#: ``progress(done, total)``: called by a solver after each of its ``total`` stages
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class ProblemInstance:
    """The problem, kernel, masks and horizon a grid solver (DP, LP, blocked DP) needs.

    Attributes
    ----------
    problem : Problem
        One of the six problems.
    kernel : Kernel
        The transition kernel on :attr:`grid`.
    safe_mask, target_mask : numpy.ndarray
        Boolean masks of A and T, shaped ``grid.shape``.
    horizon : int
        N, the number of steps.
    """

    problem: Problem
    kernel: Kernel
    safe_mask: np.ndarray
    target_mask: np.ndarray
    horizon: int

    @classmethod
    def of(cls, problem: str | Problem, kernel: Kernel, safe_mask: np.ndarray,
           target_mask: np.ndarray, horizon: int) -> ProblemInstance:
        """The instance, its problem name, horizon and mask shapes checked.

        Parameters
        ----------
        problem : str or Problem
            The problem.
        kernel : Kernel
            The kernel.
        safe_mask, target_mask : numpy.ndarray
            Masks shaped like the kernel's grid.
        horizon : int
            N.

        Returns
        -------
        ProblemInstance
            The checked instance.

        Raises
        ------
        ValueError
            An unknown problem, a bad horizon or a mask of the wrong shape.
        """
        shape = kernel.grid.shape
        masks = []
        for name, mask in (("safe_mask", safe_mask), ("target_mask", target_mask)):
            arr = np.asarray(mask, bool)
            if arr.shape != shape:
                raise ValueError(f"{name} has shape {arr.shape}, expected the grid's {shape}")
            masks.append(arr)
        return cls(as_problem(problem), kernel, masks[0], masks[1], check_horizon(horizon))

    @property
    def grid(self) -> Grid:
        """The grid the instance lives on (the kernel's)."""
        return self.kernel.grid

    def sets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The problem's (final, ones, continue) sets on this instance's masks.

        Returns
        -------
        tuple of numpy.ndarray
            ``Problem.sets(safe_mask, target_mask)``.
        """
        return self.problem.sets(self.safe_mask, self.target_mask)
