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

_MAX_DENSE_OFFSETS = 1 << 14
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
        self._fft_ready = False

    def _prepare_fft(self) -> None:
        # Array axes are the state axes reversed (rows = y in 2-D).
        lo, hi = self._lo[::-1], self._hi[::-1]
        win = hi - lo + 1
        shape = np.asarray(self.grid.shape)
        self._fft_shape = tuple(scipy.fft.next_fast_len(int(s), real=True) for s in shape + win - 1)
        kernels = np.zeros((self.n_actions, *win))
        for a, (off, w) in enumerate(zip(self.offsets, self.weights)):
            if len(w) == 0:
                continue
            # flipped kernel G[t'] = K[hi - t'] so that Q[c] = (v * G)[c + hi]
            idx = tuple((hi - off[:, ::-1]).T)
            np.add.at(kernels[a], idx, w)
        axes = tuple(range(1, 1 + self.grid.ndim))
        self._kernel_fft = scipy.fft.rfftn(kernels, s=self._fft_shape, axes=axes)
        self._slices = tuple(slice(int(h), int(h) + int(s)) for h, s in zip(hi, shape))
        self._fft_ready = True

    def expectation(self, values: np.ndarray) -> np.ndarray:
        if not self._fft_ready:
            self._prepare_fft()
        v = np.asarray(values, float).reshape(self.grid.shape)
        nd = self.grid.ndim
        fv = scipy.fft.rfftn(v, s=self._fft_shape)
        full = scipy.fft.irfftn(
            self._kernel_fft * fv, s=self._fft_shape, axes=tuple(range(1, nd + 1)), workers=-1
        )
        return full[(slice(None), *self._slices)]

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
    wraps = np.arange(-int(np.ceil(8 * sigma / (2 * np.pi))) - 1, int(np.ceil(8 * sigma / (2 * np.pi))) + 2)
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


def monte_carlo_kernel(
    system: System, grid: Grid, samples: int = 1000, seed: int = 0
) -> SparseKernel:
    """The paper's kernel: ``samples`` independent draws for every state-action pair.

    Vectorised over cells (processed in chunks of at most 2^24 samples); per chunk, the sampled
    successors are binned by (source cell, offset) with one ``bincount``.
    """
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    rng = np.random.default_rng(seed)
    n = grid.n_cells
    centres = grid.centres()
    chunk = max(1, min(n, _MAX_SAMPLES_PER_CHUNK // samples))
    mats = []
    for a in range(system.n_actions):
        rows_all, cols_all, data_all = [], [], []
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            k = stop - start
            x = np.repeat(centres[start:stop], samples, axis=0)
            u = np.repeat(system.actions[a : a + 1], k * samples, axis=0)
            w = system.sample_noise(rng, k * samples)
            nxt = system.next_state(x, u, w)
            dst = grid.cell_index(nxt)
            src = np.repeat(np.arange(start, stop), samples)
            ok = dst >= 0
            src, dst = src[ok], dst[ok]
            keys = src.astype(np.int64) * n + dst
            uniq, cnt = np.unique(keys, return_counts=True)
            rows_all.append(uniq // n)
            cols_all.append(uniq % n)
            data_all.append(cnt / samples)
        m = sp.csr_matrix(
            (np.concatenate(data_all), (np.concatenate(rows_all), np.concatenate(cols_all))),
            shape=(n, n),
        )
        mats.append(m)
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
