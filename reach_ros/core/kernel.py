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
"""

from __future__ import annotations

import numpy as np
import scipy.fft
import scipy.sparse as sp
from scipy.special import ndtr

from .grid import Grid
from .systems import HeadingRobot, System

#: expectations below this (absolute) are FFT round-off and are flushed to exactly 0
ROUNDOFF_FLOOR = 1e-14
#: grids up to this many cells apply a stencil kernel as a stacked CSR mat-vec
SPARSE_BACKEND_MAX_CELLS = 4096
_MAX_SAMPLES_PER_CHUNK = 1 << 24


class Kernel:
    """Per-action transition operator on a grid."""

    grid: Grid
    n_actions: int
    method: str
    info: dict

    def expectation(self, values: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def matrices(self) -> list[sp.csr_matrix]:  # pragma: no cover - abstract
        raise NotImplementedError

    def stacked(self) -> sp.csr_matrix:
        """All actions stacked: row ``a * n_cells + c`` is the row of cell c under action a."""
        if getattr(self, "_stacked", None) is None:
            self._stacked = sp.vstack(self.matrices(), format="csr")
        return self._stacked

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
        self._lo = allo.min(axis=0)
        self._hi = allo.max(axis=0)
        if backend not in ("auto", "fft", "sparse"):
            raise ValueError(f"backend must be auto, fft or sparse, got {backend!r}")
        #: ``auto``: a stacked CSR mat-vec on small grids (measured faster up to ~64 x 64
        #: cells), FFT correlation on tiles beyond
        self.backend = backend
        self.tile_size = int(tile_size)
        self.tiles_per_batch = int(tiles_per_batch)
        self._fft_ready = False

    def _prepare_fft(self) -> None:
        # Array axes are the state axes reversed (rows = y in 2-D).
        lo, hi = self._lo[::-1], self._hi[::-1]
        win = hi - lo + 1
        shape = np.asarray(self.grid.shape)
        tile = np.minimum(shape, self.tile_size)
        patch = tile + win - 1
        self._tile = tile
        self._patch = patch
        self._fft_shape = tuple(scipy.fft.next_fast_len(int(p), real=True) for p in patch)
        self._pad_lo = -lo
        n_tiles = -(-shape // tile)
        self._n_tiles = n_tiles
        self._pad_hi = n_tiles * tile - shape + hi
        kernels = np.zeros((self.n_actions, *win))
        for a, (off, w) in enumerate(zip(self.offsets, self.weights)):
            if len(w) == 0:
                continue
            # flipped kernel G[t'] = K[hi - t']: Q[c] = (patch (*) G)[c + hi], circularly exact
            idx = tuple((hi - off[:, ::-1]).T)
            np.add.at(kernels[a], idx, w)
        axes = tuple(range(1, 1 + self.grid.ndim))
        self._kernel_fft = scipy.fft.rfftn(kernels, s=self._fft_shape, axes=axes)
        self._out_slices = tuple(slice(int(h - l), int(h - l + t)) for h, l, t in zip(hi, lo, tile))
        self._fft_ready = True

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
        if not self._fft_ready:
            self._prepare_fft()
        nd = self.grid.ndim
        v = np.asarray(values, float).reshape(self.grid.shape)
        vp = np.pad(v, list(zip(self._pad_lo.tolist(), self._pad_hi.tolist())))
        tile, patch = self._tile, self._patch
        starts = [np.asarray(t) * tile for t in np.ndindex(*self._n_tiles)]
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
            fp = scipy.fft.rfftn(patches, s=self._fft_shape, axes=tuple(range(1, 1 + nd)))
            full = scipy.fft.irfftn(
                fp[:, None] * self._kernel_fft[None], s=self._fft_shape, axes=axes, workers=-1
            )
            full = full[(slice(None), slice(None), *self._out_slices)]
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


def _offsets_from_displacement(disp: np.ndarray, grid: Grid) -> np.ndarray:
    """Cell offset of a displacement from a cell centre, per state axis."""
    res = np.asarray(grid.resolution)
    return np.floor(disp / res + 0.5).astype(np.int64)


def _histogram(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    uniq, counts = np.unique(offsets, axis=0, return_counts=True)
    return uniq, counts


def stencil_kernel(
    system: System, grid: Grid, samples: int = 1000, seed: int = 0
) -> StencilKernel:
    """Monte Carlo stencil: ``samples`` draws per action from one cell centre, shared by all cells.

    Valid only for translation-invariant dynamics (``system.translation_invariant``); then it is
    the paper's Monte Carlo kernel with common random numbers across cells.
    """
    if not system.translation_invariant:
        raise ValueError(
            f"the stencil kernel needs translation-invariant dynamics; {type(system).__name__} "
            "is not (use kernel method 'monte_carlo')"
        )
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    rng = np.random.default_rng(seed)
    centre = np.asarray(grid.centres()[grid.n_cells // 2])
    offsets, weights = [], []
    for a in range(system.n_actions):
        x = np.repeat(centre[None, :], samples, axis=0)
        u = np.repeat(system.actions[a : a + 1], samples, axis=0)
        w = system.sample_noise(rng, samples)
        disp = system.next_state(x, u, w) - x
        off, cnt = _histogram(_offsets_from_displacement(disp, grid))
        offsets.append(off)
        weights.append(cnt / samples)
    return StencilKernel(grid, offsets, weights, "stencil", {"samples": samples, "seed": seed})


def quadrature_kernel(robot: HeadingRobot, grid: Grid) -> StencilKernel:
    """The heading robot's kernel integrated exactly over the heading noise.

    From a cell centre the end point ``L (sin theta, cos theta)`` moves along a circle; the
    circle's crossings with the cell boundaries split [0, 2 pi) into arcs that each lie in one
    cell, and the probability of an arc (a, b) under theta = u + w, w ~ N(0, sigma), is
    ``sum_k Phi((b - u + 2 pi k)/sigma) - Phi((a - u + 2 pi k)/sigma)``.
    """
    if grid.ndim != 2:
        raise ValueError("the heading robot lives on a 2-D grid")
    L = robot.step_length
    hx, hy = grid.resolution
    kx = np.arange(-np.ceil(L / hx) - 1, np.ceil(L / hx) + 1)
    ky = np.arange(-np.ceil(L / hy) - 1, np.ceil(L / hy) + 1)
    xs = (kx + 0.5) * hx
    ys = (ky + 0.5) * hy
    xs = xs[np.abs(xs) <= L]
    ys = ys[np.abs(ys) <= L]
    ax = np.arcsin(xs / L)
    ay = np.arccos(ys / L)
    cuts = np.mod(np.concatenate([ax, np.pi - ax, ay, -ay]), 2 * np.pi)
    cuts = np.unique(np.concatenate([[0.0, 2 * np.pi], cuts]))
    a_lo, a_hi = cuts[:-1], cuts[1:]
    keep = a_hi - a_lo > 0
    a_lo, a_hi = a_lo[keep], a_hi[keep]
    mid = 0.5 * (a_lo + a_hi)
    disp = np.stack([L * np.sin(mid), L * np.cos(mid)], axis=1)
    arc_off = _offsets_from_displacement(disp, grid)
    uniq, inverse = np.unique(arc_off, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    sigma = robot.heading_noise_std
    n_wrap = int(np.ceil(8 * sigma / (2 * np.pi))) + 1
    wraps = np.arange(-n_wrap, n_wrap + 1)
    offsets, weights = [], []
    for u in robot.actions[:, 0]:
        shift = 2 * np.pi * wraps[:, None]
        if sigma > 0:
            p = (ndtr((a_hi - u + shift) / sigma) - ndtr((a_lo - u + shift) / sigma)).sum(axis=0)
        else:
            ud = np.mod(u, 2 * np.pi)
            p = ((a_lo <= ud) & (ud < a_hi)).astype(float)
        w = np.bincount(inverse, weights=p, minlength=len(uniq))
        nz = w > 0
        offsets.append(uniq[nz])
        weights.append(w[nz])
    return StencilKernel(grid, offsets, weights, "quadrature", {"arcs": int(len(mid))})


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
    system: System, grid: Grid, samples: int = 1000, seed: int = 0
) -> SparseKernel:
    """The paper's kernel: ``samples`` independent draws for every state-action pair.

    Vectorised over cells, processed in chunks of at most 2^24 samples; see
    :func:`_bin_successors` for the binning.
    """
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    rng = np.random.default_rng(seed)
    n = grid.n_cells
    centres = grid.centres()
    chunk = max(1, min(n, _MAX_SAMPLES_PER_CHUNK // samples))
    mats = []
    for a in range(system.n_actions):
        parts = []
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            k = stop - start
            x = np.repeat(centres[start:stop], samples, axis=0)
            u = np.repeat(system.actions[a : a + 1], k * samples, axis=0)
            nxt = system.next_state(x, u, system.sample_noise(rng, k * samples))
            src = np.repeat(np.arange(start, stop, dtype=np.int64), samples)
            parts.append(_bin_successors(grid, src, nxt, samples))
        rows, cols, data = (np.concatenate(p) for p in zip(*parts))
        mats.append(sp.csr_matrix((data, (rows, cols)), shape=(n, n)))
    return SparseKernel(grid, mats, "monte_carlo", {"samples": samples, "seed": seed})


KERNEL_METHODS = ("auto", "stencil", "monte_carlo", "quadrature")


def build_kernel(
    system: System, grid: Grid, method: str = "auto", samples: int = 1000, seed: int = 0
) -> Kernel:
    """Build the kernel by ``method``; ``auto`` takes the stencil path where it applies."""
    if method == "auto":
        method = "stencil" if system.translation_invariant else "monte_carlo"
    if method == "stencil":
        return stencil_kernel(system, grid, samples, seed)
    if method == "monte_carlo":
        return monte_carlo_kernel(system, grid, samples, seed)
    if method == "quadrature":
        if not isinstance(system, HeadingRobot):
            raise ValueError("the quadrature kernel is defined for the heading robot only")
        return quadrature_kernel(system, grid)
    raise ValueError(f"unknown kernel method {method!r}; expected one of {KERNEL_METHODS}")
