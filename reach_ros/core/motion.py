"""Which grid cells a motion passes through: the geometry of swept-path semantics.

Under ``swept`` semantics (docs/design.md, "Path semantics") a transition from x to x' succeeds
only if every cell that the continuous motion between the two steps passes through is
traversable (in the gridded safe set, on the grid); under the paper's ``landing`` semantics only
the cell of x' matters. A motion is a polyline through the states ``system.path(...)`` returns
(for the heading robot the exact straight segment; for other systems ``substeps`` intermediate
states of the dynamics joined by chords).

The cells of a segment are found exactly: its parameter t in [0, 1] is cut wherever the segment
crosses a grid line of any axis, and each piece lies in one cell (the cell of its midpoint).
Pieces of zero length (a segment passing exactly through a cell corner touches the diagonal
cells at a single point) are dropped; they have probability zero under continuous noise.
Everything is vectorised over segments; :func:`segment_cells_2d` is the scalar twin used by the
planner for one nominal step.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from .grid import Grid

#: pieces of a segment shorter than this (in the segment parameter t) are dropped
__all__ = [
    "path_cells",
    "path_clear",
    "path_offsets",
    "segment_cells",
    "segment_cells_2d",
    "to_index_coords",
]

_MIN_PIECE = 1e-12


def segment_cells(g0: np.ndarray, g1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer cells crossed by the segments ``g0 -> g1`` in cell-index coordinates.

    Parameters
    ----------
    g0, g1 : array (n, d)
        End points in cell-index coordinates: cell ``i`` covers ``[i, i + 1)`` on each axis.

    Returns
    -------
    cells : int array (n, K, d)
        The cells of the segment's pieces, in order along the segment.
    valid : bool array (n, K)
        False on padding (the rows have different numbers of pieces).
    """
    g0 = np.asarray(g0, float)
    g1 = np.asarray(g1, float)
    n, d = g0.shape
    delta = g1 - g0
    cuts = [np.zeros((n, 1)), np.ones((n, 1))]
    for axis in range(d):
        lo = np.minimum(g0[:, axis], g1[:, axis])
        hi = np.maximum(g0[:, axis], g1[:, axis])
        first = np.floor(lo) + 1.0
        count = int(np.max(np.floor(hi) - np.floor(lo))) if n else 0
        if count <= 0:
            continue
        lines = first[:, None] + np.arange(count)[None, :]
        ok = lines <= hi[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (lines - g0[:, axis, None]) / delta[:, axis, None]
        cuts.append(np.where(ok & np.isfinite(t), np.clip(t, 0.0, 1.0), 1.0))
    t = np.sort(np.concatenate(cuts, axis=1), axis=1)
    length = t[:, 1:] - t[:, :-1]
    mid = 0.5 * (t[:, 1:] + t[:, :-1])
    points = g0[:, None, :] + mid[:, :, None] * delta[:, None, :]
    valid = length > _MIN_PIECE
    valid[:, 0] |= ~valid.any(axis=1)  # a zero-length motion stays in its cell
    return np.floor(points).astype(np.int64), valid


def to_index_coords(grid: Grid, points: np.ndarray) -> np.ndarray:
    """Points ``(..., d)`` in metres to cell-index coordinates of ``grid``.

    Parameters
    ----------
    grid : Grid
        The grid.
    points : numpy.ndarray
        Points ``(..., d)`` in state units.

    Returns
    -------
    numpy.ndarray
        The same points in cell-index coordinates (cell ``i`` covers ``[i, i + 1)``).
    """
    return (np.asarray(points, float) - np.asarray(grid.origin)) / np.asarray(grid.resolution)


def path_cells(grid: Grid, path: np.ndarray) -> np.ndarray:
    """Flat cells crossed by each polyline, ``-1`` off the grid, ``-2`` on padding.

    ``path`` is ``(S + 1, n, d)``: n polylines of S chords each (``System.path``).

    Parameters
    ----------
    grid : Grid
        The grid.
    path : numpy.ndarray
        ``(S + 1, n, d)`` polyline vertices.

    Returns
    -------
    numpy.ndarray
        ``(n, K)`` flat cells in order along each polyline.
    """
    g = to_index_coords(grid, path)
    parts = []
    for s in range(len(g) - 1):
        cells, valid = segment_cells(g[s], g[s + 1])
        flat = np.zeros(valid.shape, np.int64)
        inside = np.ones(valid.shape, bool)
        stride = 1
        for axis, count in enumerate(grid.counts):
            c = cells[:, :, axis]
            inside &= (c >= 0) & (c < count)
            flat += c * stride
            stride *= count
        parts.append(np.where(valid, np.where(inside, flat, -1), -2))
    return np.concatenate(parts, axis=1)


def box_counts(table: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Sums over the cell boxes ``lo..hi`` (inclusive, state-axis order) of a summed-area table
    (``table`` has one leading zero per array axis)."""
    d = lo.shape[1]
    total = np.zeros(len(lo), table.dtype)
    for corner in itertools.product((0, 1), repeat=d):
        idx = tuple((hi[:, a] + 1) if corner[a] else lo[:, a] for a in reversed(range(d)))
        sign = -1 if (d - sum(corner)) % 2 else 1
        total += sign * table[idx]
    return total


def path_clear(grid: Grid, traversable: np.ndarray, path: np.ndarray) -> np.ndarray:
    """True where the polyline passes only through traversable cells on the grid.

    A polyline lies inside the bounding box of its vertices, so one whose box holds no
    untraversable cell (a summed-area-table look-up) is clear without tracing it; only the
    others are traced cell by cell (:func:`path_cells`). A vertex off the grid fails.

    Parameters
    ----------
    grid : Grid
        The grid.
    traversable : numpy.ndarray
        Grid-shaped boolean mask of the cells a motion may cross.
    path : numpy.ndarray
        ``(S + 1, n, d)`` polyline vertices (``System.path``).

    Returns
    -------
    numpy.ndarray
        ``(n,)`` booleans.
    """
    trav = np.asarray(traversable, bool).reshape(grid.shape)
    g = to_index_coords(grid, path)
    n = g.shape[1]
    lo = np.floor(g.min(axis=0))
    hi = np.floor(g.max(axis=0))
    counts = np.asarray(grid.counts)
    on_grid = np.all(np.isfinite(lo) & np.isfinite(hi) & (lo >= 0) & (hi < counts), axis=1)
    clear = np.zeros(n, bool)
    rows = np.flatnonzero(on_grid)
    if rows.size == 0:
        return clear
    blocked = np.pad((~trav).astype(np.int64), [(1, 0)] * trav.ndim)
    for axis in range(trav.ndim):
        blocked = np.cumsum(blocked, axis=axis)
    inside = box_counts(blocked, lo[rows].astype(np.int64), hi[rows].astype(np.int64))
    clear[rows[inside == 0]] = True
    hard = rows[inside > 0]
    if hard.size:
        cells = path_cells(grid, path[:, hard])
        flat = trav.reshape(-1)
        ok = np.where(cells >= 0, flat[np.maximum(cells, 0)], cells == -2)
        clear[hard] = ok.all(axis=1)
    return clear


def path_offsets(grid: Grid, start_cell: np.ndarray, path: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Cell offsets, relative to each start cell, of every cell each polyline crosses.

    Returns ``(offsets (n, K, d), valid (n, K))``; no bounds are applied (the caller decides
    what lies off the grid). ``start_cell`` is ``(n, d)`` integer cells in state-axis order.

    Parameters
    ----------
    grid : Grid
        The grid.
    start_cell : numpy.ndarray
        ``(n, d)`` integer start cells, state-axis order.
    path : numpy.ndarray
        ``(S + 1, n, d)`` polyline vertices.

    Returns
    -------
    tuple of numpy.ndarray
        ``offsets (n, K, d)`` and ``valid (n, K)``.
    """
    g = to_index_coords(grid, path)
    parts, masks = [], []
    for s in range(len(g) - 1):
        cells, valid = segment_cells(g[s], g[s + 1])
        parts.append(cells - np.asarray(start_cell)[:, None, :])
        masks.append(valid)
    return np.concatenate(parts, axis=1), np.concatenate(masks, axis=1)


def segment_cells_2d(grid: Grid, x0: float, y0: float, x1: float, y1: float) -> list[int]:
    """Flat cells (``-1`` off the grid) crossed by one 2-D segment, in order; scalar Python.

    The same pieces as :func:`segment_cells` (grid-line crossings, midpoint cells, zero-length
    pieces dropped), for the planner's one-step checks where numpy's overhead dominates.

    Parameters
    ----------
    grid : Grid
        A 2-D grid.
    x0, y0, x1, y1 : float
        The segment's end points in metres.

    Returns
    -------
    list of int
        Flat cells in order along the segment.
    """
    ox, oy = grid.origin
    rx, ry = grid.resolution
    nx, ny = grid.counts
    gx0, gy0 = (x0 - ox) / rx, (y0 - oy) / ry
    dx, dy = (x1 - ox) / rx - gx0, (y1 - oy) / ry - gy0
    if not all(map(math.isfinite, (gx0, gy0, dx, dy))) or abs(dx) + abs(dy) > 4 * (nx + ny):
        return [-1]
    cuts = [0.0, 1.0]
    for g, dg in ((gx0, dx), (gy0, dy)):
        if dg == 0.0:
            continue
        lo, hi = min(g, g + dg), max(g, g + dg)
        k = math.floor(lo) + 1
        while k <= hi:
            cuts.append((k - g) / dg)
            k += 1
    cuts.sort()
    out: list[int] = []
    for a, b in zip(cuts, cuts[1:]):
        if b - a <= _MIN_PIECE:
            continue
        t = 0.5 * (a + b)
        j, i = math.floor(gx0 + t * dx), math.floor(gy0 + t * dy)
        out.append(i * nx + j if 0 <= j < nx and 0 <= i < ny else -1)
    if not out:  # a zero-length motion stays in its cell
        j, i = math.floor(gx0), math.floor(gy0)
        out.append(i * nx + j if 0 <= j < nx and 0 <= i < ny else -1)
    return out
