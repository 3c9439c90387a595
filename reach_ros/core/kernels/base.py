"""The kernel interface, its constants and the checks every solver relies on.

A kernel holds, per action ``a``, the probabilities ``T(cell c' | c, a)`` (paper section 4.1)
as an operator on the grid: ``expectation(v) -> Q`` with ``Q[a] = sum_c' T(c' | c, a) v[c']``
shaped ``(m, *grid.shape)``, and ``matrices()`` with the per-action CSR matrices. Mass that
leaves the grid is dropped (rows may sum to less than one). :func:`validate_kernel` is the one
check every solver runs; the argument checks and the row hash here are shared by the builders.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..grid import Grid

__all__ = [
    "BACKENDS",
    "KERNEL_TOL",
    "Kernel",
    "KernelError",
    "PATH_SEMANTICS",
    "ROUNDOFF_FLOOR",
    "SPARSE_BACKEND_MAX_CELLS",
    "START_RULES",
    "SparseKernel",
    "validate_kernel",
]


#: expectations below this (absolute) are FFT round-off and are flushed to exactly 0
ROUNDOFF_FLOOR = 1e-14
#: grids up to this many cells apply a stencil kernel as a stacked CSR mat-vec
SPARSE_BACKEND_MAX_CELLS = 4096
#: path semantics: the motion must stay in traversable cells (swept), or only x' counts
PATH_SEMANTICS = ("swept", "landing")
#: where a transition starts inside its cell: uniform over the cell, or the paper's centre
START_RULES = ("cell", "centre")
#: how a :class:`StencilKernel` applies its stencil
BACKENDS = ("auto", "fft", "sparse")
#: tolerance of the kernel checks (row sums at most one, entries non-negative)
KERNEL_TOL = 1e-9


class KernelError(ValueError):
    """A kernel is malformed: wrong shapes, NaN, negative entries or rows summing above one."""


def positive_int(name: str, value: int) -> int:
    """``value`` as an int, or ValueError naming ``name`` where it is not a positive integer."""
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def check_entries(data: np.ndarray, what: str) -> None:
    """Raise :class:`KernelError` for non-finite or negative transition probabilities."""
    if not np.all(np.isfinite(data)):
        raise KernelError(f"malformed kernel: {what} contains NaN or infinity")
    if data.size and data.min() < -KERNEL_TOL:
        raise KernelError(f"malformed kernel: {what} has a negative transition probability "
                          f"{data.min():g}")


def _check_matrices(kernel: Kernel) -> None:
    """The per-action CSR check: shapes, entries and row sums of ``kernel.matrices()``."""
    n = kernel.grid.n_cells
    mats = kernel.matrices()
    if len(mats) != kernel.n_actions or kernel.n_actions < 1:
        raise KernelError(f"malformed kernel: {len(mats)} matrices for {kernel.n_actions} "
                          "actions")
    for a, m in enumerate(mats):
        if m.shape != (n, n):
            raise KernelError(f"malformed kernel: matrix {a} has shape {m.shape}, expected "
                              f"{(n, n)}")
    stacked = kernel.stacked()
    check_entries(stacked.data, "the transition matrix")
    sums = np.asarray(stacked.sum(axis=1)).reshape(-1)
    if sums.size and sums.max() > 1.0 + KERNEL_TOL:
        worst = int(sums.argmax())
        raise KernelError(
            f"malformed kernel: row {worst % n} of action {worst // n} sums to {sums.max():.6g} "
            "> 1 (a stochastic kernel's rows sum to at most one)"
        )


def validate_kernel(kernel: Kernel) -> Kernel:
    """Check ``kernel`` once (the result is remembered on it); the same check for every solver.

    Parameters
    ----------
    kernel : Kernel
        The transition kernel a solver is about to use.

    Returns
    -------
    Kernel
        ``kernel`` itself, after :meth:`Kernel.validate` passed.

    Raises
    ------
    KernelError
        Wrong shapes, NaN or infinite or negative probabilities, or a row that sums above one.
    """
    if not getattr(kernel, "_validated", False):
        kernel.validate()
        kernel._validated = True
    return kernel


class Kernel:
    """Per-action transition operator on a grid."""

    grid: Grid
    n_actions: int
    method: str
    info: dict
    #: path semantics the kernel was built with (``landing`` or ``swept``)
    path: str = "landing"

    def expectation(self, values: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def matrices(self) -> list[sp.csr_matrix]:  # pragma: no cover - abstract
        raise NotImplementedError

    def stacked(self) -> sp.csr_matrix:
        """All actions stacked: row ``a * n_cells + c`` is the row of cell c under action a."""
        if getattr(self, "_stacked", None) is None:
            self._stacked = sp.vstack(self.matrices(), format="csr")
        return self._stacked

    def validate(self) -> None:
        """Raise :class:`KernelError` unless every row is a sub-probability vector."""
        _check_matrices(self)

    def to_dict(self) -> dict:
        return {"method": self.method, "n_actions": self.n_actions, **self.info}


class SparseKernel(Kernel):
    """A kernel stored as one CSR matrix per action, applied as one stacked sparse mat-vec."""

    def __init__(self, grid: Grid, matrices: list[sp.csr_matrix], method: str, info: dict):
        n = grid.n_cells
        for a, m in enumerate(matrices):
            if m.shape != (n, n):
                raise ValueError(f"kernel matrix {a} has shape {m.shape}, expected {(n, n)}")
        self.grid = grid
        self._matrices = [sp.csr_matrix(m) for m in matrices]
        self.n_actions = len(matrices)
        self.method = method
        self.info = dict(info)
        self._stacked = None

    def matrices(self) -> list[sp.csr_matrix]:
        return self._matrices

    def expectation(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values, float).reshape(self.grid.n_cells)
        return (self.stacked() @ v).reshape((self.n_actions, *self.grid.shape))


def unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(rows, axis=0, return_inverse=True)`` by a 64-bit row hash (much faster on
    many short rows); every row is compared with its class's representative, and a collision
    falls back to the exact sort."""
    coeff = np.random.default_rng(12345).integers(1, 2**63, rows.shape[1], dtype=np.uint64) | 1
    with np.errstate(over="ignore"):
        h = (rows.astype(np.uint64) * coeff).sum(axis=1)
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if np.array_equal(rows[first][inverse], rows):
        return rows[first], inverse
    uniq, inverse = np.unique(rows, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)


def check_start(start: str) -> None:
    """ValueError unless ``start`` is one of :data:`START_RULES`."""
    if start not in START_RULES:
        raise ValueError(f"start must be one of {START_RULES}, got {start!r}")


def check_path(path: str, traversable: np.ndarray | None, grid: Grid) -> None:
    """ValueError unless ``path`` is a path semantics and a swept kernel has a grid-shaped
    ``traversable`` mask."""
    if path not in PATH_SEMANTICS:
        raise ValueError(f"path must be one of {PATH_SEMANTICS}, got {path!r}")
    if path == "swept":
        if traversable is None:
            raise ValueError("a swept kernel needs the traversable mask (the gridded safe set)")
        if np.shape(traversable) != grid.shape:
            raise ValueError(f"traversable mask has shape {np.shape(traversable)}, "
                             f"expected {grid.shape}")
