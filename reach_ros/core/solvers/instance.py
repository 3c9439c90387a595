"""One problem on one system, as every solver reads it, and the progress callback.

A :class:`ProblemInstance` is the problem, the kernel (on the grid the solver works on: the
whole grid, or the box of a crop), the safe and target masks on that grid and the horizon N,
checked once where it is made: what the grid solvers (DP, LP, blocked DP) take. A
:class:`ContinuousInstance` is the same problem before gridding (the system, the continuous
safe set and target, the grid the table is served on, N): what the solvers that read the
dynamics and the regions themselves take (the RBF LP approximation, the sound bounds).
:data:`Progress` is the one progress-callback type of every solver: ``progress(done,
total)`` after each stage.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..grid import Grid
from ..kernels import Kernel
from ..problems import Problem, as_problem, check_horizon
from ..regions import Region
from ..systems.base import System

__all__ = ["ContinuousInstance", "Progress", "ProblemInstance"]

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
            Boolean A and T over the kernel's grid: its shape, or its cells in order.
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
            if arr.size != kernel.grid.n_cells:
                raise ValueError(
                    f"{name} has shape {arr.shape}: the masks do not match the "
                    f"kernel's grid {shape}"
                )
            masks.append(arr.reshape(shape))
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


@dataclass(frozen=True)
class ContinuousInstance:
    """The problem, system, regions, grid and horizon a continuous-state solver needs (the RBF
    LP approximation, the sound bounds): the problem before a kernel grids it.

    Attributes
    ----------
    problem : Problem
        One of the six problems.
    system : System
        The sampled stochastic system.
    safe_region, target_region : Region
        A and T as continuous regions.
    grid : Grid
        The grid the table is evaluated or bounded on.
    horizon : int
        N, the number of steps.
    """

    problem: Problem
    system: System
    safe_region: Region
    target_region: Region
    grid: Grid
    horizon: int

    @classmethod
    def of(
        cls,
        problem: str | Problem,
        system: System,
        safe_region: Region,
        target_region: Region,
        grid: Grid,
        horizon: int,
    ) -> ContinuousInstance:
        """The instance, its problem name and horizon checked.

        Parameters
        ----------
        problem : str or Problem
            The problem.
        system : System
            The dynamics.
        safe_region, target_region : Region
            A and T.
        grid : Grid
            The table's grid.
        horizon : int
            N.

        Returns
        -------
        ContinuousInstance
            The checked instance.

        Raises
        ------
        ValueError
            An unknown problem or a bad horizon.
        """
        return cls(
            as_problem(problem), system, safe_region, target_region, grid, check_horizon(horizon)
        )
