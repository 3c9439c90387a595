"""Transition kernels of the gridded system, one sparse operator per action (paper section 4.1).

Row ``c`` of action ``a`` holds the probabilities ``T(cell c' | centre of c, a)``. Mass that
leaves the grid is dropped: leaving the grid counts as leaving the safe set, so rows may sum to
less than one. Three builders:

* :func:`monte_carlo_kernel` - the paper's method: ``samples`` draws per state-action pair,
  stored as one CSR matrix per action.
* :func:`stencil_kernel` - for translation-invariant dynamics on a uniform grid the kernel is
  one small stencil per action shared by every cell (``samples`` draws per action, common random
  numbers across cells); expectations are FFT convolutions.
* :func:`quadrature_kernel` - the heading robot's kernel integrated exactly over the Gaussian
  heading noise (the arcs of the step circle inside each cell, weighted by the normal CDF).

All three expose ``expectation(v) -> Q`` with ``Q[a] = sum_c' T(c' | c, a) v[c']`` shaped
``(m, *grid.shape)``, and ``matrices()`` with the per-action CSR matrices.

Path semantics (``path``): under ``landing`` (the paper's) a transition's mass goes to the cell
of x'; under ``swept`` it goes there only if the motion from x to x' passes through traversable
cells alone (:mod:`reach_ros.core.motion`), and is lost otherwise. The swept kernel depends on
the map, so it is no longer a pure stencil; for translation-invariant dynamics it is built as
:class:`SweptStencilKernel`: the landing stencil applied to ``1_trav * v`` minus a sparse
correction that holds, for the cells near untraversable ones, the mass of the motions that
would cross them (the samples or arcs of each action are grouped by landing offset and by the
set of cells they cross, and each set's clearance is a shifted AND of the traversable mask).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.sparse as sp
from scipy.special import ndtr

from .grid import Grid
from .motion import path_clear, path_offsets, segment_cells
from .systems import HeadingRobot, System

__all__ = [
    "BACKENDS",
    "KERNEL_METHODS",
    "KERNEL_TOL",
    "PATH_SEMANTICS",
    "ROUNDOFF_FLOOR",
    "SPARSE_BACKEND_MAX_CELLS",
    "START_RULES",
    "Kernel",
    "KernelError",
    "MotionStencil",
    "SparseKernel",
    "StencilKernel",
    "SweptStencilKernel",
    "build_kernel",
    "monte_carlo_kernel",
    "quadrature_kernel",
    "stencil_kernel",
    "swept_matrix",
    "validate_kernel",
]

#: expectations below this (absolute) are FFT round-off and are flushed to exactly 0
ROUNDOFF_FLOOR = 1e-14
#: grids up to this many cells apply a stencil kernel as a stacked CSR mat-vec
SPARSE_BACKEND_MAX_CELLS = 4096
_MAX_SAMPLES_PER_CHUNK = 1 << 24
#: swept kernels check every crossed cell of a sample: fewer samples per chunk
_MAX_SWEPT_SAMPLES_PER_CHUNK = 1 << 20
PATH_SEMANTICS = ("swept", "landing")
#: where a transition starts inside its cell: uniform over the cell, or the paper's centre
START_RULES = ("cell", "centre")
#: how a :class:`StencilKernel` applies its stencil
BACKENDS = ("auto", "fft", "sparse")
#: tolerance of the kernel checks (row sums at most one, entries non-negative)
KERNEL_TOL = 1e-9


class KernelError(ValueError):
    """A kernel is malformed: wrong shapes, NaN, negative entries or rows summing above one."""


def _positive_int(name: str, value: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _check_entries(data: np.ndarray, what: str) -> None:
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
    _check_entries(stacked.data, "the transition matrix")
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


class StencilKernel(Kernel):
    """A translation-invariant kernel: per action, offsets (in cells, state-axis order) and weights.

    ``expectation`` computes all actions' correlations with one forward FFT of ``v`` and one
    batched inverse FFT, zero-padded so that mass beyond the grid edge is lost, never wrapped.
    """

    def __init__(
        self,
        grid: Grid,
        offsets: list[np.ndarray],
        weights: list[np.ndarray],
        method: str,
        info: dict,
        tile_size: int = 256,
        tiles_per_batch: int = 1,
        backend: str = "auto",
    ):
        if len(offsets) != len(weights):
            raise ValueError("one weight vector per offset list is required")
        self.grid = grid
        self.n_actions = len(offsets)
        self.offsets = [np.asarray(o, np.int64).reshape(-1, grid.ndim) for o in offsets]
        self.weights = [np.asarray(w, float).reshape(-1) for w in weights]
        self.method = method
        self.info = dict(info)
        self._stacked = None
        allo = np.concatenate(self.offsets) if self.offsets else np.zeros((1, grid.ndim), int)
        if len(allo) == 0:
            allo = np.zeros((1, grid.ndim), int)
        # the window always holds offset 0, so that the halos are never negative (a stencil
        # that only drifts one way, e.g. a single action, is still correlated correctly)
        self._lo = np.minimum(allo.min(axis=0), 0)
        self._hi = np.maximum(allo.max(axis=0), 0)
        self.backend = backend
        self.tile_size = tile_size
        self.tiles_per_batch = tiles_per_batch
        self._plan: _FFTPlan | None = None

    @property
    def backend(self) -> str:
        """``auto`` (a stacked CSR mat-vec up to :data:`SPARSE_BACKEND_MAX_CELLS` cells, where
        it measured faster; FFT correlation on tiles beyond), ``fft`` or ``sparse``."""
        return self._backend

    @backend.setter
    def backend(self, value: str) -> None:
        if value not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {value!r}")
        self._backend = value

    @property
    def tile_size(self) -> int:
        """Largest tile side of the FFT path, in cells; changing it rebuilds the FFT plan."""
        return self._tile_size

    @tile_size.setter
    def tile_size(self, value: int) -> None:
        self._tile_size = _positive_int("tile_size", value)
        self._plan = None

    @property
    def tiles_per_batch(self) -> int:
        """Tiles transformed together by one batched FFT."""
        return self._tiles_per_batch

    @tiles_per_batch.setter
    def tiles_per_batch(self, value: int) -> None:
        self._tiles_per_batch = _positive_int("tiles_per_batch", value)

    def window(self) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest stencil offset per state axis, both including offset 0."""
        return self._lo.copy(), self._hi.copy()

    def fft_plan(self) -> _FFTPlan:
        """The FFT plan for the current ``tile_size`` (built on first use, then cached)."""
        if self._plan is None or self._plan.tile_size != self.tile_size:
            self._plan = _FFTPlan.build(self, self.tile_size)
        return self._plan

    def validate(self) -> None:
        """Raise :class:`KernelError` unless every action's stencil is sub-stochastic.

        A cell's row holds a subset of its action's stencil weights, so finite, non-negative
        weights that sum to at most one make every row a sub-probability vector.
        """
        for a, w in enumerate(self.weights):
            _check_entries(w, f"the stencil of action {a}")
            total = float(w.sum())
            if total > 1.0 + KERNEL_TOL:
                raise KernelError(f"malformed kernel: the stencil of action {a} sums to "
                                  f"{total:.6g} > 1 (a stochastic kernel's rows sum to at most "
                                  "one)")

    def expectation(self, values: np.ndarray) -> np.ndarray:
        """All actions' expectations by overlap-save FFT correlation on tiles with halos.

        The grid is cut into tiles of at most ``tile_size`` cells per axis; each tile reads a
        patch of ``v`` widened by the stencil's reach (zeros beyond the grid, so mass that
        leaves is lost). Tiles whose patch is identically zero are skipped: their expectation
        is exactly zero. Results below :data:`ROUNDOFF_FLOOR` are flushed to 0.
        """
        use_sparse = self.backend == "sparse" or (
            self.backend == "auto" and self.grid.n_cells <= SPARSE_BACKEND_MAX_CELLS
        )
        if use_sparse:
            v = np.asarray(values, float).reshape(self.grid.n_cells)
            return (self.stacked() @ v).reshape((self.n_actions, *self.grid.shape))
        plan = self.fft_plan()
        nd = self.grid.ndim
        v = np.asarray(values, float).reshape(self.grid.shape)
        vp = np.pad(v, list(zip(plan.pad_lo.tolist(), plan.pad_hi.tolist())))
        tile, patch = plan.tile, plan.patch
        starts = [np.asarray(t) * tile for t in np.ndindex(*plan.n_tiles)]
        active = []
        for st in starts:
            sl = tuple(slice(int(a), int(a + p)) for a, p in zip(st, patch))
            if vp[sl].any():
                active.append((st, sl))
        shape = self.grid.shape
        out = np.zeros((self.n_actions, *shape))
        axes = tuple(range(2, 2 + nd))
        for first in range(0, len(active), self.tiles_per_batch):
            batch = active[first : first + self.tiles_per_batch]
            patches = np.stack([vp[sl] for _, sl in batch])
            fp = scipy.fft.rfftn(patches, s=plan.fft_shape, axes=tuple(range(1, 1 + nd)))
            full = scipy.fft.irfftn(
                fp[:, None] * plan.kernel_fft[None], s=plan.fft_shape, axes=axes, workers=-1
            )
            full = full[(slice(None), slice(None), *plan.out_slices)]
            # FFT round-off (~1e-16) must not make exactly-zero regions nonzero, or every
            # tile would become active after a few steps; such values are probabilities of 0.
            full[np.abs(full) < ROUNDOFF_FLOOR] = 0.0
            for b, (st, _) in enumerate(batch):
                stop = np.minimum(st + tile, shape)
                dst = tuple(slice(int(a), int(e)) for a, e in zip(st, stop))
                src = tuple(slice(0, int(e - a)) for a, e in zip(st, stop))
                out[(slice(None), *dst)] = full[(b, slice(None), *src)]
        return out

    def matrices(self) -> list[sp.csr_matrix]:
        """Expand the stencil to one CSR matrix per action (vectorised over cells)."""
        if getattr(self, "_matrices", None) is not None:
            return self._matrices
        grid = self.grid
        n = grid.n_cells
        counts = np.asarray(grid.counts)
        strides = grid.strides()
        centres_idx = np.stack(
            np.unravel_index(np.arange(n), grid.shape)[::-1], axis=1
        )  # per-axis index in state-axis order
        mats = []
        for off, w in zip(self.offsets, self.weights):
            rows, cols, data = [], [], []
            for o, wo in zip(off, w):
                dst = centres_idx + o
                ok = np.all((dst >= 0) & (dst < counts), axis=1)
                src = np.flatnonzero(ok)
                rows.append(src)
                cols.append(dst[ok] @ strides)
                data.append(np.full(len(src), wo))
            if rows:
                m = sp.csr_matrix(
                    (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                    shape=(n, n),
                )
            else:
                m = sp.csr_matrix((n, n))
            m.sum_duplicates()
            mats.append(m)
        self._matrices = mats
        return mats

    def to_dict(self) -> dict:
        nnz = int(sum(len(w) for w in self.weights))
        return {**super().to_dict(), "stencil_nonzeros": nnz}


@dataclass(frozen=True)
class _FFTPlan:
    """Tiling and transformed stencils of one :class:`StencilKernel` for one tile size.

    Array axes are the state axes reversed (rows = y in 2-D). The correlation window spans
    the stencil's offsets and offset 0 (:meth:`StencilKernel.window`), so the halos
    ``pad_lo``/``pad_hi`` are never negative.
    """

    tile_size: int
    tile: np.ndarray
    patch: np.ndarray
    fft_shape: tuple[int, ...]
    pad_lo: np.ndarray
    pad_hi: np.ndarray
    n_tiles: np.ndarray
    kernel_fft: np.ndarray
    out_slices: tuple[slice, ...]

    @classmethod
    def build(cls, kernel: StencilKernel, tile_size: int) -> _FFTPlan:
        grid = kernel.grid
        lo, hi = (w[::-1] for w in kernel.window())
        win = hi - lo + 1
        shape = np.asarray(grid.shape)
        tile = np.minimum(shape, tile_size)
        patch = tile + win - 1
        fft_shape = tuple(scipy.fft.next_fast_len(int(p), real=True) for p in patch)
        n_tiles = -(-shape // tile)
        stencils = np.zeros((kernel.n_actions, *win))
        for a, (off, w) in enumerate(zip(kernel.offsets, kernel.weights)):
            if len(w) == 0:
                continue
            # flipped kernel G[t'] = K[hi - t']: Q[c] = (patch (*) G)[c + hi], circularly exact
            idx = tuple((hi - off[:, ::-1]).T)
            np.add.at(stencils[a], idx, w)
        axes = tuple(range(1, 1 + grid.ndim))
        kernel_fft = scipy.fft.rfftn(stencils, s=fft_shape, axes=axes)
        out = tuple(slice(int(h - low), int(h - low + t)) for h, low, t in zip(hi, lo, tile))
        return cls(tile_size, tile, patch, fft_shape, -lo, n_tiles * tile - shape + hi,
                   n_tiles, kernel_fft, out)


@dataclass(frozen=True)
class MotionStencil:
    """The swept motions from a cell centre, independent of the map (translation invariant).

    ``sets[s]`` is an ``(k_s, d)`` array of cell offsets (state-axis order) that motions of
    set ``s`` cross strictly between their start cell and their landing cell; per action,
    ``groups[a] = (landing offsets (g, d), set ids (g,), weights (g,))``: the probability of a
    motion that lands at that offset after crossing that set.
    """

    sets: tuple[np.ndarray, ...]
    groups: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]

    @property
    def reach(self) -> int:
        """The largest |offset| on any axis of any crossed or landing cell."""
        parts = [np.abs(s).max() for s in self.sets if len(s)]
        parts += [np.abs(land).max() for land, _, _ in self.groups if len(land)]
        return int(max(parts, default=0))

    @classmethod
    def from_paths(
        cls,
        landing: np.ndarray,
        offsets: np.ndarray,
        valid: np.ndarray,
        weights: list[tuple[np.ndarray, np.ndarray]],
    ) -> MotionStencil:
        """Group motions by (landing offset, crossed set).

        ``landing`` (R, d), ``offsets`` (R, K, d) and ``valid`` (R, K) describe R motions
        (:func:`reach_ros.core.motion.path_offsets` from the start cell); ``weights[a] =
        (rows, w)`` gives action a's motions and their probabilities.
        """
        d = landing.shape[1]
        reach = int(max(np.abs(landing).max(initial=0), np.abs(offsets[valid]).max(initial=0)))
        base = 2 * reach + 1
        scale = base ** np.arange(d)

        def encode(off: np.ndarray) -> np.ndarray:
            return (off + reach) @ scale

        land_key = encode(landing)
        keys = encode(offsets)
        between = valid & (keys != encode(np.zeros(d, np.int64))) & (keys != land_key[:, None])
        rows = np.sort(np.where(between, keys, -1), axis=1)
        uniq, set_id = _unique_rows(rows)
        sets = []
        for row in uniq:
            k = row[row >= 0]
            sets.append(np.stack([(k // base**a) % base - reach for a in range(d)], axis=1)
                        if len(k) else np.zeros((0, d), np.int64))
        groups = []
        for idx, w in weights:
            combo = land_key[idx] * len(uniq) + set_id[idx]
            u, inv = np.unique(combo, return_inverse=True)
            wsum = np.bincount(inv.reshape(-1), weights=w, minlength=len(u))
            keep = wsum > 0
            u, wsum = u[keep], wsum[keep]
            lk = u // len(uniq)
            land = np.stack([(lk // base**a) % base - reach for a in range(d)], axis=1)
            groups.append((land.astype(np.int64), (u % len(uniq)).astype(np.int64), wsum))
        return cls(tuple(sets), tuple(groups))


def _unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def swept_matrix(landing: sp.csr_matrix, correction: sp.csr_matrix, mask: sp.dia_matrix
                 ) -> sp.csr_matrix:
    """One action's swept kernel as a matrix: ``1_trav (S_a - C_a) 1_trav``, the round-off of
    the difference flushed to exact zeros (docs/design.md, "Path semantics").

    Parameters
    ----------
    landing : scipy.sparse.csr_matrix
        The landing stencil S_a over all cells.
    correction : scipy.sparse.csr_matrix
        The swept correction C_a (the mass of motions that cross an untraversable cell).
    mask : scipy.sparse.dia_matrix
        ``diag(1_trav)`` over all cells.

    Returns
    -------
    scipy.sparse.csr_matrix
        The kernel matrix of the action.
    """
    mat = sp.csr_matrix(mask @ (landing - correction) @ mask)
    mat.data[mat.data < ROUNDOFF_FLOOR] = 0.0
    mat.eliminate_zeros()
    return mat


class SweptStencilKernel(Kernel):
    """Swept-path kernel of translation-invariant dynamics on a map (module docstring).

    ``Q[a] = 1_trav * (S_a(1_trav v) - C_a (1_trav v))`` with ``S_a`` the landing stencil and
    ``C_a`` the mass of the motions from traversable cells that cross an untraversable cell
    (or leave the grid) on the way; ``C`` has rows only near untraversable cells.
    """

    path = "swept"

    def __init__(self, landing: StencilKernel, motion: MotionStencil, traversable: np.ndarray):
        self.grid = landing.grid
        self.landing = landing
        self.motion = motion
        self.traversable = np.asarray(traversable, bool).reshape(self.grid.shape)
        self.n_actions = landing.n_actions
        self.method = landing.method
        self.info = dict(landing.info)
        self._stacked = None
        self._matrices = None
        self._trav_flat = self.traversable.reshape(-1).astype(float)
        # C's rows that hold mass (a few near untraversable cells) and C on those rows only:
        # a CSR matrix of all m x n rows would hold an index per row (4 to 8 B per cell and
        # action, more than the rest of the kernel on a large site)
        self._corr_rows, self._corr = self._build_correction()

    def with_traversable(self, traversable: np.ndarray) -> SweptStencilKernel:
        """The same motions on another map (self where the mask is unchanged)."""
        mask = np.asarray(traversable, bool).reshape(self.grid.shape)
        if np.array_equal(mask, self.traversable):
            return self
        return SweptStencilKernel(self.landing, self.motion, mask)

    @property
    def correction(self) -> sp.csr_matrix:
        """C as an (m n) x n CSR matrix (row ``a n + c``: action a from cell c)."""
        n = self.grid.n_cells
        coo = self._corr.tocoo()
        return sp.csr_matrix((coo.data, (self._corr_rows[coo.row], coo.col)),
                             shape=(self.n_actions * n, n))

    def _build_correction(self) -> tuple[np.ndarray, sp.csr_matrix]:
        grid, motion = self.grid, self.motion
        n, d = grid.n_cells, grid.ndim
        counts = np.asarray(grid.counts)
        r = max(motion.reach, 1)
        # traversable mask padded by r untraversable cells on every side (off the grid)
        padded = np.pad(self.traversable, r, constant_values=False)
        pcounts = counts + 2 * r
        pstrides = np.concatenate([[1], np.cumprod(pcounts[:-1])]).astype(np.int64)
        # candidate start cells: traversable and within r cells of an untraversable one
        from scipy.ndimage import maximum_filter

        near = maximum_filter((~padded).astype(np.uint8), size=2 * r + 1, mode="constant",
                              cval=1)[(slice(r, -r),) * d].astype(bool)
        cand = np.flatnonzero((near & self.traversable).reshape(-1))
        shape = self.grid.shape
        if cand.size == 0:
            return np.zeros(0, np.int64), sp.csr_matrix((0, n))
        axes = np.stack(np.unravel_index(cand, shape)[::-1], axis=1)  # state-axis order
        pflat = (axes + r) @ pstrides
        trav_flat = padded.reshape(-1)
        # blocked[s, i]: a motion of crossed set s from candidate i meets an untraversable cell;
        # one gather per distinct crossed offset, then a sparse (sets x offsets) product
        sizes = [len(c) for c in motion.sets]
        flat_off = (np.concatenate([c for c in motion.sets if len(c)]) @ pstrides
                    if sum(sizes) else np.zeros(0, np.int64))
        uniq_off, which = np.unique(flat_off, return_inverse=True)
        hits = (~trav_flat[pflat[None, :] + uniq_off[:, None]]).astype(np.float32)
        incidence = sp.csr_matrix(
            (np.ones(len(flat_off), np.float32),
             (np.repeat(np.arange(len(sizes)), sizes), which.reshape(-1))),
            shape=(len(sizes), len(uniq_off)))
        blocked = np.asarray(incidence @ hits) > 0
        # per (action, landing offset): the blocked mass from each candidate, a matrix product
        # of the group weights (pairs x sets) with the blocked indicator (sets x candidates)
        pair_rows, pair_cols, pair_w, pair_land, pair_action = [], [], [], [], []
        for a, (land, sid, w) in enumerate(motion.groups):
            uland, inv = np.unique(land, axis=0, return_inverse=True)
            pair_rows.append(len(pair_land) + inv.reshape(-1))
            pair_cols.append(sid)
            pair_w.append(w)
            pair_land += list(uland)
            pair_action += [a] * len(uland)
        weights = sp.csr_matrix((np.concatenate(pair_w), (np.concatenate(pair_rows),
                                                          np.concatenate(pair_cols))),
                                shape=(len(pair_land), len(motion.sets)))
        p_land = np.asarray(pair_land, np.int64).reshape(-1, d)
        p_action = np.asarray(pair_action, np.int64)
        land_pflat = p_land @ pstrides  # the padding is as wide as the landing reach
        land_flat = p_land @ grid.strides()
        rows, cols, data = [], [], []
        step = max(1, (1 << 24) // max(len(p_land), 1))
        for first in range(0, len(cand), step):
            sl = slice(first, first + step)
            mass = np.asarray(weights @ blocked[:, sl].astype(float))  # (pairs, candidates)
            mass *= trav_flat[pflat[None, sl] + land_pflat[:, None]]  # lands on the map
            pi, ci = np.nonzero(mass)
            src = cand[ci + first]
            rows.append(p_action[pi] * n + src)
            cols.append(src + land_flat[pi])
            data.append(mass[pi, ci])
        if not rows:
            return np.zeros(0, np.int64), sp.csr_matrix((0, n))
        used, row = np.unique(np.concatenate(rows), return_inverse=True)
        return used, sp.csr_matrix((np.concatenate(data), (row.reshape(-1),
                                                           np.concatenate(cols))),
                                   shape=(len(used), n))

    def validate(self) -> None:
        """The landing stencil's check; the correction only removes landing mass."""
        self.landing.validate()
        _check_entries(self._corr.data, "the swept correction")

    def expectation(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values, float).reshape(-1) * self._trav_flat
        q = self.landing.expectation(v.reshape(self.grid.shape))
        if self._corr.nnz:
            q.reshape(-1)[self._corr_rows] -= self._corr @ v
        q *= self._trav_flat.reshape(self.grid.shape)
        q[q < ROUNDOFF_FLOOR] = 0.0  # cancellation round-off, as the FFT path flushes it
        return q

    def matrices(self) -> list[sp.csr_matrix]:
        if self._matrices is not None:
            return self._matrices
        n = self.grid.n_cells
        mask = sp.diags(self._trav_flat)
        correction = self.correction
        self._matrices = [swept_matrix(full, correction[a * n : (a + 1) * n], mask)
                          for a, full in enumerate(self.landing.matrices())]
        return self._matrices

    def to_dict(self) -> dict:
        return {**self.landing.to_dict(), "path": "swept",
                "motion_sets": len(self.motion.sets),
                "correction_nonzeros": int(self._corr.nnz)}


def _offsets_from_displacement(disp: np.ndarray, grid: Grid) -> np.ndarray:
    """Cell offset of a displacement from a cell centre, per state axis."""
    res = np.asarray(grid.resolution)
    return np.floor(disp / res + 0.5).astype(np.int64)


def _histogram(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    uniq, counts = np.unique(offsets, axis=0, return_counts=True)
    return uniq, counts


def stencil_kernel(
    system: System, grid: Grid, samples: int = 1000, seed: int = 0, path: str = "landing",
    traversable: np.ndarray | None = None, substeps: int = 1, start: str = "centre",
) -> StencilKernel | SweptStencilKernel:
    """Monte Carlo stencil: ``samples`` draws per action from one cell, shared by all cells.

    Valid only for translation-invariant dynamics (``system.translation_invariant``); then it is
    the paper's Monte Carlo kernel with common random numbers across cells. The draws start at
    the cell's centre (``start = 'centre'``, the paper's gridding) or uniformly in the cell
    (``'cell'``: the kernel is the cell average of the transition probability). With ``path =
    'swept'`` the same draws' motions (``system.path`` with ``substeps``) are grouped by the
    cells they cross, and ``traversable`` (the gridded safe set) decides which are blocked.

    Parameters
    ----------
    system : System
        The dynamics (translation invariant here).
    grid : Grid
        The grid.
    samples : int
        Draws per action.
    seed : int
        Seed of the draws.
    path : str
        Path semantics, ``"landing"`` or ``"swept"``.
    traversable : numpy.ndarray or None
        Grid-shaped gridded safe set; required for ``"swept"``.
    substeps : int
        States of ``system.path`` per step under ``"swept"``.
    start : str
        ``"centre"`` or ``"cell"`` (:data:`START_RULES`).

    Returns
    -------
    StencilKernel or SweptStencilKernel
        The landing stencil, or the swept kernel on ``traversable``.
    """
    if not system.translation_invariant:
        raise ValueError(
            f"the stencil kernel needs translation-invariant dynamics; {type(system).__name__} "
            "is not (use kernel method 'monte_carlo')"
        )
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    _check_path(path, traversable, grid)
    _check_start(start)
    rng = np.random.default_rng(seed)
    centre_cell = np.asarray(np.unravel_index(grid.n_cells // 2, grid.shape)[::-1])
    centre = np.asarray(grid.centres()[grid.n_cells // 2])
    offsets, weights = [], []
    motions = []
    for a in range(system.n_actions):
        x = _start_points(rng, centre, samples, grid, start)
        u = np.repeat(system.actions[a : a + 1], samples, axis=0)
        w = system.sample_noise(rng, samples)
        if path == "swept":
            states = system.path(x, u, w, substeps)
            nxt = states[-1]
            motions.append(path_offsets(grid, np.repeat(centre_cell[None], samples, 0), states))
        else:
            nxt = system.next_state(x, u, w)
        landing = _landing_offsets(nxt, x, centre_cell, grid, start)
        off, cnt = _histogram(landing)
        offsets.append(off)
        weights.append(cnt / samples)
        if path == "swept":
            motions[-1] = (landing, *motions[-1])
    kernel = StencilKernel(grid, offsets, weights, "stencil",
                           {"samples": samples, "seed": seed, "start": start})
    if path == "landing":
        return kernel
    width = max(m[1].shape[1] for m in motions)
    land = np.concatenate([m[0] for m in motions])
    offs = np.concatenate([np.pad(m[1], ((0, 0), (0, width - m[1].shape[1]), (0, 0)))
                           for m in motions])
    valid = np.concatenate([np.pad(m[2], ((0, 0), (0, width - m[2].shape[1])))
                            for m in motions])
    rows = [(np.arange(a * samples, (a + 1) * samples), np.full(samples, 1.0 / samples))
            for a in range(system.n_actions)]
    motion = MotionStencil.from_paths(land, offs, valid, rows)
    return SweptStencilKernel(kernel, motion, traversable)


def _start_points(rng: np.random.Generator, centres: np.ndarray, samples: int, grid: Grid,
                  start: str) -> np.ndarray:
    """``samples`` start states per row of ``centres``: the centre, or uniform in the cell."""
    x = np.repeat(np.asarray(centres, float).reshape(-1, grid.ndim), samples, axis=0)
    if start == "cell":
        x += rng.uniform(-0.5, 0.5, x.shape) * np.asarray(grid.resolution)
    return x


def _landing_offsets(nxt: np.ndarray, x: np.ndarray, start_cell: np.ndarray, grid: Grid,
                     start: str) -> np.ndarray:
    """Cell offsets of the landing points from the start cell."""
    if start == "centre":
        return _offsets_from_displacement(nxt - x, grid)
    cells = np.floor((nxt - np.asarray(grid.origin)) / np.asarray(grid.resolution))
    return cells.astype(np.int64) - start_cell


def _check_start(start: str) -> None:
    if start not in START_RULES:
        raise ValueError(f"start must be one of {START_RULES}, got {start!r}")


def _check_path(path: str, traversable: np.ndarray | None, grid: Grid) -> None:
    if path not in PATH_SEMANTICS:
        raise ValueError(f"path must be one of {PATH_SEMANTICS}, got {path!r}")
    if path == "swept":
        if traversable is None:
            raise ValueError("a swept kernel needs the traversable mask (the gridded safe set)")
        if np.shape(traversable) != grid.shape:
            raise ValueError(f"traversable mask has shape {np.shape(traversable)}, "
                             f"expected {grid.shape}")


def _heading_arcs(robot: HeadingRobot, grid: Grid, start: np.ndarray, swept: bool
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arcs ``(lo, hi)`` of heading from a start point (cell-index coordinates inside cell 0)
    on which the landing cell, and with ``swept`` the crossed cells, do not change; and each
    arc's landing offset."""
    L = robot.step_length
    res = np.asarray(grid.resolution)
    reach = np.ceil(L / res) + 2
    lines = [(np.arange(-reach[a], reach[a] + 1) - start[a]) * res[a] for a in range(2)]
    xs = lines[0][np.abs(lines[0]) <= L]
    ys = lines[1][np.abs(lines[1]) <= L]
    ax = np.arcsin(xs / L)
    ay = np.arccos(ys / L)
    cuts = np.mod(np.concatenate([ax, np.pi - ax, ay, -ay]), 2 * np.pi)
    if swept:
        # headings through the cell corners within reach: the crossed set changes there
        cx, cy = np.meshgrid(lines[0], lines[1])
        corner = np.hypot(cx, cy) <= L
        cuts = np.concatenate([cuts, np.mod(np.arctan2(cx[corner], cy[corner]), 2 * np.pi)])
    cuts = np.unique(np.concatenate([[0.0, 2 * np.pi], cuts]))
    a_lo, a_hi = cuts[:-1], cuts[1:]
    keep = a_hi - a_lo > 0
    a_lo, a_hi = a_lo[keep], a_hi[keep]
    mid = 0.5 * (a_lo + a_hi)
    end = start + np.stack([L * np.sin(mid), L * np.cos(mid)], axis=1) / res
    return a_lo, a_hi, end


def quadrature_kernel(
    robot: HeadingRobot, grid: Grid, path: str = "landing", traversable: np.ndarray | None = None,
    start: str = "centre", start_points: int = 8,
) -> StencilKernel | SweptStencilKernel:
    """The heading robot's kernel integrated exactly over the heading noise.

    From a start point the end point ``L (sin theta, cos theta)`` moves along a circle; the
    circle's crossings with the cell boundaries split [0, 2 pi) into arcs that each lie in one
    cell, and the probability of an arc (a, b) under theta = u + w, w ~ N(0, sigma), is
    ``sum_k Phi((b - u + 2 pi k)/sigma) - Phi((a - u + 2 pi k)/sigma)``. With ``path =
    'swept'`` the arcs are also split at the headings whose segment passes through a cell
    corner (within reach L): between two such headings the segment crosses the same cells, so
    every arc has one landing cell and one crossed set, and the kernel stays exact in the
    heading. The start is the cell's centre (``start = 'centre'``, exact) or, for ``'cell'``,
    the midpoint rule over ``start_points`` x ``start_points`` points of the cell (the cell
    average of the transition probability, exact in the heading at each point).

    Parameters
    ----------
    robot : HeadingRobot
        The heading robot.
    grid : Grid
        A 2-D grid.
    path : str
        Path semantics, ``"landing"`` or ``"swept"``.
    traversable : numpy.ndarray or None
        Grid-shaped gridded safe set; required for ``"swept"``.
    start : str
        ``"centre"`` or ``"cell"`` (:data:`START_RULES`).
    start_points : int
        Midpoint-rule start points per axis for ``"cell"``.

    Returns
    -------
    StencilKernel or SweptStencilKernel
        The landing stencil, or the swept kernel on ``traversable``.
    """
    if grid.ndim != 2:
        raise ValueError("the heading robot lives on a 2-D grid")
    _check_path(path, traversable, grid)
    _check_start(start)
    if start == "centre":
        starts = np.array([[0.5, 0.5]])
    else:
        if int(start_points) < 1:
            raise ValueError(f"start_points must be at least 1, got {start_points}")
        k = int(start_points)
        ticks = (np.arange(k) + 0.5) / k
        starts = np.stack(np.meshgrid(ticks, ticks), axis=-1).reshape(-1, 2)
    swept = path == "swept"
    arcs = [(*_heading_arcs(robot, grid, p, swept), p) for p in starts]
    a_lo = np.concatenate([arc[0] for arc in arcs])
    a_hi = np.concatenate([arc[1] for arc in arcs])
    end = np.concatenate([arc[2] for arc in arcs])
    begin = np.concatenate([np.repeat(arc[3][None], len(arc[0]), 0) for arc in arcs])
    arc_off = np.floor(end).astype(np.int64)
    if start == "centre":  # the same offsets, bit for bit, as the displacement rule
        arc_off = _offsets_from_displacement((end - begin) * np.asarray(grid.resolution), grid)
    uniq, inverse = np.unique(arc_off, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    sigma = robot.heading_noise_std
    # the wrapped normal depends on u only modulo 2 pi: with u reduced to [0, 2 pi) and the
    # arcs in [0, 2 pi), the wraps within 8 sigma of the arcs hold all the mass, for any u
    n_wrap = int(np.ceil(8 * sigma / (2 * np.pi))) + 1
    wraps = np.arange(-n_wrap, n_wrap + 1)
    share = 1.0 / len(starts)
    offsets, weights = [], []
    arc_weights: list[tuple[np.ndarray, np.ndarray]] = []
    for u in np.mod(robot.actions[:, 0], 2 * np.pi):
        shift = 2 * np.pi * wraps[:, None]
        if sigma > 0:
            p = (ndtr((a_hi - u + shift) / sigma) - ndtr((a_lo - u + shift) / sigma)).sum(axis=0)
        else:
            ud = np.mod(u, 2 * np.pi)
            p = ((a_lo <= ud) & (ud < a_hi)).astype(float)
        p = p * share
        w = np.bincount(inverse, weights=p, minlength=len(uniq))
        nz = w > 0
        offsets.append(uniq[nz])
        weights.append(w[nz])
        arc_weights.append((np.arange(len(a_lo)), p))
    info = {"arcs": int(len(a_lo)), "start": start}
    if start == "cell":
        info["start_points"] = int(len(starts))
    kernel = StencilKernel(grid, offsets, weights, "quadrature", info)
    if path == "landing":
        return kernel
    cells, valid = segment_cells(begin, end)
    motion = MotionStencil.from_paths(arc_off, cells, valid, arc_weights)
    return SweptStencilKernel(kernel, motion, traversable)


def _bin_successors(
    grid: Grid, src: np.ndarray, nxt: np.ndarray, samples: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Histogram sampled successors per source cell: (rows, cols, probabilities).

    Successors are binned by (source, offset) with one ``bincount`` when the offsets span a
    small window (always, for local dynamics); otherwise by sorting (source, destination) keys.
    Samples off the grid are dropped (that mass leaves the safe set).
    """
    dst = grid.cell_index(nxt)
    inside = dst >= 0
    src, dst = src[inside], dst[inside]
    n = grid.n_cells
    if len(src) == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, np.zeros(0)
    # offsets along each axis, from the per-axis cell indices (1-D arrays, no (n, d) reductions)
    counts = grid.counts
    src_axes, dst_axes, rem_s, rem_d = [], [], src, dst
    for axis in range(grid.ndim):
        src_axes.append(rem_s % counts[axis])
        dst_axes.append(rem_d % counts[axis])
        rem_s, rem_d = rem_s // counts[axis], rem_d // counts[axis]
    offs = [d - s_ for s_, d in zip(src_axes, dst_axes)]
    lo = [int(o.min()) for o in offs]
    span = [int(o.max()) - low + 1 for o, low in zip(offs, lo)]
    first, last = int(src[0]), int(src[-1])
    n_src = last - first + 1
    n_off = int(np.prod(span))
    if n_src * n_off <= _MAX_SAMPLES_PER_CHUNK * 4:
        key = src - first
        for o, low, width in zip(reversed(offs), reversed(lo), reversed(span)):
            key = key * width + (o - low)
        binned = np.bincount(key, minlength=n_src * n_off)
        hit = np.flatnonzero(binned)
        rows = hit // n_off + first
        rest = hit % n_off
        cols = rows.copy()
        stride = 1
        for axis in range(grid.ndim):
            rel = rest % span[axis] + lo[axis]
            rest //= span[axis]
            cols += rel * stride
            stride *= counts[axis]
        return rows, cols, binned[hit] / samples
    keys = src * n + dst
    uniq, cnt = np.unique(keys, return_counts=True)
    return uniq // n, uniq % n, cnt / samples


def monte_carlo_kernel(
    system: System, grid: Grid, samples: int = 1000, seed: int = 0, path: str = "landing",
    traversable: np.ndarray | None = None, substeps: int = 1, start: str = "centre",
) -> SparseKernel:
    """The paper's kernel: ``samples`` independent draws for every state-action pair.

    Vectorised over cells, processed in chunks of at most 2^24 samples (2^20 swept); see
    :func:`_bin_successors` for the binning. With ``path = 'swept'`` a draw whose motion
    (``system.path`` with ``substeps``) crosses an untraversable cell or leaves the grid is
    dropped: its mass fails. The draws are the same as the landing kernel's. ``start``: from
    each cell's centre, or uniform in the cell (:func:`stencil_kernel`).

    Parameters
    ----------
    system : System
        The dynamics.
    grid : Grid
        The grid.
    samples : int
        Draws per state-action pair.
    seed : int
        Seed of the draws.
    path : str
        Path semantics, ``"landing"`` or ``"swept"``.
    traversable : numpy.ndarray or None
        Grid-shaped gridded safe set; required for ``"swept"``.
    substeps : int
        States of ``system.path`` per step under ``"swept"``.
    start : str
        ``"centre"`` or ``"cell"`` (:data:`START_RULES`).

    Returns
    -------
    SparseKernel
        One CSR matrix per action.
    """
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    _check_path(path, traversable, grid)
    _check_start(start)
    rng = np.random.default_rng(seed)
    n = grid.n_cells
    centres = grid.centres()
    budget = _MAX_SAMPLES_PER_CHUNK if path == "landing" else _MAX_SWEPT_SAMPLES_PER_CHUNK
    chunk = max(1, min(n, budget // samples))
    mats = []
    for a in range(system.n_actions):
        parts = []
        for first in range(0, n, chunk):
            stop = min(n, first + chunk)
            k = stop - first
            x = _start_points(rng, centres[first:stop], samples, grid, start)
            u = np.repeat(system.actions[a : a + 1], k * samples, axis=0)
            w = system.sample_noise(rng, k * samples)
            src = np.repeat(np.arange(first, stop, dtype=np.int64), samples)
            if path == "swept":
                states = system.path(x, u, w, substeps)
                clear = path_clear(grid, traversable, states)
                src, nxt = src[clear], states[-1][clear]
            else:
                nxt = system.next_state(x, u, w)
            parts.append(_bin_successors(grid, src, nxt, samples))
        rows, cols, data = (np.concatenate(p) for p in zip(*parts))
        mats.append(sp.csr_matrix((data, (rows, cols)), shape=(n, n)))
    kernel = SparseKernel(grid, mats, "monte_carlo",
                          {"samples": samples, "seed": seed, "start": start})
    if path == "swept":
        kernel.path = path
        kernel.traversable = np.asarray(traversable, bool).copy()
        kernel.info["path"] = path
    return kernel


KERNEL_METHODS = ("auto", "stencil", "monte_carlo", "quadrature")


def build_kernel(
    system: System, grid: Grid, method: str = "auto", samples: int = 1000, seed: int = 0,
    path: str = "landing", traversable: np.ndarray | None = None, substeps: int = 1,
    start: str = "centre", start_points: int = 8,
) -> Kernel:
    """Build the kernel by ``method``; ``auto`` takes the stencil path where it applies.

    Systems invariant in (x, y) only (``planar_invariant``, the unicycle) take the per-yaw-bin
    stencil of :func:`reach_ros.core.heading.heading_stencil_kernel` for ``auto`` and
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
        from .heading import heading_stencil_kernel  # heading builds on this module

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
        if not isinstance(system, HeadingRobot):
            raise ValueError("the quadrature kernel is defined for the heading robot only")
        return quadrature_kernel(system, grid, path, traversable, start, start_points)
    raise ValueError(f"unknown kernel method {method!r}; expected one of {KERNEL_METHODS}")
