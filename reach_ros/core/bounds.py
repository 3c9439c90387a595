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
* **Screening** (``BoundSettings.candidates`` k > 0, even s): every action is first bounded on
  the half lattice (s / 2 sub-boxes per cell and axis, V_{k+1}'s extremes over each of its
  boxes: a bound for every point of the box), and only each cell's k best actions by that
  screening bound (ties to the one best at the step before) are computed on the lattice, each
  tightened by its screening bound. The policy rule chooses among them only (every other
  action is given a cell value below the worst candidate's), so no other action's bound is
  ever needed: the certificate is the same, only the choice of the robust policy is narrowed.
  k = 1 keeps all but about 0.001 of the share of Omega(0.9) that every action keeps
  (docs/benchmarks.md), at a fraction of the cost.
* **Two lattices**: with ``mode: both`` the bound the robust policy follows (V_low for max
  problems, V_up for min problems) runs on the lattice; the other one, which holds for any
  policy (the optimum over every action), runs on the half lattice for an even s. Each is a
  sound bound on its own lattice; the companion is only coarser, so the gap is wider.
* **Swept semantics**: the motion from x in B with theta in I lies in B + hull({0} u arc(I)),
  cut into pieces of one sub-box length. Where a piece's box meets a sub-box that is not
  certainly safe (or leaves the grid), the lower bound charges the interval 0. It does so as
  ``landing part - blocked mass``: since ell <= 1, ``sum_I p_I ell_I clear_I >= sum_I p_I
  ell_I - sum_I p_I (1 - clear_I)``, and intervals whose landing window meets a sub-box with
  V = 0 at every stage (outside ones u continue, or off the grid) are not charged twice. The
  blocked mass is map dependent but stage independent, so it is computed once per solve
  (:meth:`HeadingBoundOperator.blocked_mass`: bit sets of the intervals per offset, OR-ed over
  the unsafe set's border, and prefix sums of the masses rounded up). The upper bound ignores
  blocking (blocking only removes mass).
* **Translation invariance**: on the lattice the operator is one stencil per action over the
  window-extreme arrays ``Vmin_shape`` (``Vmin_shape[b] = min of V over the window anchored at
  b``), applied by a compiled loop over rows (:func:`reach_ros.core.compiled.bound_rows`;
  :func:`reach_ros.core.compiled.candidate_rows` for the screened candidates). The sum runs in
  float32; every term is non-negative, so its round-off is at most gamma_{k+2} relative (k
  terms, each input rounded once), and the lower bound is scaled down and the upper bound up
  by that much (:meth:`HeadingBoundOperator.margin`, about 2e-5 per step at 4 sub-boxes).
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

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter
from scipy.special import ndtr

from .bounds_linear import LinearBoundOperator, noise_boxes
from .compiled import (
    blocked_cells,
    bound_rows,
    candidate_rows,
    rank_candidates,
    run_split,
    screened_cells,
)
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


class BoundError(ValueError):
    """Bounds cannot be certified for this system, or would not fit in memory."""


@dataclass(frozen=True)
class BoundSettings:
    """``subboxes`` s (each cell split into s x s sub-boxes: the lattice the bounds are
    computed on), ``intervals`` n_I (of the heading) and ``candidates`` k (the actions per
    cell computed on the lattice after screening on the half lattice; 0: every action)."""

    subboxes: int = 4
    intervals: int = 2880
    candidates: int = 1

    def __post_init__(self) -> None:
        for name in ("subboxes", "intervals", "candidates"):
            v = getattr(self, name)
            low = 0 if name == "candidates" else 1
            if isinstance(v, bool) or int(v) != v or v < low:
                kind = "non-negative" if low == 0 else "positive"
                raise ValueError(f"bounds.{name} must be a {kind} integer, got {v!r}")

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


def block_reduce(a: np.ndarray, factor: int, reduce) -> np.ndarray:
    """Reduce the last two axes of ``a`` over ``factor x factor`` blocks (lattice -> cells).

    Parameters
    ----------
    a : ndarray (..., factor * ny, factor * nx)
        Values on the lattice.
    factor : int
        Lattice cells per table cell and axis.
    reduce : callable
        ``numpy.min``, ``numpy.max``, ``numpy.any`` or ``numpy.all``.

    Returns
    -------
    ndarray (..., ny, nx)
        The reduction over each cell's lattice cells.
    """
    if factor == 1:
        return a
    pair = {np.min: np.minimum, np.max: np.maximum, np.any: np.logical_or,
            np.all: np.logical_and}[reduce]
    out = a[..., ::factor, ::factor].copy()
    for dy in range(factor):
        for dx in range(factor):
            if dy or dx:
                pair(out, a[..., dy::factor, dx::factor], out=out)
    return out


def bound_memory_bytes(grid: Grid, n_actions: int, horizon: int, settings: BoundSettings,
                       swept: bool, both: bool = True, reach: int = 0) -> int:
    """Estimated peak bytes of :func:`solve_bounds`: both value tables and the policy, the
    blocked mass (swept), the Q arrays of a step on the lattice and the operators' tables.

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
    reach : int
        The stencil's reach in lattice cells (the heading robot's step), 0 where unknown.

    Returns
    -------
    int
        Estimated bytes.
    """
    n = grid.n_cells
    n_lattice = settings.subboxes ** 2 * n
    tables = (2 if both else 1) * (horizon + 1) * n * 8 + horizon * n * 2
    blocked = n_actions * n_lattice * 8 * (1 if swept else 0)
    # every action's Q on the lattice (the last step's tie-break pass; a screened step holds
    # fewer), the screen's and the companion's Q on the half lattice, the window extremes
    # (float32, a few shapes) and the lattice values and sets
    work = 2 * n_actions * n_lattice * 8 + 16 * n_lattice * 8
    # the stencil weights and the footprint bit sets of the blocked mass (one bit per interval
    # and offset within reach, and their boolean build array)
    ops = 2 * n_actions * settings.intervals * 8 + settings.intervals * (2 * reach + 1) ** 2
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
    reach = 0
    if isinstance(robot, HeadingRobot):
        reach = int(np.ceil(robot.step_length / min(settings.lattice(grid).resolution))) + 2
    need = bound_memory_bytes(grid, robot.n_actions, horizon, settings, path == "swept",
                              mode == "both", reach)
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


def _half_operator(op: HeadingBoundOperator | LinearBoundOperator, grid: Grid,
                   settings: BoundSettings) -> HeadingBoundOperator | None:
    """The operator on the half lattice (s / 2 sub-boxes per cell and axis), which carries
    the companion bound and screens the actions (module docstring, "Two lattices"), or None
    (both bounds on the lattice, every action computed there) for an odd ``subboxes`` or a
    linear-Gaussian system."""
    s = settings.subboxes
    if not isinstance(op, HeadingBoundOperator) or s % 2:
        return None
    return HeadingBoundOperator.build(op.robot, grid,
                                      BoundSettings(s // 2, settings.intervals, 0))


@dataclass
class _BoundStep:
    """One bound's DP step on its lattice: V_{k+1} -> the cell Q the policy rule reads and
    the lattice values of V_k before the problem's sets are applied.

    Without a ``screen`` operator, or for a bound that holds for any policy (the optimum
    over every action), every action is computed on the lattice (:meth:`HeadingBoundOperator.
    q_values`, then :func:`reach_ros.core.compiled.screened_cells` with every action a
    candidate). With one, every action is bounded on the half lattice first (the screen,
    from V_{k+1}'s extremes over each of its boxes), and only each cell's ``k`` best actions
    by the worst screening bound over the cell are computed on the lattice, each tightened by
    its screening bound; the policy rule chooses among them only."""

    op: HeadingBoundOperator | LinearBoundOperator
    screen: HeadingBoundOperator | None
    lower: bool
    blocked: np.ndarray | None
    screen_blocked: np.ndarray | None
    f: int
    k: int
    maximise: bool
    tie_tol: float
    lattice_cont: np.ndarray
    cont: np.ndarray

    def __call__(self, v: np.ndarray, policy: bool, robust: bool,
                 previous: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray]:
        """``(cq, best)``: ``cq`` (m, *cells) the worst bound per action over each cell's
        continuing lattice cells (None unless ``policy``); ``best`` the lattice value, the
        worst over the actions the policy rule may pick (``robust``) or the optimum over
        every action. A screened step ranks the actions by their screening bound, ties broken
        by ``previous`` (the cell Q of the step before)."""
        sign = 1.0 if self.maximise else -1.0
        cells = self.cont.shape
        cq = np.empty((self.op.n_actions, *cells)) if policy else None
        if self.screen is None or not robust:
            q = self.op.q_values(v, self.lower, self.blocked)
            best = np.empty(q.shape[1:])
            if policy:  # every action a candidate
                every = np.broadcast_to(np.arange(len(q))[:, None, None], (len(q), *cells))
                run_split(screened_cells, cells[0], np.ascontiguousarray(every), q,
                          self.lattice_cont, self.cont, self.f, sign, self.tie_tol, cq, best)
            if not robust:  # a bound that holds for any policy: the optimum over actions
                best = q.max(axis=0) if self.maximise else q.min(axis=0)
            return cq, best
        g = self.f // self.screen.settings.subboxes
        screen = self.screen.q_values(block_reduce(v, g, np.min if self.lower else np.max),
                                      self.lower, self.screen_blocked)
        cand = np.empty((self.k, *cells), np.int64)
        run_split(rank_candidates, cells[0], screen, self.f // g, sign,
                  np.zeros((0, 0, 0)) if previous is None else previous, cand)
        fine = self.op.candidate_values(v, self.lower, self.blocked, cand, screen, g)
        best = np.empty(fine.shape[1:])
        run_split(screened_cells, cells[0], cand, fine, self.lattice_cont, self.cont, self.f,
                  sign, self.tie_tol, cq, best)
        return cq, best


@dataclass
class _Bound:
    """One bound of the robust DP on its lattice (``f`` sub-boxes per cell and axis): its
    (final, ones, continue) sets there, its lattice values and its table."""

    lower: bool
    f: int
    final: np.ndarray
    ones: np.ndarray
    cont: np.ndarray
    table: np.ndarray
    v: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.v = self.final.astype(float)
        self.table[-1] = self._cells(self.v)

    def update(self, k: int, best: np.ndarray) -> None:
        """V_k on the lattice from the step's ``best``, and its cell table row."""
        self.v = np.where(self.ones, 1.0, np.where(self.cont, np.clip(best, 0.0, 1.0), 0.0))
        self.table[k] = self._cells(self.v)

    def _cells(self, v: np.ndarray) -> np.ndarray:
        """The table's cell value: the worst (lower) or best (upper) over its lattice."""
        return block_reduce(v, self.f, np.min if self.lower else np.max)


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
    tolerance. That bound runs on the lattice, its actions screened on the half lattice
    (``settings.candidates``); the other bound of ``both`` runs on the half lattice for an
    even ``settings.subboxes`` (module docstring, "Screening" and "Two lattices"). Every
    step is sequential; its compiled loops use every CPU (:func:`reach_ros.core.compiled.
    run_split`).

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
        A prebuilt operator for this robot, grid and ``settings`` (the half lattice's is
        built here).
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
    half = _half_operator(op, grid, settings)
    k_cand = settings.candidates
    screen = half if half is not None and 0 < k_cand < op.n_actions else None
    # the policy is read from the lower bound (max problems, or lower only) or the upper
    # bound (min problems with both): that bound runs on the lattice, screened where a screen
    # exists; the companion bound holds for any policy and runs on the screen's half lattice
    by_lower = prob.maximise or not both
    robust = prob.maximise == by_lower  # the policy's bound holds under the policy itself
    f = settings.subboxes
    comp_op = half if half is not None else op
    comp_f = half.settings.subboxes if half is not None else f
    sets: dict[int, tuple] = {}

    def sets_on(factor: int) -> tuple:
        """:func:`bound_sets` on the lattice of ``factor`` sub-boxes per cell, once."""
        if factor not in sets:
            lattice_op = op if factor == f else comp_op
            sets[factor] = bound_sets(prob, safe_region, target_region, lattice_op.grid)
        return sets[factor]

    lat = {True: f if by_lower else comp_f, False: comp_f if by_lower else f}
    low = _Bound(True, lat[True], *sets_on(lat[True])[0], np.empty((horizon + 1, *grid.shape)))
    up = (_Bound(False, lat[False], *sets_on(lat[False])[1],
                 np.empty((horizon + 1, *grid.shape))) if both else None)
    pol = low if by_lower else up
    pol_cont = np.ascontiguousarray(block_reduce(pol.cont, f, np.any))
    policies = PolicyPass(horizon, pol_cont, prob.maximise, tie_tol)

    def blocked_on(factor: int) -> np.ndarray | None:
        """The lower bound's blocked mass on the lattice of ``factor`` (swept semantics)."""
        if path != "swept":
            return None
        (_, ones_s, cont_s), _, safe_s = sets_on(factor)
        return (op if factor == f else comp_op).blocked_mass(safe_s, ones_s | cont_s)

    def step(bound: _Bound) -> _BoundStep:
        fine = bound.f == f
        screened = fine and screen is not None and robust and bound is pol
        lower = bound.lower
        return _BoundStep(op if fine else comp_op, screen if screened else None, lower,
                          blocked_on(bound.f) if lower else None,
                          blocked_on(comp_f) if screened and lower else None, bound.f,
                          settings.candidates,
                          prob.maximise, tie_tol, np.ascontiguousarray(pol.cont), pol_cont)

    low_step = step(low)
    up_step = step(up) if both else None
    other, other_step = (up, up_step) if by_lower else (low, low_step)
    pol_step = low_step if by_lower else up_step
    previous = None
    for k in range(horizon - 1, -1, -1):
        cq, best = pol_step(pol.v, True, robust, previous)
        policies.push(cq)
        pol.update(k, best)
        if both:
            other.update(k, other_step(other.v, False, False)[1])
        previous = cq
    further = pol_step(pol.v, True, False)[0] if horizon else None
    policy = policies.finish(further)
    info = {"subboxes": settings.subboxes, "intervals": settings.intervals,
            "candidates": settings.candidates if screen is not None else 0,
            "companion_subboxes": comp_f if both else None, "path": path,
            "mode": mode, "memory_estimate_bytes": need, "columns": int(len(op.columns)),
            "shapes": [list(s) for s in op.shapes]}
    return BoundTables(low.table, up.table if both else None, policy, info)
