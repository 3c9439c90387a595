"""The heading robot's kernel integrated exactly over the Gaussian heading noise.

From a start point the end point of the step moves along a circle; its crossings with the
cell boundaries (and, for swept semantics, the headings through cell corners) split the
headings into arcs that each land in one cell and cross one set of cells, each weighted by the
wrapped normal CDF.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from ..grid import Grid
from ..motion import segment_cells
from ..systems import HeadingRobot
from .base import check_path, check_start
from .sampled import offsets_from_displacement
from .stencil import StencilKernel
from .swept import MotionStencil, SweptStencilKernel

__all__ = ["quadrature_kernel"]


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
    check_path(path, traversable, grid)
    check_start(start)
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
        arc_off = offsets_from_displacement((end - begin) * np.asarray(grid.resolution), grid)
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
