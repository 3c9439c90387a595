"""Translation-invariant kernels: one stencil per action shared by every cell.

:class:`StencilKernel` holds per action the offsets (in cells) and weights of the stencil and
applies it as FFT correlations over tiles (zero-padded: mass beyond the grid edge is lost) or,
on small grids, as one stacked CSR mat-vec.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.sparse as sp

from ..grid import Grid
from .base import (
    BACKENDS,
    KERNEL_TOL,
    ROUNDOFF_FLOOR,
    SPARSE_BACKEND_MAX_CELLS,
    Kernel,
    KernelError,
    check_entries,
    positive_int,
)

__all__ = ["StencilKernel"]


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
        self._tile_size = positive_int("tile_size", value)
        self._plan = None

    @property
    def tiles_per_batch(self) -> int:
        """Tiles transformed together by one batched FFT."""
        return self._tiles_per_batch

    @tiles_per_batch.setter
    def tiles_per_batch(self, value: int) -> None:
        self._tiles_per_batch = positive_int("tiles_per_batch", value)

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
            check_entries(w, f"the stencil of action {a}")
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
