"""The one kernel dispatcher: the configured method and the system's invariances pick the builder.
"""

from __future__ import annotations

import numpy as np

from ..grid import Grid
from ..systems import System
from .base import Kernel
from .heading import heading_stencil_kernel
from .quadrature import quadrature_kernel
from .sampled import monte_carlo_kernel, stencil_kernel

__all__ = ["KERNEL_METHODS", "build_kernel"]


KERNEL_METHODS = ("auto", "stencil", "monte_carlo", "quadrature")


def build_kernel(
    system: System, grid: Grid, method: str = "auto", samples: int = 1000, seed: int = 0,
    path: str = "landing", traversable: np.ndarray | None = None, substeps: int = 1,
    start: str = "centre", start_points: int = 8,
) -> Kernel:
    """Build the kernel by ``method``; ``auto`` takes the stencil path where it applies.

    Systems invariant in (x, y) only (``planar_invariant``, the unicycle) take the per-yaw-bin
    stencil of :func:`reach_ros.core.kernels.heading.heading_stencil_kernel` for ``auto`` and
    ``stencil``.
    ``path`` is the path semantics (``landing`` or ``swept``); a swept kernel needs
    ``traversable``, the gridded safe set its motions must stay in. ``start`` says where in
    its cell a transition starts (``centre`` or uniform over the ``cell``); ``start_points``
    is the quadrature's midpoint rule per axis for ``cell``.

    Parameters
    ----------
    system : System
        The dynamics.
    grid : Grid
        The grid.
    method : str
        One of :data:`KERNEL_METHODS`.
    samples : int
        Monte Carlo draws (per action for the stencil, per pair for ``monte_carlo``).
    seed : int
        Seed of the draws.
    path : str
        Path semantics, ``"landing"`` or ``"swept"``.
    traversable : numpy.ndarray or None
        Grid-shaped gridded safe set; required for ``"swept"``.
    substeps : int
        States of ``system.path`` per step under ``"swept"``.
    start : str
        ``"centre"`` or ``"cell"``.
    start_points : int
        The quadrature's midpoint rule per axis for ``"cell"``.

    Returns
    -------
    Kernel
        The kernel.
    """
    if system.planar_invariant and method in ("auto", "stencil"):
        return heading_stencil_kernel(system, grid, samples, seed, path, traversable, substeps,
                                      start)
    if method == "auto":
        method = "stencil" if system.translation_invariant else "monte_carlo"
    if method == "stencil":
        return stencil_kernel(system, grid, samples, seed, path, traversable, substeps, start)
    if method == "monte_carlo":
        return monte_carlo_kernel(system, grid, samples, seed, path, traversable, substeps,
                                  start)
    if method == "quadrature":
        if method not in system.capabilities.kernel_methods:
            raise ValueError(f"the quadrature kernel is not available for "
                             f"{type(system).__name__} (its kernels: "
                             f"{', '.join(system.capabilities.kernel_methods)})")
        return quadrature_kernel(system, grid, path, traversable, start, start_points)
    raise ValueError(f"unknown kernel method {method!r}; expected one of {KERNEL_METHODS}")
