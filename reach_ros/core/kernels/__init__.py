"""Transition kernels of the gridded system, one operator per action (paper section 4.1).

Row ``c`` of action ``a`` holds the probabilities ``T(cell c' | centre of c, a)``; mass that
leaves the grid is dropped, so rows may sum to less than one. The family:

* :mod:`.base` - the :class:`Kernel` interface, :class:`SparseKernel`, the constants and the
  one check every solver runs (:func:`validate_kernel`);
* :mod:`.stencil` - :class:`StencilKernel`, one stencil per action shared by every cell
  (translation-invariant dynamics), applied by FFT or a stacked CSR mat-vec;
* :mod:`.swept` - :class:`SweptStencilKernel`, swept-path semantics on a map: the landing
  stencil minus the mass of the motions that cross an untraversable cell;
* :mod:`.sampled` - Monte Carlo builders: :func:`stencil_kernel` (draws per action) and
  :func:`monte_carlo_kernel` (draws per state-action pair, the paper's);
* :mod:`.quadrature` - the heading robot's kernel integrated exactly over its heading noise;
* :mod:`.heading` - :class:`HeadingStencilKernel`, one stencil per yaw bin on (x, y, yaw) grids;
* :mod:`.build` - :func:`build_kernel`, the one dispatcher from a method name to a builder.

Path semantics (``path``): under ``landing`` (the paper's) a transition's mass goes to the cell
of x'; under ``swept`` only if the motion from x to x' passes through traversable cells alone
(:mod:`reach_ros.core.motion`). This package exports the public names of its modules.
"""

from .base import (
    BACKENDS,
    KERNEL_TOL,
    PATH_SEMANTICS,
    ROUNDOFF_FLOOR,
    SPARSE_BACKEND_MAX_CELLS,
    START_RULES,
    Kernel,
    KernelError,
    SparseKernel,
    validate_kernel,
)
from .build import KERNEL_METHODS, build_kernel
from .heading import HeadingStencilKernel, heading_stencil_kernel, planar_mask
from .quadrature import quadrature_kernel
from .sampled import monte_carlo_kernel, stencil_kernel
from .stencil import StencilKernel
from .swept import MotionStencil, SweptStencilKernel, swept_matrix

__all__ = [
    "BACKENDS",
    "KERNEL_METHODS",
    "KERNEL_TOL",
    "PATH_SEMANTICS",
    "ROUNDOFF_FLOOR",
    "SPARSE_BACKEND_MAX_CELLS",
    "START_RULES",
    "HeadingStencilKernel",
    "Kernel",
    "KernelError",
    "MotionStencil",
    "SparseKernel",
    "StencilKernel",
    "SweptStencilKernel",
    "build_kernel",
    "heading_stencil_kernel",
    "monte_carlo_kernel",
    "planar_mask",
    "quadrature_kernel",
    "stencil_kernel",
    "swept_matrix",
    "validate_kernel",
]
