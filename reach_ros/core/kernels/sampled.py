"""Kernels from Monte Carlo draws (the paper's method, section 4.1).

* :func:`stencil_kernel` - translation-invariant dynamics: ``samples`` draws per action from one
  cell, shared by every cell (common random numbers across cells).
* :func:`monte_carlo_kernel` - any dynamics: ``samples`` draws per state-action pair, one CSR
  matrix per action.

The draws start at the cell's centre (``start = 'centre'``, the paper's gridding) or
uniformly in the cell (``'cell'``: the kernel is the cell average).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..grid import Grid
from ..motion import path_clear, path_offsets
from ..systems import System
from .base import SparseKernel, check_path, check_start
from .stencil import StencilKernel
from .swept import MotionStencil, SweptStencilKernel

__all__ = ["monte_carlo_kernel", "stencil_kernel"]

#: draws (cells x samples) per chunk of the per-pair Monte Carlo kernel
_MAX_SAMPLES_PER_CHUNK = 1 << 24
#: swept kernels check every crossed cell of a sample: fewer samples per chunk
_MAX_SWEPT_SAMPLES_PER_CHUNK = 1 << 20


def offsets_from_displacement(disp: np.ndarray, grid: Grid) -> np.ndarray:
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
    check_path(path, traversable, grid)
    check_start(start)
    rng = np.random.default_rng(seed)
    centre_cell = np.asarray(np.unravel_index(grid.n_cells // 2, grid.shape)[::-1])
    centre = np.asarray(grid.centres()[grid.n_cells // 2])
    offsets, weights = [], []
    motions = []
    for a in range(system.n_actions):
        x = draw_starts(rng, centre, samples, grid, start)
        u = np.repeat(system.actions[a : a + 1], samples, axis=0)
        w = system.sample_noise(rng, samples)
        if path == "swept":
            states = system.path(x, u, w, substeps)
            nxt = states[-1]
            motions.append(path_offsets(grid, np.repeat(centre_cell[None], samples, 0), states))
        else:
            nxt = system.next_state(x, u, w)
        landing = landing_offsets(nxt, x, centre_cell, grid, start)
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


def draw_starts(rng: np.random.Generator, centres: np.ndarray, samples: int, grid: Grid,
                  start: str) -> np.ndarray:
    """``samples`` start states per row of ``centres``: the centre, or uniform in the cell."""
    x = np.repeat(np.asarray(centres, float).reshape(-1, grid.ndim), samples, axis=0)
    if start == "cell":
        x += rng.uniform(-0.5, 0.5, x.shape) * np.asarray(grid.resolution)
    return x


def landing_offsets(nxt: np.ndarray, x: np.ndarray, start_cell: np.ndarray, grid: Grid,
                     start: str) -> np.ndarray:
    """Cell offsets of the landing points from the start cell."""
    if start == "centre":
        return offsets_from_displacement(nxt - x, grid)
    cells = np.floor((nxt - np.asarray(grid.origin)) / np.asarray(grid.resolution))
    return cells.astype(np.int64) - start_cell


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
    check_path(path, traversable, grid)
    check_start(start)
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
            x = draw_starts(rng, centres[first:stop], samples, grid, start)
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
