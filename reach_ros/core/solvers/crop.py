"""Solving on the part of the grid that can matter, and embedding the result back.

Only the continue set's values are computed; every other cell's value is fixed by the problem
(1 on ``ones``, else 0; V_N = 1_final). A continue cell's expectation reads cells within the
kernel's reach, so the bounding box of the continue set grown by that reach holds everything
a solve touches: solving there and filling the fixed values in around it gives the same table
(values and policies) as solving on the whole grid. On a map_server map that is mostly
unknown, that box is a small fraction of the grid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..grid import Grid
from ..problems import Problem
from ..tables import ValueTable

__all__ = ["Crop", "crop_summary", "crop_to_continue_set", "describe_crop"]


@dataclass(frozen=True)
class Crop:
    """A box of whole cells of ``full``: cells ``start[d] .. start[d] + grid.counts[d] - 1``.

    Parameters
    ----------
    full : Grid
        The whole grid.
    grid : Grid
        The box as a grid of its own (same resolution, shifted origin).
    start : tuple of int
        First cell of the box per state axis.
    """

    full: Grid
    grid: Grid
    start: tuple[int, ...]

    @property
    def slices(self) -> tuple[slice, ...]:
        """Index of the box in grid-shaped arrays (array axes are the state axes reversed)."""
        return tuple(slice(s, s + c) for s, c in zip(self.start[::-1], self.grid.shape))

    def cut(self, array: np.ndarray) -> np.ndarray:
        """The box of a grid-shaped array (trailing axes are the grid's).

        Parameters
        ----------
        array : numpy.ndarray
            Shape ``(..., *full.shape)``.

        Returns
        -------
        numpy.ndarray
            Shape ``(..., *grid.shape)`` (a view).
        """
        return array[(Ellipsis, *self.slices)]

    def embed(self, table: ValueTable, problem: Problem, safe_mask: np.ndarray,
              target_mask: np.ndarray) -> ValueTable:
        """The table of the whole grid from the box's table.

        Parameters
        ----------
        table : ValueTable
            Solved on :attr:`grid`.
        problem : Problem
            Its problem (fixes the values outside the box).
        safe_mask, target_mask : numpy.ndarray
            A and T on the whole grid.

        Returns
        -------
        ValueTable
            Values and policies on :attr:`full` (policy -1 outside the box), with
            ``metadata["grid"]`` the whole grid and ``metadata["crop"]`` the box.
        """
        final, ones, _ = problem.sets(safe_mask, target_mask)
        n = table.horizon
        values = np.empty((n + 1, *self.full.shape))
        values[:n] = ones
        values[n] = final
        self.cut(values)[...] = table.values
        policy = np.full((n, *self.full.shape), -1, np.int16)
        self.cut(policy)[...] = table.policy
        meta = dict(table.metadata)
        meta["grid"] = self.full.to_dict()
        meta["crop"] = {"start": list(self.start), "counts": list(self.grid.counts)}
        return ValueTable(values, policy, table.actions, safe_mask, target_mask, meta,
                          action_units=table.action_units)


def crop_to_continue_set(grid: Grid, cont: np.ndarray, reach: int) -> Crop | None:
    """The bounding box of ``cont`` grown by ``reach`` cells, or None where it is the grid.

    Parameters
    ----------
    grid : Grid
        The whole grid.
    cont : numpy.ndarray
        The problem's continue set, grid-shaped boolean.
    reach : int
        The kernel's reach in cells: no transition (nor swept motion) from a cell leaves the
        box of that half-width around it.

    Returns
    -------
    Crop or None
        None where the box is the whole grid or the continue set is empty.
    """
    idx = np.nonzero(np.asarray(cont, bool).reshape(grid.shape))
    if len(idx[0]) == 0:
        return None
    counts = np.asarray(grid.counts)
    # array axes are the state axes reversed
    lo = np.array([int(i.min()) for i in idx][::-1]) - reach
    hi = np.array([int(i.max()) for i in idx][::-1]) + reach
    lo, hi = np.maximum(lo, 0), np.minimum(hi, counts - 1)
    size = hi - lo + 1
    if np.array_equal(size, counts):
        return None
    origin = tuple(o + int(s) * r for o, s, r in zip(grid.origin, lo, grid.resolution))
    return Crop(grid, Grid(origin, grid.resolution, tuple(int(v) for v in size)),
                tuple(int(v) for v in lo))


def describe_crop(full_counts: Sequence[int], start: Sequence[int] | None = None,
                  counts: Sequence[int] | None = None) -> str:
    """How many cells a solve works on, in words for logs, ``reach-ros info`` and
    ``/diagnostics`` (a grid's cell count alone overstates the work on a mostly-unknown map).

    Parameters
    ----------
    full_counts : sequence of int
        Cells per axis of the whole grid.
    start, counts : sequence of int or None
        The box's first cell and cells per axis (:class:`Crop`); None: no crop.

    Returns
    -------
    str
        e.g. ``12,190 of 147,456 cells (8.3 %; the continue set's box grown by the kernel's
        reach: 115 x 106 cells from cell (3, 4))`` or ``the whole grid (147,456 cells)``.
    """
    total = math.prod(int(c) for c in full_counts)
    if counts is None:
        return f"the whole grid ({total:,} cells)"
    solved = math.prod(int(c) for c in counts)
    return (f"{solved:,} of {total:,} cells ({100.0 * solved / max(total, 1):.1f} %; the "
            f"continue set's box grown by the kernel's reach: "
            f"{' x '.join(str(int(c)) for c in counts)} cells from cell "
            f"({', '.join(str(int(s)) for s in start or ())}))")


def crop_summary(metadata: Mapping) -> str:
    """:func:`describe_crop` of a table's metadata.

    Parameters
    ----------
    metadata : Mapping
        A table's metadata: ``grid`` (the whole grid) and, where the solve was cropped,
        ``crop`` (the box's ``start`` and ``counts``).

    Returns
    -------
    str
        The cells solved on, against the grid's.
    """
    crop = metadata.get("crop") or {}
    return describe_crop(metadata["grid"]["counts"], crop.get("start"), crop.get("counts"))
