"""The heading robot's bound operator on the sub-box lattice (the package docstring's construction).

:func:`interval_masses` rounds the wrapped-normal mass of each heading interval down (lower
bound) and up (upper bound); :class:`HeadingBoundOperator` holds, per action, the stencil of
landing windows of the intervals and applies it to the window extremes of V, and computes the
swept semantics' blocked mass once per map.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter
from scipy.special import ndtr

from ..compiled import (
    blocked_cells,
    bound_rows,
    candidate_rows,
    run_split,
)
from ..grid import Grid
from ..systems import HeadingRobot
from .settings import MASS_MARGIN, PRODUCT_MARGIN, ROUND_REL, BoundError, BoundSettings

__all__ = ["HeadingBoundOperator", "interval_masses", "window_cells"]


def interval_masses(robot: HeadingRobot, n_intervals: int) -> tuple[np.ndarray, np.ndarray]:
    """Wrapped-normal masses of the heading intervals, ``(low, up)`` each ``(n_I, m)``.

    ``p_I(u) = sum_k Phi((b - u + 2 pi k)/sigma) - Phi((a - u + 2 pi k)/sigma)`` over the wraps
    within 8 sigma; ``low`` subtracts :data:`MASS_MARGIN` and clips at 0 (the
    wraps left out only lower the total, sound for a lower bound), ``up`` adds it and adds the
    mass beyond the wraps (2 Phi(-8 sigma / sigma) per side, bounded by 1e-15) to every
    interval. For sigma = 0 the interval holding u gets mass 1.

    Parameters
    ----------
    robot : HeadingRobot
        Its actions and heading noise.
    n_intervals : int
        Equal heading intervals partitioning [0, 2 pi).

    Returns
    -------
    low, up : ndarray (n_intervals, m)
        Masses rounded down and up.
    """
    edges = 2 * np.pi * np.arange(n_intervals + 1) / n_intervals
    a, b = edges[:-1, None], edges[1:, None]
    u = np.mod(robot.actions[:, 0], 2 * np.pi)[None, :]
    sigma = robot.heading_noise_std
    if sigma == 0:
        p = ((a <= u) & (u < b)).astype(float)
        return p, p.copy()
    n_wrap = int(np.ceil(8 * sigma / (2 * np.pi))) + 1
    p = np.zeros((n_intervals, robot.n_actions))
    for k in range(-n_wrap, n_wrap + 1):
        shift = 2 * np.pi * k
        p += ndtr((b - u + shift) / sigma) - ndtr((a - u + shift) / sigma)
    low = np.clip(p - MASS_MARGIN * (2 * n_wrap + 1), 0.0, 1.0)
    up = np.clip(p + MASS_MARGIN * (2 * n_wrap + 1) + 1e-15, 0.0, 1.0)
    return low, up


def _arc_hull(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, ...]:
    """Exact ranges of sin and cos over the heading intervals [lo, hi] within [0, 2 pi]."""
    s = np.stack([np.sin(lo), np.sin(hi)])
    c = np.stack([np.cos(lo), np.cos(hi)])
    s_lo, s_hi = s.min(axis=0), s.max(axis=0)
    c_lo, c_hi = c.min(axis=0), c.max(axis=0)

    def inside(t: float) -> np.ndarray:
        return (lo < t) & (t < hi)

    s_hi = np.where(inside(np.pi / 2), 1.0, s_hi)
    s_lo = np.where(inside(3 * np.pi / 2), -1.0, s_lo)
    c_lo = np.where(inside(np.pi), -1.0, c_lo)
    c_hi = np.where(inside(0.0) | inside(2 * np.pi), 1.0, c_hi)
    return s_lo, s_hi, c_lo, c_hi


def _window(b_lo: np.ndarray, b_hi: np.ndarray, d_lo: np.ndarray, d_hi: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Anchor and width (per axis) of the open cells that the box [b_lo + d_lo, b_hi + d_hi]
    meets, rounded outwards rigorously: the displacements by :data:`ROUND_REL` relative (sin,
    cos and the products are within a few ulps), the sums by one ulp, except that a
    displacement that is exactly >= 0 (<= 0) never moves the lower (upper) edge below (above)
    the sub-box's own edge. A box edge exactly on a grid line does not meet the cell beyond it
    (open cells: boundaries carry no probability)."""
    d_down = d_lo - ROUND_REL * np.abs(d_lo)
    d_up = d_hi + ROUND_REL * np.abs(d_hi)
    lo = np.nextafter(b_lo + d_down, -np.inf)
    lo = np.where(d_down >= 0, np.maximum(lo, b_lo), lo)
    hi = np.nextafter(b_hi + d_up, np.inf)
    hi = np.where(d_up <= 0, np.minimum(hi, b_hi), hi)
    first = np.floor(lo).astype(np.int64)
    last = np.ceil(hi).astype(np.int64) - 1
    return first, last - first + 1


def window_cells(b_lo: np.ndarray, b_hi: np.ndarray, d_lo: np.ndarray, d_hi: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The window rule of the landing boxes on any number of axes (the unicycle's operator
    uses it on x, y and yaw): the open lattice cells the box [b_lo + d_lo, b_hi + d_hi] meets,
    rounded outwards rigorously (``_window``).

    Parameters
    ----------
    b_lo, b_hi : numpy.ndarray
        The sub-box's corners, in lattice cells.
    d_lo, d_hi : numpy.ndarray
        The displacement box, in lattice cells, the last axis one entry per state axis.

    Returns
    -------
    first, width : numpy.ndarray
        Per axis the first cell met and the number of cells.
    """
    return _window(b_lo, b_hi, d_lo, d_hi)


@dataclass
class HeadingBoundOperator:
    """The map-free part of the bound operator on the sub-box lattice (one box per lattice
    cell): the stencil of window columns per action, and the windows of the blocked mass.

    ``grid`` is the lattice (the table's grid, ``settings.subboxes`` times finer per axis);
    ``shapes`` lists the window widths (wx, wy); ``columns`` (n_cols, 3) the (shape id, ox,
    oy) of the stencil; ``w_low``/``w_up`` (m, n_cols) the interval masses gathered on them.
    ``landing`` and ``sector`` hold per interval the landing window and the windows of the
    pieces of the swept motion (anchors and widths in lattice cells).
    """

    grid: Grid
    robot: HeadingRobot
    settings: BoundSettings
    shapes: list[tuple[int, int]]
    columns: np.ndarray
    w_low: np.ndarray
    w_up: np.ndarray
    p_low: np.ndarray
    landing: tuple[np.ndarray, np.ndarray]  # anchors (n_I, 2), widths (n_I, 2)
    sector: tuple[np.ndarray, np.ndarray]  # per piece of the motion: (n_I, K, 2) each
    reach: int = field(init=False)

    def __post_init__(self) -> None:
        anchors = np.concatenate([self.landing[0].reshape(-1, 2),
                                  self.sector[0].reshape(-1, 2)])
        ends = np.concatenate([(self.landing[0] + self.landing[1]).reshape(-1, 2),
                               (self.sector[0] + self.sector[1]).reshape(-1, 2)])
        self.reach = int(max(np.abs(anchors).max(initial=0), np.abs(ends).max(initial=0))) + 1

    @property
    def n_actions(self) -> int:
        return self.robot.n_actions

    @classmethod
    def build(cls, robot: HeadingRobot, grid: Grid, settings: BoundSettings | None = None
              ) -> HeadingBoundOperator:
        """Precompute the stencils for ``robot`` on the sub-box lattice of
        ``grid`` (:meth:`BoundSettings.lattice`)."""
        if grid.ndim != 2:
            raise BoundError("the heading robot's bounds need a 2-D grid")
        settings = settings or BoundSettings()
        lattice = settings.lattice(grid)
        n_i = settings.intervals
        L = robot.step_length
        rx, ry = lattice.resolution
        edges = 2 * np.pi * np.arange(n_i + 1) / n_i
        s_lo, s_hi, c_lo, c_hi = _arc_hull(edges[:-1], edges[1:])
        d_lo = np.stack([L * s_lo / rx, L * c_lo / ry], axis=1)  # (n_I, 2), in lattice cells
        d_hi = np.stack([L * s_hi / rx, L * c_hi / ry], axis=1)
        b_lo, b_hi = np.zeros(2), np.ones(2)  # the box: one lattice cell
        land = _window(b_lo, b_hi, d_lo, d_hi)
        # the swept set {x + t L e(theta)}: t in [0, 1] cut into pieces of at most one
        # lattice cell, each piece in B + the exact box of {t e(theta): t in [t0, t1], theta in I}
        pieces = max(1, int(np.ceil(L / min(rx, ry))))
        t = np.arange(pieces + 1) / pieces
        t0, t1 = t[:-1, None, None], t[1:, None, None]  # (K, 1, 1)
        p_lo = np.minimum(t0 * d_lo, t1 * d_lo)
        p_hi = np.maximum(t0 * d_hi, t1 * d_hi)
        sect = tuple(np.moveaxis(a, 0, 1) for a in _window(b_lo, b_hi, p_lo, p_hi))
        p_low, p_up = interval_masses(robot, n_i)
        anchor, width = land
        shapes_arr, shape_id = np.unique(width, axis=0, return_inverse=True)
        keys = np.concatenate([shape_id.reshape(-1, 1), anchor], axis=1)
        columns, col_id = np.unique(keys, axis=0, return_inverse=True)
        onehot = np.zeros((len(columns), n_i))
        onehot[col_id.reshape(-1), np.arange(n_i)] = 1.0
        w_low, w_up = (onehot @ p_low).T, (onehot @ p_up).T  # (m, n_cols)
        shapes = [(int(w[0]), int(w[1])) for w in shapes_arr]
        return cls(lattice, robot, settings, shapes, columns.astype(np.int64), w_low, w_up,
                   p_low, land, sect)

    # -- map-dependent part ---------------------------------------------------------------
    def blocked_mass(self, safe_low: np.ndarray, live: np.ndarray) -> np.ndarray:
        """``(m, n_lattice_cells)``: per action, the lower-rounded mass of the intervals
        whose swept box meets a lattice cell outside ``safe_low`` (or the grid) while their
        landing window holds no cell outside ``live`` (cells whose value may be nonzero;
        where it does, the window minimum is 0 already) - the mass the lower bound charges 0
        (module docstring).

        Only cells within reach of an unsafe cell can be blocked, and only cells in ``live``
        are filled (elsewhere the mass is 0: the value there is 0 whatever Q). The footprint of an
        interval (the union of its pieces' windows) is 4-connected and holds its own cell, so
        from a safe cell it meets the unsafe set exactly where it meets the unsafe cells with
        a safe 4-neighbour: per cell, the intervals whose footprint holds such a cell's offset
        are OR-ed as bit sets (:func:`reach_ros.core.compiled.blocked_cells`); from an unsafe
        cell every interval is blocked."""
        grid, r = self.grid, self.reach
        m = self.n_actions
        out = np.zeros((m, grid.n_cells))
        unsafe = np.pad(~np.asarray(safe_low, bool), r, constant_values=True)
        near = maximum_filter(unsafe.astype(np.uint8), size=2 * r + 1)[r:-r, r:-r]
        # a cell outside live keeps V = 0 whatever its Q: its blocked mass is never used
        cells = np.flatnonzero((near.astype(bool) & np.asarray(live, bool)).reshape(-1))
        if cells.size == 0:
            return out
        safe_nb = np.zeros_like(unsafe)
        safe = ~unsafe
        safe_nb[1:] |= safe[:-1]
        safe_nb[:-1] |= safe[1:]
        safe_nb[:, 1:] |= safe[:, :-1]
        safe_nb[:, :-1] |= safe[:, 1:]
        ys, xs = np.nonzero(unsafe & safe_nb)  # the border, row by row, x ascending
        row_ptr = np.concatenate([[0], np.cumsum(np.bincount(ys, minlength=unsafe.shape[0]))])
        dead = np.pad(~np.asarray(live, bool), r, constant_values=True)
        dead_sum = np.pad(dead.astype(np.int32), [(1, 0), (1, 0)]).cumsum(0).cumsum(1)
        (ax, ay), (wx, wy) = self.landing[0].T, self.landing[1].T
        cum_p = np.concatenate([np.zeros((1, m)), np.cumsum(self.p_low, axis=0)])
        # each prefix sum is within n_I eps of the exact one (all terms >= 0, total <= 1)
        run_margin = (2 * len(self.p_low) + 2) * float(np.finfo(float).eps)
        bits, span = self._offset_bits()
        run_split(blocked_cells, cells.size, cells, unsafe, row_ptr.astype(np.int64),
                  xs.astype(np.int64), r, bits, span,
                  *(np.ascontiguousarray(a) for a in (ax, ay, wx, wy)), dead_sum, cum_p,
                  run_margin, out)
        return out * (1.0 + PRODUCT_MARGIN)

    def _offset_bits(self) -> tuple[np.ndarray, np.ndarray]:
        """``(2R + 1, 2R + 1, n_words)`` uint64: bit I set at ``[dy + R, dx + R]`` where
        the footprint of interval I (the union of its pieces' windows) holds (dx, dy); and
        ``(2R + 1, 2R + 1, 2)`` int64, the range of words of each offset that hold a set bit.
        Map free: built once per operator."""
        if "_bits" in self.__dict__:
            return self.__dict__["_bits"]
        r = self.reach
        d = np.arange(-r, r + 1)
        anchors, widths = self.sector  # (n_I, K, 2) each
        foot = np.zeros((len(anchors), 2 * r + 1, 2 * r + 1), bool)
        for k in range(anchors.shape[1]):
            (px, py), (qx, qy) = anchors[:, k].T, widths[:, k].T
            in_x = (px[:, None] <= d) & (d < (px + qx)[:, None])
            in_y = (py[:, None] <= d) & (d < (py + qy)[:, None])
            foot |= in_y[:, :, None] & in_x[:, None, :]
        packed = np.packbits(foot, axis=0, bitorder="little")  # (bytes, side, side)
        n_bytes = -(-packed.shape[0] // 8) * 8
        packed = np.pad(packed, [(0, n_bytes - packed.shape[0]), (0, 0), (0, 0)])
        bits = np.ascontiguousarray(packed.transpose(1, 2, 0)).view("<u8").astype(np.uint64)
        nonzero = bits != 0
        any_set = nonzero.any(axis=2)
        span = np.stack([np.where(any_set, nonzero.argmax(axis=2), 0),
                         np.where(any_set, bits.shape[2] - nonzero[..., ::-1].argmax(axis=2), 0)],
                        axis=2).astype(np.int64)
        self.__dict__["_bits"] = bits, span
        return bits, span

    # -- the one-step operator ------------------------------------------------------------
    def window_extremes(self, v: np.ndarray, lower: bool) -> np.ndarray:
        """``(n_shapes, ny + 2R, nx + 2R)`` float32: per window shape, the min (``lower``)
        or max of v over the window anchored at each lattice cell, the lattice padded by
        R = reach zeros (off the grid, V = 0). Separable: the extremes over wx columns are
        taken once per width, then over wy rows per shape."""
        vp = np.pad(np.asarray(v, np.float32).reshape(self.grid.shape), self.reach)
        op = np.minimum if lower else np.maximum

        def grow(a: np.ndarray, axis: int) -> np.ndarray:
            """The extreme of each entry and the next along ``axis`` (0 beyond the end)."""
            out = a.copy()
            a_, o_ = np.swapaxes(a, axis, -1), np.swapaxes(out, axis, -1)
            op(a_[..., :-1], a_[..., 1:], out=o_[..., :-1])
            op(a_[..., -1], 0.0, out=o_[..., -1])
            return out

        by_width = {1: vp}
        for w in range(2, max(wx for wx, _ in self.shapes) + 1):
            by_width[w] = grow(by_width[w - 1], 1)
        out = np.empty((len(self.shapes), *vp.shape), np.float32)
        for k, (wx, wy) in enumerate(self.shapes):
            acc = by_width[wx]
            for _ in range(1, wy):
                acc = grow(acc, 0)
            out[k] = acc
        return out

    def q_values(self, v: np.ndarray, lower: bool, blocked: np.ndarray | None = None
                 ) -> np.ndarray:
        """Q_low (``lower``: rounded down, minus the blocked mass) or Q_up (rounded up) of
        each lattice cell against V_{k+1} = ``v`` on the lattice, shaped ``(m, *shape)``.

        The stencil product is a compiled loop over rows (:func:`reach_ros.core.compiled.
        bound_rows`) in float32, rows whose window extremes within reach are all 0 skipped.
        It stays sound by the classic error bound for sums of non-negative terms: with unit
        round-off u and k terms, each input rounded once to float32, the computed sum lies
        within a relative gamma_{k+2} = (k + 2) u / (1 - (k + 2) u) of the exact one whatever
        the summation order; the lower bound is scaled down by that much and the upper bound
        up by twice that (:meth:`margin`)."""
        ext, live, scale, extra = self._product_inputs(v, lower, blocked)
        out = np.empty((self.n_actions, *self.grid.shape))
        run_split(bound_rows, self.grid.shape[0], ext, *self._columns(), self._weights32(lower),
                  self.reach, live, scale, extra, out)
        return out

    def candidate_values(self, v: np.ndarray, lower: bool, blocked: np.ndarray | None,
                         cand: np.ndarray, screen: np.ndarray, g: int) -> np.ndarray:
        """:meth:`q_values` for each cell's candidate actions only, each tightened by the
        cell's screening bound (:func:`reach_ros.core.compiled.candidate_rows`).

        Parameters
        ----------
        v : numpy.ndarray
            V_{k+1} on the lattice.
        lower : bool
            Lower (else upper) bound.
        blocked : numpy.ndarray or None
            The blocked mass on the lattice (lower bound, swept semantics).
        cand : numpy.ndarray
            ``(k, *cells)`` int64 distinct candidate actions per cell of the table's grid.
        screen : numpy.ndarray
            ``(m, *screening lattice)`` the screening boxes' bounds per action.
        g : int
            Lattice cells per screening box and axis.

        Returns
        -------
        numpy.ndarray
            ``(k, *lattice)``: the j-th candidate's bound on each lattice cell.
        """
        ext, live, scale, extra = self._product_inputs(v, lower, blocked)
        out = np.empty((cand.shape[0], *self.grid.shape))
        run_split(candidate_rows, self.grid.shape[0], ext, *self._columns(),
                  self._weights32(lower), self.reach, live, cand, self.settings.subboxes, g,
                  scale, extra, screen, lower, out)
        return out

    def _product_inputs(self, v: np.ndarray, lower: bool, blocked: np.ndarray | None
                        ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """The window extremes, the live rows (some extreme within reach is nonzero), the
        margin's scale and the blocked mass to subtract (``(0, 0)`` for none)."""
        r = self.reach
        ext = self.window_extremes(v, lower)
        oy = self.columns[:, 2]
        nonzero = np.concatenate([[0], np.cumsum(ext.any(axis=(0, 2)))])
        first = r + np.arange(self.grid.shape[0]) + oy.min()
        live = nonzero[first + (oy.max() - oy.min()) + 1] > nonzero[first]
        gamma = self.margin()
        extra = blocked if lower and blocked is not None else np.zeros((0, 0))
        return ext, live, 1.0 - gamma if lower else 1.0 + 2.0 * gamma, extra

    def _columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The stencil columns' shape ids, x and y offsets, contiguous (built once)."""
        if "_cols" not in self.__dict__:
            self.__dict__["_cols"] = tuple(np.ascontiguousarray(self.columns[:, i])
                                           for i in range(3))
        return self.__dict__["_cols"]

    def margin(self) -> float:
        """gamma_{k+2} for the k stencil columns in float32, plus one float64 ulp for the
        scaling itself (:meth:`q_values`)."""
        u = float(np.finfo(np.float32).eps) / 2
        k2 = len(self.columns) + 2
        return k2 * u / (1.0 - k2 * u) + float(np.finfo(float).eps)

    def _weights32(self, lower: bool) -> np.ndarray:
        key = "_w32_low" if lower else "_w32_up"
        if key not in self.__dict__:
            w = self.w_low if lower else self.w_up
            self.__dict__[key] = np.ascontiguousarray(w, dtype=np.float32)
        return self.__dict__[key]
