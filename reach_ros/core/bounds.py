"""Sound lower and upper bounds on the continuous system's probabilities (issue 9).

The gridded value is an estimate (every start point of a cell behaves like its centre or like
the cell average). This module computes, for the heading robot, tables V_low <= W <= V_up
where W is the continuous system's probability from *every* start point of the cell, by the
induction of issue 9 ("The construction that works"): if V_low,k+1(D) <= W_k+1(x') for every
x' in every cell D, then

    V_low,k(C) = max_u  min_{B in subboxes(C)}  sum_I p_I(u) ell(B, I)

is again a lower bound on every x in C, under the cell-wise policy that attains the max.

* **Sub-boxes** B: an ``s x s`` split of the cell (``BoundSettings.subboxes``).
* **Heading intervals** I: ``n_I`` equal intervals of [0, 2 pi) shared by all actions, with the
  wrapped normal mass p_I(u) = sum_k Phi((b - u + 2 pi k)/sigma) - Phi((a - u + 2 pi k)/sigma)
  rounded down (lower bound; the mass that falls short of 1 counts 0) or up (upper bound).
* **Landing box**: for x in B and theta in I the landing point lies in B + hull(arc_L(I)), the
  exact bounding box of the arc (end points plus the axis extremes inside I), rounded outwards
  rigorously (:func:`_window`). The open cells it meets, relative to the start
  cell, are a small window (anchor, width): ell = the min (max for V_up) of V over it.
* **Swept semantics**: the motion from x in B with theta in I lies in B + hull({0} u arc(I)).
  Where that box meets a cell that is not certainly safe (or leaves the grid), the lower bound
  charges the interval 0. It does so as ``landing part - blocked mass``: since ell <= 1,
  ``sum_I p_I ell_I clear_I >= sum_I p_I ell_I - sum_I p_I (1 - clear_I)``, and intervals
  whose landing window meets a cell with V = 0 at every stage (outside ones u continue, or off
  the grid) are not charged twice. The blocked mass is map dependent but stage independent,
  so it is computed once per solve. The upper bound ignores blocking (blocking only removes
  mass).
* **Translation invariance**: per sub-box and window shape the operator is a stencil over the
  window-min arrays ``Vmin_shape`` (``Vmin_shape[c] = min of V over the window anchored at c``);
  all (sub-box, action) pairs are applied as one matrix product of the stencil weights with
  the shifted window-min arrays (im2col), chunked over cells. Every term is non-negative, so
  the product's round-off is at most ``k eps`` relative (k terms); the lower bound is scaled
  down and the upper bound up by :data:`PRODUCT_MARGIN`.
* **Cell classification**: the lower bound uses cells wholly in the safe set / target
  (:func:`reach_ros.core.regions.cell_classes` ``inner``), the upper bound cells that may meet
  them (``outer``); the problem's (final, ones, continue) sets are taken on each.

What is guaranteed: the continuous heading robot under the model's noise, from every start
point of the cell, following the cell-wise robust policy (:attr:`BoundTables.policy`), has
probability >= V_low (max problems; for min problems the robust policy minimises V_up and
V_low bounds every policy from below). What is not: model error (the real noise, step length
and map).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtr

from .grid import Grid
from .lp import available_memory
from .policy import PolicyPass
from .problems import Problem, as_problem, check_horizon
from .regions import Region, cell_classes
from .systems import HeadingRobot, System

__all__ = [
    "BOUND_MODES",
    "BoundError",
    "BoundSettings",
    "BoundTables",
    "HeadingBoundOperator",
    "bound_memory_bytes",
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
#: cells per chunk of the stencil product (bounds the im2col buffer)
_CHUNK_BYTES = 64 << 20


class BoundError(ValueError):
    """Bounds cannot be certified for this system, or would not fit in memory."""


@dataclass(frozen=True)
class BoundSettings:
    """``subboxes`` s (an s x s split of each cell) and ``intervals`` n_I (of the heading)."""

    subboxes: int = 4
    intervals: int = 720

    def __post_init__(self) -> None:
        for name in ("subboxes", "intervals"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"bounds.{name} must be a positive integer, got {v!r}")


def check_bounds_system(system: System) -> HeadingRobot:
    """The system as a :class:`HeadingRobot`, or :class:`BoundError` where no certificate
    exists here (user callables: no model to certify; linear-Gaussian: not built yet).

    Parameters
    ----------
    system : System
        The system a bound is asked for.

    Returns
    -------
    HeadingRobot
        The same object, when it can be certified.
    """
    if isinstance(system, HeadingRobot):
        return system
    name = type(system).__name__
    if name == "CallableSystem":
        raise BoundError("bounds cannot be certified for a user-defined (callable) system: "
                         "its dynamics are opaque; set bounds.mode: none")
    raise BoundError(f"sound bounds are implemented for the heading robot only, not for {name}; "
                     "set bounds.mode: none")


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
    """The map-free part of the bound operator: stencils per (sub-box, action), window shapes.

    ``shapes`` lists the window widths (wx, wy); ``columns`` (n_cols, 3) the (shape id, ox, oy)
    that some stencil uses; ``w_low``/``w_up`` (s^2 m, n_cols) the interval masses gathered
    on them (row ``b * m + u``). ``sectors`` holds, per sub-box, the intervals' swept windows
    and landing windows for the blocked mass.
    """

    grid: Grid
    robot: HeadingRobot
    settings: BoundSettings
    shapes: list[tuple[int, int]]
    columns: np.ndarray
    w_low: np.ndarray
    w_up: np.ndarray
    p_low: np.ndarray
    landing: tuple[np.ndarray, np.ndarray]  # anchors (s^2, n_I, 2), widths (s^2, n_I, 2)
    sector: tuple[np.ndarray, np.ndarray]  # per piece of the motion: (s^2, n_I, K, 2) each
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

    @property
    def n_subboxes(self) -> int:
        return self.settings.subboxes ** 2

    @classmethod
    def build(cls, robot: HeadingRobot, grid: Grid, settings: BoundSettings | None = None
              ) -> HeadingBoundOperator:
        """Precompute the stencils (issue 9, item 1) for ``robot`` on ``grid``'s cell size."""
        if grid.ndim != 2:
            raise BoundError("the heading robot's bounds need a 2-D grid")
        settings = settings or BoundSettings()
        s, n_i = settings.subboxes, settings.intervals
        L = robot.step_length
        rx, ry = grid.resolution
        edges = 2 * np.pi * np.arange(n_i + 1) / n_i
        s_lo, s_hi, c_lo, c_hi = _arc_hull(edges[:-1], edges[1:])
        ax_lo, ax_hi = L * s_lo / rx, L * s_hi / rx  # displacement ranges in cells
        ay_lo, ay_hi = L * c_lo / ry, L * c_hi / ry
        ticks = np.arange(s + 1) / s
        bx, by = np.meshgrid(np.arange(s), np.arange(s))
        bx, by = bx.reshape(-1), by.reshape(-1)  # sub-box b = by * s + bx
        b_lo = np.stack([ticks[bx], ticks[by]], axis=1)[:, None, :]  # (s^2, 1, 2)
        b_hi = np.stack([ticks[bx + 1], ticks[by + 1]], axis=1)[:, None, :]
        d_lo = np.stack([ax_lo, ay_lo], axis=1)[None]  # (1, n_I, 2)
        d_hi = np.stack([ax_hi, ay_hi], axis=1)[None]
        land = _window(b_lo, b_hi, d_lo, d_hi)
        # the swept set {x + t L e(theta)}: t in [0, 1] cut into pieces of at most one cell,
        # each piece in B + the exact box of {t e(theta): t in [t0, t1], theta in I}
        pieces = max(1, int(np.ceil(L / min(rx, ry))))
        t = np.arange(pieces + 1) / pieces
        t0, t1 = t[:-1, None, None, None], t[1:, None, None, None]  # (K, 1, 1, 1)
        p_lo = np.minimum(t0 * d_lo, t1 * d_lo)
        p_hi = np.maximum(t0 * d_hi, t1 * d_hi)
        sect = _window(b_lo[None], b_hi[None], p_lo, p_hi)  # (K, s^2, n_I, 2)
        sect = tuple(np.moveaxis(a, 0, 2) for a in sect)  # (s^2, n_I, K, 2)
        p_low, p_up = interval_masses(robot, n_i)
        anchor, width = land
        shapes_arr, shape_id = np.unique(width.reshape(-1, 2), axis=0, return_inverse=True)
        shape_id = shape_id.reshape(-1)
        keys = np.concatenate([shape_id[:, None], anchor.reshape(-1, 2)], axis=1)
        columns, col_id = np.unique(keys, axis=0, return_inverse=True)
        col_id = col_id.reshape(s * s, n_i)
        m = robot.n_actions
        w_low = np.zeros((s * s * m, len(columns)))
        w_up = np.zeros_like(w_low)
        for b in range(s * s):
            # (n_I, m) masses summed onto the columns of sub-box b's intervals
            onehot = np.zeros((len(columns), n_i))
            onehot[col_id[b], np.arange(n_i)] = 1.0
            w_low[b * m : (b + 1) * m] = (onehot @ p_low).T
            w_up[b * m : (b + 1) * m] = (onehot @ p_up).T
        shapes = [(int(w[0]), int(w[1])) for w in shapes_arr]
        return cls(grid, robot, settings, shapes, columns.astype(np.int64), w_low, w_up,
                   p_low, land, sect)

    # -- map-dependent part ---------------------------------------------------------------
    def blocked_mass(self, safe_low: np.ndarray, live: np.ndarray) -> np.ndarray:
        """``(s^2, m, n_cells)``: per sub-box and action, the lower-rounded mass of the
        intervals whose swept box meets a cell outside ``safe_low`` (or the grid) while their
        landing window lies in ``live`` (cells whose value may be nonzero) - the mass the
        lower bound charges 0 (module docstring)."""
        grid, r = self.grid, self.reach
        ny, nx = grid.shape
        s2, m = self.n_subboxes, self.n_actions

        def table(mask: np.ndarray) -> np.ndarray:
            t = np.pad(np.pad(mask.astype(np.int32), r, constant_values=1), [(1, 0), (1, 0)])
            return t.cumsum(0).cumsum(1)

        bad_t = table(~np.asarray(safe_low, bool))
        dead_t = table(~np.asarray(live, bool))
        out = np.zeros((s2, m, grid.n_cells))
        # only cells within reach of a cell outside safe_low can have a blocked motion
        from scipy.ndimage import maximum_filter

        bad = np.pad(~np.asarray(safe_low, bool), r, constant_values=True)
        near = maximum_filter(bad.astype(np.uint8), size=2 * r + 1)[r:-r, r:-r].astype(bool)
        cells = np.flatnonzero(near.reshape(-1))
        if cells.size == 0:
            return out
        ii, jj = cells // nx + r, cells % nx + r

        def hits(t: np.ndarray, anchor: np.ndarray, width: np.ndarray) -> np.ndarray:
            x0, y0 = jj + anchor[0], ii + anchor[1]
            x1, y1 = x0 + width[0], y0 + width[1]
            return (t[y1, x1] - t[y0, x1] - t[y1, x0] + t[y0, x0]) > 0

        cache: dict[tuple[int, ...], np.ndarray] = {}

        def piece_hits(key: tuple[int, ...]) -> np.ndarray:
            if key not in cache:
                cache[key] = hits(bad_t, np.asarray(key[:2]), np.asarray(key[2:]))
            return cache[key]

        n_pieces = self.sector[0].shape[2]
        for b in range(s2):
            # per interval: (anchor, width) of every piece, then the landing window
            pieces = np.concatenate([self.sector[0][b], self.sector[1][b]], axis=2)
            keys = np.concatenate([pieces.reshape(len(self.p_low), -1), self.landing[0][b],
                                   self.landing[1][b]], axis=1)
            uniq, inv = np.unique(keys, axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            ind = np.zeros((len(uniq), cells.size))
            for g, k in enumerate(uniq):
                blocked = piece_hits(tuple(int(v) for v in k[0:4])).copy()
                for piece in range(1, n_pieces):
                    blocked |= piece_hits(tuple(int(v) for v in k[4 * piece : 4 * piece + 4]))
                ind[g] = blocked & ~hits(dead_t, k[-4:-2], k[-2:])
            group_p = np.zeros((len(uniq), m))
            np.add.at(group_p, inv, self.p_low)
            out[b][:, cells] = group_p.T @ ind
        return out * (1.0 + PRODUCT_MARGIN)

    # -- the one-step operator ------------------------------------------------------------
    def window_extremes(self, v: np.ndarray, lower: bool) -> np.ndarray:
        """``(n_shapes, ny + 2R, nx + 2R)``: per window shape, the min (``lower``) or max of v
        over the window anchored at each cell of the grid padded by R = reach zeros."""
        r = self.reach
        vp = np.pad(np.asarray(v, float).reshape(self.grid.shape), r)
        op = np.minimum if lower else np.maximum
        out = np.zeros((len(self.shapes), *vp.shape))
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
        """Q_low (``lower``: min over sub-boxes, rounded down, minus the blocked mass) or Q_up
        (max over sub-boxes, rounded up) against V_{k+1} = ``v``, shaped ``(m, *grid.shape)``."""
        grid, r = self.grid, self.reach
        ny, nx = grid.shape
        ext = self.window_extremes(v, lower)
        weights = self.w_low if lower else self.w_up
        s2, m = self.n_subboxes, self.n_actions
        n_cols = len(self.columns)
        rows_per_chunk = max(1, _CHUNK_BYTES // (8 * nx * (n_cols + s2 * m)))
        out = np.empty((m, ny, nx))
        sid, ox, oy = self.columns[:, 0], self.columns[:, 1], self.columns[:, 2]
        for i0 in range(0, ny, rows_per_chunk):
            i1 = min(ny, i0 + rows_per_chunk)
            patch = np.empty((n_cols, i1 - i0, nx))
            for c in range(n_cols):
                y0, x0 = r + i0 + oy[c], r + ox[c]
                patch[c] = ext[sid[c], y0 : y0 + (i1 - i0), x0 : x0 + nx]
            q = (weights @ patch.reshape(n_cols, -1)).reshape(s2, m, -1)
            if lower:
                q *= 1.0 - PRODUCT_MARGIN
                if blocked is not None:
                    q -= blocked[:, :, i0 * nx : i1 * nx]
                best = np.clip(q.min(axis=0), 0.0, 1.0)
            else:
                q *= 1.0 + PRODUCT_MARGIN
                best = np.clip(q.max(axis=0), 0.0, 1.0)
            out[:, i0:i1] = best.reshape(m, i1 - i0, nx)
        return out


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
    s2 = settings.subboxes ** 2
    tables = (2 if both else 1) * (horizon + 1) * n * 8 + horizon * n * 2
    blocked = s2 * n_actions * n * 8 * (1 if swept else 0)
    work = 6 * n_actions * n * 8 + 8 * n * 8 + 2 * _CHUNK_BYTES
    ops = 2 * s2 * n_actions * settings.intervals * 8  # the stencil weights, at most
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
                 path: str, mode: str, memory: int | None = None) -> tuple[HeadingRobot, int]:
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
    robot : HeadingRobot
        The system, certified.
    need : int
        Estimated peak bytes.
    """
    robot = check_bounds_system(system)
    if mode not in ("lower", "both"):
        raise BoundError(f"bounds mode must be 'lower' or 'both' to solve, got {mode!r}")
    if path not in ("landing", "swept"):
        raise BoundError(f"path must be 'landing' or 'swept', got {path!r}")
    need = bound_memory_bytes(grid, robot.n_actions, horizon, settings, path == "swept",
                              mode == "both")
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
    operator: HeadingBoundOperator | None = None,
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
    op = operator or HeadingBoundOperator.build(robot, grid, settings)
    (final_l, ones_l, cont_l), (final_u, ones_u, cont_u), safe_low = bound_sets(
        prob, safe_region, target_region, grid)
    blocked = None
    if path == "swept":
        blocked = op.blocked_mass(safe_low, ones_l | cont_l)
    low = np.empty((horizon + 1, *grid.shape))
    low[horizon] = final_l
    up = np.empty((horizon + 1, *grid.shape)) if both else None
    if both:
        up[horizon] = final_u
    by_lower = prob.maximise or not both
    pol_cont = cont_l if by_lower else cont_u
    policies = PolicyPass(horizon, pol_cont, prob.maximise, tie_tol)
    opt = np.max if prob.maximise else np.min
    # the policy takes an action within tie_tol of the optimum of the Q it is read from, so
    # that bound is moved by tie_tol towards the safe side: it is what the policy guarantees
    slack_l = -tie_tol if (by_lower and prob.maximise) else 0.0
    slack_u = tie_tol if (both and not prob.maximise) else 0.0
    for k in range(horizon - 1, -1, -1):
        ql = op.q_values(low[k + 1], True, blocked)
        qu = op.q_values(up[k + 1], False) if both else None
        policies.push(ql if by_lower else qu)
        best_l = np.clip(opt(ql, axis=0) + slack_l, 0.0, 1.0)
        low[k] = np.where(ones_l, 1.0, np.where(cont_l, best_l, 0.0))
        if both:
            best_u = np.clip(opt(qu, axis=0) + slack_u, 0.0, 1.0)
            up[k] = np.where(ones_u, 1.0, np.where(cont_u, best_u, 0.0))
    further = None
    if horizon:
        further = op.q_values(low[0], True, blocked) if by_lower else op.q_values(up[0], False)
    policy = policies.finish(further)
    info = {"subboxes": settings.subboxes, "intervals": settings.intervals, "path": path,
            "mode": mode, "memory_estimate_bytes": need, "columns": int(len(op.columns)),
            "shapes": [list(s) for s in op.shapes]}
    return BoundTables(low, up, policy, info)
