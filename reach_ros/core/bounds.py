"""Sound lower and upper bounds on the continuous system's probabilities (issue 9).

The gridded value is an estimate (every start point of a cell behaves like its centre or like
the cell average). This module computes, for the heading robot, tables V_low <= W <= V_up
where W is the continuous system's probability from *every* start point of the cell, by the
induction of issue 9 ("The construction that works"), carried on a **sub-box lattice**: each
cell C is split into s x s sub-boxes B (``BoundSettings.subboxes``), and the bound is kept
per sub-box. If V_low,k+1(B') <= W_k+1(x') for every x' in every sub-box B', then

    V_low,k(B) = min_{x in B}  sum_I p_I(u*) min_{B' met from x under I} V_low,k+1(B'),
    u*(C)      = argmax_u  min_{B in C}  (the same sum with u),

is again a lower bound on every x in B under the cell-wise policy u* (induction), and the
table serves V_low(C) = min_{B in C} V_low(B). Keeping the bound per sub-box matters: a bound
kept per cell lets the adversary move the robot anywhere inside its landing cell at every
step (measured: 0.68 / 0.77 of the nominal Omega(0.9) kept at 20 / 40 steps at 0.5 m cells);
per sub-box it can move it only inside a sub-box (0.81 / 0.89 with s = 2).

* **Heading intervals** I: ``n_I`` equal intervals of [0, 2 pi) shared by all actions, with the
  wrapped normal mass p_I(u) = sum_k Phi((b - u + 2 pi k)/sigma) - Phi((a - u + 2 pi k)/sigma)
  rounded down (lower bound; the mass that falls short of 1 counts 0) or up (upper bound).
* **Landing box**: for x in B and theta in I the landing point lies in B + hull(arc_L(I)), the
  exact bounding box of the arc (end points plus the axis extremes inside I), rounded outwards
  rigorously (:func:`_window`). The open sub-boxes it meets, relative to B, are a small window
  (anchor, width): the min (max for V_up) of V over it stands for the interval.
* **Policy and ties**: u* is read by :class:`reach_ros.core.policy.PolicyPass` from the cell's
  worst sub-box; the sub-box values are the worst over every action within the tie tolerance
  (the rule's candidates), so they hold whichever of them the rule picks.
* **Swept semantics**: the motion from x in B with theta in I lies in B + hull({0} u arc(I)),
  cut into pieces of one sub-box length. Where a piece's box meets a sub-box that is not
  certainly safe (or leaves the grid), the lower bound charges the interval 0. It does so as
  ``landing part - blocked mass``: since ell <= 1, ``sum_I p_I ell_I clear_I >= sum_I p_I
  ell_I - sum_I p_I (1 - clear_I)``, and intervals whose landing window meets a sub-box with
  V = 0 at every stage (outside ones u continue, or off the grid) are not charged twice. The
  blocked mass is map dependent but stage independent, so it is computed once per solve. The
  upper bound ignores blocking (blocking only removes mass).
* **Translation invariance**: on the lattice the operator is one stencil per action over the
  window-min arrays ``Vmin_shape`` (``Vmin_shape[b] = min of V over the window anchored at
  b``), applied as one matrix product of the stencil weights with the shifted window-min
  arrays (im2col), chunked over rows. The product runs in float32; every term is
  non-negative, so its round-off is at most gamma_{k+2} relative (k terms, each input rounded
  once), and the lower bound is scaled down and the upper bound up by that much
  (:meth:`HeadingBoundOperator.margin`, about 1e-5 per step for the paper's robot).
* **Classification**: the lower bound uses sub-boxes wholly in the safe set / target
  (:func:`reach_ros.core.regions.cell_classes` ``inner`` on the lattice), the upper bound
  sub-boxes that may meet them (``outer``); the problem's (final, ones, continue) sets are
  taken on each.

What is guaranteed: the continuous heading robot under the model's noise, from every start
point of the cell, following the cell-wise robust policy (:attr:`BoundTables.policy`), has
probability >= V_low (max problems; for min problems the robust policy minimises V_up and
V_low bounds every policy from below). What is not: model error (the real noise, step length
and map).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter
from scipy.special import ndtr

from .bounds_linear import LinearBoundOperator, noise_boxes
from .grid import Grid
from .lp import available_memory
from .policy import PolicyPass
from .problems import Problem, as_problem, check_horizon
from .regions import Region, cell_classes
from .systems import DoubleIntegrator, HeadingRobot, LinearGaussian, System

__all__ = [
    "BOUND_MODES",
    "BoundError",
    "BoundSettings",
    "BoundTables",
    "HeadingBoundOperator",
    "bound_memory_bytes",
    "block_reduce",
    "bound_sets",
    "check_bounds",
    "check_bounds_system",
    "interval_masses",
    "solve_bounds",
]

#: the ``bounds`` parameter: none, the lower bound only, or both bounds
BOUND_MODES = ("none", "lower", "both")
#: relative outward rounding of every displacement (sin/cos within 1 ulp, two products)
ROUND_REL = 8 * np.finfo(float).eps
#: relative margin applied to every stencil product (k eps for k <= 10^4 terms is ~1e-12)
PRODUCT_MARGIN = 1e-11
#: absolute margin on each interval's normal mass (ndtr is accurate to ~1e-16)
MASS_MARGIN = 1e-14
#: pieces of the swept motion per cell length (finer pieces hug a diagonal motion closer)
PIECES_PER_CELL = 1
#: cells per chunk of the stencil product (bounds the im2col buffer)
_CHUNK_BYTES = 64 << 20


class BoundError(ValueError):
    """Bounds cannot be certified for this system, or would not fit in memory."""


@dataclass(frozen=True)
class BoundSettings:
    """``subboxes`` s (each cell split into s x s sub-boxes: the lattice the bounds are
    computed on) and ``intervals`` n_I (of the heading)."""

    subboxes: int = 2
    intervals: int = 720

    def __post_init__(self) -> None:
        for name in ("subboxes", "intervals"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"bounds.{name} must be a positive integer, got {v!r}")

    def lattice(self, grid: Grid) -> Grid:
        """The sub-box lattice of ``grid``: same origin, ``subboxes`` times finer per axis."""
        s = self.subboxes
        return Grid(grid.origin, tuple(r / s for r in grid.resolution),
                    tuple(c * s for c in grid.counts))


def check_bounds_system(system: System, path: str = "landing") -> HeadingRobot | LinearGaussian:
    """The system, or :class:`BoundError` where no certificate exists here: user callables
    (no model to certify), and swept semantics for a linear-Gaussian system whose motion
    within the step is not known (only the double integrator's is).

    Parameters
    ----------
    system : System
        The system a bound is asked for.
    path : str
        ``landing`` or ``swept``.

    Returns
    -------
    HeadingRobot or LinearGaussian
        The same object, when it can be certified.
    """
    if isinstance(system, HeadingRobot):
        return system
    if isinstance(system, LinearGaussian):
        if path == "swept" and not isinstance(system, DoubleIntegrator):
            raise BoundError("swept bounds need the motion within a step, which a generic "
                             "linear-Gaussian system does not define (the double integrator "
                             "does); use safety.path: landing or bounds.mode: none")
        if system.state_dim != 2:
            raise BoundError(f"linear-Gaussian bounds need a 2-D state, got {system.state_dim}")
        return system
    name = type(system).__name__
    if name == "CallableSystem":
        raise BoundError("bounds cannot be certified for a user-defined (callable) system: "
                         "its dynamics are opaque; set bounds.mode: none")
    raise BoundError(f"sound bounds are implemented for the heading robot and linear-Gaussian "
                     f"systems, not for {name}; set bounds.mode: none")


def interval_masses(robot: HeadingRobot, n_intervals: int) -> tuple[np.ndarray, np.ndarray]:
    """Wrapped-normal masses of the heading intervals, ``(low, up)`` each ``(n_I, m)``.

    ``p_I(u) = sum_k Phi((b - u + 2 pi k)/sigma) - Phi((a - u + 2 pi k)/sigma)`` over the wraps
    within 8 sigma (issue 9, item 1); ``low`` subtracts :data:`MASS_MARGIN` and clips at 0 (the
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
        """Precompute the stencils (issue 9, item 1) for ``robot`` on the sub-box lattice of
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
        landing window lies in ``live`` (cells whose value may be nonzero) - the mass the
        lower bound charges 0 (module docstring).

        Vectorised: per window width, the unsafe mask dilated by that window is one
        summed-area pass; a window at each cell is then one gather of it. An interval is
        blocked where any of its pieces is, and intervals with the same windows are summed
        before one matrix product."""
        grid, r = self.grid, self.reach
        ny, nx = grid.shape
        m = self.n_actions
        out = np.zeros((m, grid.n_cells))
        unsafe = ~np.asarray(safe_low, bool)
        bad = np.pad(unsafe, r, constant_values=True)
        near = maximum_filter(bad.astype(np.uint8), size=2 * r + 1)[r:-r, r:-r].astype(bool)
        cells = np.flatnonzero(near.reshape(-1))
        if cells.size == 0:
            return out
        pieces = np.concatenate(self.sector, axis=2)  # (n_I, K, 4)
        landing = np.concatenate(self.landing, axis=1)  # (n_I, 4)
        piece_keys, piece_id = np.unique(pieces.reshape(-1, 4), axis=0, return_inverse=True)
        piece_id = piece_id.reshape(len(landing), -1)
        land_keys, land_id = np.unique(landing, axis=0, return_inverse=True)
        groups, inv = np.unique(np.concatenate([piece_id, land_id.reshape(-1, 1)], axis=1),
                                axis=0, return_inverse=True)
        group_p = np.zeros((len(groups), m))
        np.add.at(group_p, inv.reshape(-1), self.p_low)
        unsafe_at = _Dilations(unsafe, r, piece_keys[:, 2:])
        dead_at = _Dilations(~np.asarray(live, bool), r, land_keys[:, 2:])
        per_cell = len(piece_keys) + len(land_keys) + groups.size
        step = max(1, _CHUNK_BYTES // per_cell)
        for c0 in range(0, cells.size, step):
            chunk = cells[c0 : c0 + step]
            ii, jj = chunk // nx + r, chunk % nx + r
            piece_hit = unsafe_at.windows(piece_keys, ii, jj)  # (n_piece_keys, chunk)
            land_dead = dead_at.windows(land_keys, ii, jj)
            blocked = piece_hit[groups[:, :-1]].any(axis=1) & ~land_dead[groups[:, -1]]
            out[:, chunk] = group_p.T @ blocked
        return out * (1.0 + PRODUCT_MARGIN)

    # -- the one-step operator ------------------------------------------------------------
    def window_extremes(self, v: np.ndarray, lower: bool) -> np.ndarray:
        """``(n_shapes, ny + 2R, nx + 2R)`` float32: per window shape, the min (``lower``)
        or max of v over the window anchored at each lattice cell, the lattice padded by
        R = reach zeros (off the grid, V = 0)."""
        r = self.reach
        vp = np.pad(np.asarray(v, np.float32).reshape(self.grid.shape), r)
        op = np.minimum if lower else np.maximum
        out = np.zeros((len(self.shapes), *vp.shape), np.float32)
        for k, (wx, wy) in enumerate(self.shapes):
            acc = vp.copy()
            for dy in range(wy):
                for dx in range(wx):
                    if dx or dy:
                        shifted = np.zeros_like(vp)
                        shifted[: vp.shape[0] - dy, : vp.shape[1] - dx] = vp[dy:, dx:]
                        acc = op(acc, shifted)
            out[k] = acc
        return out

    def q_values(self, v: np.ndarray, lower: bool, blocked: np.ndarray | None = None
                 ) -> np.ndarray:
        """Q_low (``lower``: rounded down, minus the blocked mass) or Q_up (rounded up) of
        each lattice cell against V_{k+1} = ``v`` on the lattice, shaped ``(m, *shape)``.

        The stencil product runs in float32 (im2col over row chunks, then one matrix product
        per chunk). It stays sound by the classic error bound for sums of non-negative terms:
        with unit round-off u and k terms, each input rounded once to float32, the computed
        sum lies within a relative gamma_{k+2} = (k + 2) u / (1 - (k + 2) u) of the exact one
        whatever the summation order; the lower bound is scaled down by that much and the
        upper bound up by twice that (:meth:`margin`)."""
        r = self.reach
        ny, nx = self.grid.shape
        m, n_cols = self.n_actions, len(self.columns)
        ext = self.window_extremes(v, lower)
        weights = self._weights32(lower)
        gamma = self.margin()
        rows = max(1, _CHUNK_BYTES // (4 * nx * (n_cols + m)))
        out = np.empty((m, ny, nx))
        sid, ox, oy = self.columns[:, 0], self.columns[:, 1], self.columns[:, 2]
        for i0 in range(0, ny, rows):
            i1 = min(ny, i0 + rows)
            patch = np.empty((n_cols, i1 - i0, nx), np.float32)
            for c in range(n_cols):
                y0, x0 = r + i0 + oy[c], r + ox[c]
                patch[c] = ext[sid[c], y0 : y0 + (i1 - i0), x0 : x0 + nx]
            # float64 from here: the margin's scaling, the blocked mass and the clip, in place
            q = np.multiply(weights @ patch.reshape(n_cols, -1),
                            1.0 - gamma if lower else 1.0 + 2.0 * gamma, dtype=float)
            if lower and blocked is not None:
                np.subtract(q, blocked[:, i0 * nx : i1 * nx], out=q)
            np.maximum(q, 0.0, out=q)
            np.minimum(q, 1.0, out=q)
            out[:, i0:i1] = q.reshape(m, i1 - i0, nx)
        return out

    def margin(self) -> float:
        """gamma_{k+2} for the k stencil columns in float32, plus one float64 ulp for the
        scaling itself (:meth:`q_values`)."""
        u = float(np.finfo(np.float32).eps) / 2
        k2 = len(self.columns) + 2
        return k2 * u / (1.0 - k2 * u) + float(np.finfo(float).eps)

    def _weights32(self, lower: bool) -> np.ndarray:
        key = "_w32_low" if lower else "_w32_up"
        if key not in self.__dict__:
            self.__dict__[key] = (self.w_low if lower else self.w_up).astype(np.float32)
        return self.__dict__[key]


class _Dilations:
    """Per window width (wx, wy), ``mask`` (padded by ``r`` ones: off the grid counts as
    marked) dilated by the window: ``hit[y, x]`` = the window [x, x + wx) x [y, y + wy) of
    the padded mask holds a marked cell. One summed-area table, one pass per width."""

    def __init__(self, mask: np.ndarray, r: int, widths: np.ndarray):
        padded = np.pad(np.asarray(mask, bool), r, constant_values=True)
        table = np.pad(padded.astype(np.int32), [(1, 0), (1, 0)]).cumsum(0).cumsum(1)
        h, w = padded.shape
        self.widths = np.unique(np.asarray(widths).reshape(-1, 2), axis=0)
        self.hit = []
        for wx, wy in self.widths:
            ys, xs = np.arange(h - wy + 1)[:, None], np.arange(w - wx + 1)[None]
            d = np.zeros((h, w), bool)
            d[: h - wy + 1, : w - wx + 1] = (table[ys + wy, xs + wx] - table[ys, xs + wx]
                                             - table[ys + wy, xs] + table[ys, xs]) > 0
            self.hit.append(d)

    def windows(self, keys: np.ndarray, ii: np.ndarray, jj: np.ndarray) -> np.ndarray:
        """``(n_keys, n_cells)``: whether the window (ax, ay, wx, wy) anchored at each padded
        cell (ii, jj) holds a marked cell."""
        out = np.empty((len(keys), ii.size), bool)
        for k, wid in enumerate(self.widths):
            sel = np.flatnonzero((keys[:, 2] == wid[0]) & (keys[:, 3] == wid[1]))
            out[sel] = self.hit[k][ii[None] + keys[sel, 1:2], jj[None] + keys[sel, 0:1]]
        return out


def block_reduce(a: np.ndarray, factor: int, reduce) -> np.ndarray:
    """Reduce the last two axes of ``a`` over ``factor x factor`` blocks (lattice -> cells).

    Parameters
    ----------
    a : ndarray (..., factor * ny, factor * nx)
        Values on the lattice.
    factor : int
        Lattice cells per table cell and axis.
    reduce : callable
        ``numpy.min``, ``numpy.max`` or ``numpy.any`` (with an ``axis`` argument).

    Returns
    -------
    ndarray (..., ny, nx)
        The reduction over each cell's lattice cells.
    """
    if factor == 1:
        return a
    pair = {np.min: np.minimum, np.max: np.maximum, np.any: np.logical_or}[reduce]
    out = a[..., ::factor, ::factor].copy()
    for dy in range(factor):
        for dx in range(factor):
            if dy or dx:
                pair(out, a[..., dy::factor, dx::factor], out=out)
    return out


def _expand(a: np.ndarray, factor: int) -> np.ndarray:
    """Repeat each cell of the last two axes over its ``factor x factor`` lattice cells."""
    if factor == 1:
        return a
    return np.repeat(np.repeat(a, factor, axis=-2), factor, axis=-1)


def bound_memory_bytes(grid: Grid, n_actions: int, horizon: int, settings: BoundSettings,
                       swept: bool, both: bool = True) -> int:
    """Estimated peak bytes of :func:`solve_bounds`: both value tables and the policy, the
    blocked mass (swept), Q arrays and the chunk buffers.

    Parameters
    ----------
    grid : Grid
        The grid of the tables.
    n_actions : int
        Number of actions.
    horizon : int
        N.
    settings : BoundSettings
        Sub-boxes and heading intervals.
    swept : bool
        Whether the blocked mass of swept semantics is stored.
    both : bool
        Whether V_up is computed too.

    Returns
    -------
    int
        Estimated bytes.
    """
    n = grid.n_cells
    n_lattice = settings.subboxes ** 2 * n
    tables = (2 if both else 1) * (horizon + 1) * n * 8 + horizon * n * 2
    blocked = n_actions * n_lattice * 8 * (1 if swept else 0)
    # Q_low, Q_up and the masked copies of the policy step, the lattice values and sets
    work = 6 * n_actions * n_lattice * 8 + 8 * n_lattice * 8 + 4 * _CHUNK_BYTES
    ops = 2 * n_actions * settings.intervals * 8  # the stencil weights, at most
    return int(tables + blocked + work + ops)


def bound_sets(problem: Problem, safe_region: Region, target_region: Region, grid: Grid
               ) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...], np.ndarray]:
    """The problem's (final, ones, continue) on the certain cells (lower bound) and on the
    possible ones (upper bound), and the certainly safe mask that swept motions must keep.

    Parameters
    ----------
    problem : Problem
        The problem.
    safe_region, target_region : Region
        The continuous safe set and target.
    grid : Grid
        The grid they are classified on (:func:`reach_ros.core.regions.cell_classes`).

    Returns
    -------
    lower : tuple of ndarray
        (final, ones, continue) for the lower bound.
    upper : tuple of ndarray
        The same for the upper bound.
    safe_low : ndarray of bool
        Cells wholly inside the safe set.
    """
    safe_in, safe_out = cell_classes(safe_region, grid)
    target_in, target_out = cell_classes(target_region, grid)
    return (problem.sets(safe_in, target_in), problem.sets(safe_out, target_out), safe_in)


def check_bounds(system: System, grid: Grid, horizon: int, settings: BoundSettings,
                 path: str, mode: str, memory: int | None = None
                 ) -> tuple[HeadingRobot | LinearGaussian, int]:
    """Every refusal of :func:`solve_bounds`, before any work (issue 9, "Bad input").

    Raises :class:`BoundError` for a system that cannot be certified, a bad mode or path, or
    a need above 70 % of ``memory`` (default: the available memory).

    Parameters
    ----------
    system : System
        The system to certify.
    grid : Grid
        The grid of the tables.
    horizon : int
        N.
    settings : BoundSettings
        Sub-boxes and heading intervals.
    path : str
        ``landing`` or ``swept``.
    mode : str
        ``lower`` or ``both``.
    memory : int, optional
        Bytes available (default: measured).

    Returns
    -------
    robot : HeadingRobot or LinearGaussian
        The system, certified.
    need : int
        Estimated peak bytes.
    """
    if path not in ("landing", "swept"):
        raise BoundError(f"path must be 'landing' or 'swept', got {path!r}")
    robot = check_bounds_system(system, path)
    if mode not in ("lower", "both"):
        raise BoundError(f"bounds mode must be 'lower' or 'both' to solve, got {mode!r}")
    if grid.ndim != 2:
        raise BoundError(f"sound bounds need a 2-D grid, got {grid.ndim} axes")
    need = bound_memory_bytes(grid, robot.n_actions, horizon, settings, path == "swept",
                              mode == "both")
    if isinstance(robot, LinearGaussian):
        # the two sparse operators: at most one entry per (cell, action, noise box)
        n_z = len(noise_boxes(robot, settings.lattice(grid), settings.intervals)[2])
        need += 2 * 16 * robot.n_actions * settings.subboxes ** 2 * grid.n_cells * n_z
    avail = available_memory() if memory is None else memory
    if avail is not None and need > 0.7 * avail:
        raise BoundError(f"the bound computation needs about {need / 2**20:,.0f} MiB, more than "
                         f"70 % of the {avail / 2**20:,.0f} MiB available; use larger cells, "
                         "fewer bounds.subboxes or bounds.mode: none")
    return robot, need


@dataclass
class BoundTables:
    """``values_lower``/``values_upper`` (N + 1, *grid.shape) (upper None for ``lower`` only),
    and the robust ``policy`` (N, *grid.shape): it maximises V_low (max problems) or
    minimises V_up (min problems; V_low for ``lower`` only)."""

    values_lower: np.ndarray
    values_upper: np.ndarray | None
    policy: np.ndarray
    info: dict


def solve_bounds(
    problem: str | Problem,
    system: System,
    grid: Grid,
    safe_region: Region,
    target_region: Region,
    horizon: int,
    path: str = "landing",
    settings: BoundSettings | None = None,
    mode: str = "both",
    operator: HeadingBoundOperator | LinearBoundOperator | None = None,
    memory: int | None = None,
    tie_tol: float = 1e-12,
) -> BoundTables:
    """Robust DP for V_low and V_up (issue 9, item 2), for all six problems.

    ``V_low,N = 1`` on the cells wholly in the final set; ``V_low,k = 1_ones + 1_cont *
    opt_u Q_low`` with the certain cell classes, and the same for V_up with the possible ones.
    The policy is read by :class:`reach_ros.core.policy.PolicyPass` (the package's one
    tie-breaking rule) from Q_low (max problems) or Q_up (min problems), and the bound the
    policy guarantees is the value of the action it takes, not the optimum within the tie
    tolerance.

    Parameters
    ----------
    problem : str or Problem
        One of the six problems.
    system : System
        The heading robot (others raise :class:`BoundError`).
    grid : Grid
        The grid of the tables.
    safe_region, target_region : Region
        The continuous safe set and target, classified conservatively per cell.
    horizon : int
        N.
    path : str
        ``landing`` or ``swept`` path semantics.
    settings : BoundSettings, optional
        Sub-boxes and heading intervals.
    mode : str
        ``lower`` (V_low only) or ``both``.
    operator : HeadingBoundOperator, optional
        A prebuilt operator for this robot and grid.
    memory : int, optional
        Bytes available (default: measured).
    tie_tol : float
        Tie tolerance of the policy rule.

    Returns
    -------
    BoundTables
        V_low, V_up (or None) and the robust policy.

    Raises
    ------
    BoundError
        A system that cannot be certified, a mode outside :data:`BOUND_MODES` or ``none``,
        or an estimated memory need above 70 % of the available memory (before any work).
    """
    prob = as_problem(problem)
    horizon = check_horizon(horizon)
    settings = settings or BoundSettings()
    robot, need = check_bounds(system, grid, horizon, settings, path, mode, memory)
    both = mode == "both"
    if operator is not None:
        op = operator
    elif isinstance(robot, HeadingRobot):
        op = HeadingBoundOperator.build(robot, grid, settings)
    else:
        op = LinearBoundOperator.build(robot, grid, settings)
    f = settings.subboxes
    lattice = op.grid
    (final_l, ones_l, cont_l), (final_u, ones_u, cont_u), safe_low = bound_sets(
        prob, safe_region, target_region, lattice)
    blocked = op.blocked_mass(safe_low, ones_l | cont_l) if path == "swept" else None
    low = np.empty((horizon + 1, *grid.shape))
    up = np.empty((horizon + 1, *grid.shape)) if both else None
    v_low = final_l.astype(float)
    v_up = final_u.astype(float) if both else None
    low[horizon] = block_reduce(v_low, f, np.min)
    if both:
        up[horizon] = block_reduce(v_up, f, np.max)
    # the policy is cell-wise: it is read from the cell's worst lattice cell (max problems:
    # the min of Q_low over the cell's continuing lattice cells; min problems: the max of Q_up)
    by_lower = prob.maximise or not both
    pol_cont_lattice = cont_l if by_lower else cont_u
    pol_cont = block_reduce(pol_cont_lattice, f, np.any)
    policies = PolicyPass(horizon, pol_cont, prob.maximise, tie_tol)
    worst = np.inf if prob.maximise else -np.inf

    def cell_q(q: np.ndarray) -> np.ndarray:
        masked = np.where(pol_cont_lattice[None], q, worst)
        cq = block_reduce(masked, f, np.min if prob.maximise else np.max)
        return np.where(pol_cont[None], cq, 0.0)

    def under_policy(q: np.ndarray, cq: np.ndarray) -> np.ndarray:
        """The lattice value whatever action within tie_tol of the cell's optimum the
        policy rule picks (:class:`PolicyPass` rule 1): the worst over those candidates."""
        if prob.maximise:
            cand = cq >= cq.max(axis=0, keepdims=True) - tie_tol
            return np.where(_expand(cand, f), q, np.inf).min(axis=0)
        cand = cq <= cq.min(axis=0, keepdims=True) + tie_tol
        return np.where(_expand(cand, f), q, -np.inf).max(axis=0)

    # V_up's products run on a second thread while V_low's run here (numpy and BLAS release
    # the GIL: the im2col copies and element-wise passes of the two overlap)
    pool = ThreadPoolExecutor(max_workers=1)
    try:
        for k in range(horizon - 1, -1, -1):
            pending = pool.submit(op.q_values, v_up, False) if both else None
            ql = op.q_values(v_low, True, blocked)
            qu = pending.result() if both else None
            cq = cell_q(ql if by_lower else qu)
            policies.push(cq)
            if by_lower and prob.maximise:  # V_low under the robust policy, V_up for any policy
                best_l = under_policy(ql, cq)
                best_u = qu.max(axis=0) if both else None
            elif by_lower:  # min problem, lower only: V_low bounds every policy
                best_l, best_u = ql.min(axis=0), None
            else:  # min problem, both: V_up under the robust policy, V_low for any policy
                best_l, best_u = ql.min(axis=0), under_policy(qu, cq)
            v_low = np.where(ones_l, 1.0, np.where(cont_l, np.clip(best_l, 0.0, 1.0), 0.0))
            low[k] = block_reduce(v_low, f, np.min)
            if both:
                v_up = np.where(ones_u, 1.0, np.where(cont_u, np.clip(best_u, 0.0, 1.0), 0.0))
                up[k] = block_reduce(v_up, f, np.max)
    finally:
        pool.shutdown()
    further = None
    if horizon:
        further = cell_q(op.q_values(v_low, True, blocked) if by_lower
                         else op.q_values(v_up, False))
    policy = policies.finish(further)
    info = {"subboxes": settings.subboxes, "intervals": settings.intervals, "path": path,
            "mode": mode, "memory_estimate_bytes": need, "columns": int(len(op.columns)),
            "shapes": [list(s) for s in op.shapes]}
    return BoundTables(low, up, policy, info)
