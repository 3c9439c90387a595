"""The differential-drive robot's bound operator on an (x, y, yaw) sub-box lattice.

The package docstring's construction, one axis more (docs/bounds.md, "The differential-drive
robot"). The lattice splits every (x, y, yaw) cell into ``s x s x s_yaw`` sub-boxes
(``BoundSettings.subboxes``, ``yaw_subboxes``). For an action (v, omega) the realised speed
and turn rate are v + sigma_v z_v and omega + sigma_w z_w with z_v, z_w independent standard
normals held over the step (:meth:`reach_ros.core.systems.Unicycle.noise_std`):

* **Noise intervals** (:func:`axis_intervals`): each axis with sigma > 0 is cut into ``k``
  equal intervals of z over [-:data:`CORE`, :data:`CORE`] plus the two tails
  [-:data:`NOISE_RANGE`, -CORE] and [CORE, NOISE_RANGE]; their normal masses are rounded down
  (V_low) and up (V_up), and the mass beyond NOISE_RANGE counts 0 for V_low and 1 for V_up
  (:attr:`UnicycleBoundOperator.tail`). A command with sigma = 0 is a point mass. ``k`` is
  chosen so that one interval moves the landing point by about half a lattice cell
  (:data:`INTERVALS_PER_CELL`), at most ``bounds.intervals``. The lightest pairs of an
  action, upper masses summing to at most :data:`TAIL_MASS`, are left out the same way
  (their windows are the widest and most numerous).
* **Landing box** (:func:`arc_box`): from (x, y, yaw) in a sub-box B with yaw in
  [psi0, psi1], speed in [va, vb] and turn rate in [wa, wb], the exact arc ends at
  x + L (cos phi, sin phi), L = v t sinc(omega t / 2) (numpy's sinc of omega t / (2 pi)),
  phi = yaw + omega t / 2, yaw' = yaw + omega t. L is enclosed over the (v, omega) box
  (sinc(u) is even and decreasing in |u| on [0, pi]; beyond |u| = pi, i.e. a turn of more
  than 2 pi in a step, the global range [-0.2173, 1] is used), phi over [psi0 + wa t / 2,
  psi1 + wb t / 2], cos and sin by their exact ranges over that interval (the extremes at the
  multiples of pi / 2 inside it), and the displacement box L x (cos, sin) by interval
  products; everything is widened outwards (:data:`ANGLE_MARGIN`, :data:`VALUE_MARGIN`, and
  the relative :data:`reach_ros.core.bounds.settings.ROUND_REL` of ``_window``). The lattice
  cells that the box meets form a window (anchor, widths in x, y and yaw); yaw wraps.
* **Translation invariance**: the window depends on the action, the noise pair and the yaw
  plane of B only, so the operator is one stencil per (action, yaw lattice plane) over the
  window extremes of V (:func:`reach_ros.core.compiled.shape_planes`), noise pairs with the
  same window merged into one entry.
* **Swept blocking**: the motion for t in [0, dt] is cut into pieces of at most one lattice
  cell; each piece (t in [t0, t1]) is enclosed the same way (L over the (t, v, omega) box).
  Where a piece's box meets an (x, y) lattice cell that is not certainly safe (the regions are
  already grown by the robot's radius) or leaves the grid, the lower bound charges the pair 0
  (``landing part - blocked mass``, :meth:`UnicycleBoundOperator.blocked_mass`, the pairs
  whose landing window meets a cell where V is 0 at every stage not charged twice).

Sound for the continuous unicycle from every start point of the sub-box, for the model's
noise (what is not guaranteed: docs/bounds.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter
from scipy.special import ndtr

from ..compiled import (
    blocked_planes,
    candidate_runs,
    finish_planes,
    footprint_offsets,
    offset_table,
    run_split,
    shape_planes,
    slide_axis,
)
from ..grid import Grid
from ..systems import Unicycle
from .heading import window_cells
from .noise import CORE, NOISE_RANGE, interval_counts
from .settings import HELD_SHAPES, MASS_MARGIN, BoundError, BoundSettings

__all__ = ["CORE", "NOISE_RANGE", "UnicycleBoundOperator", "arc_box", "axis_intervals",
           "chord_factor_range", "interval_counts", "sincos_range"]

#: absolute widening of every angle before its sine and cosine are taken (radians)
ANGLE_MARGIN = 1e-12
#: absolute widening of every sin, cos and sinc value (all within [-1, 1], accurate to ulps)
VALUE_MARGIN = 1e-15
#: the smallest value of sinc (numpy's sin(pi x)/(pi x): -0.21723362821... at x = 1.4303),
#: rounded down
SINC_MIN = -0.21724
_EPS = float(np.finfo(float).eps)
#: per action, the lightest noise pairs (upper masses summing to at most this) are left out
#: of the sums (:func:`_heavy_pairs`): their mass counts 0 for V_low and 1 for V_up
#: (:attr:`UnicycleBoundOperator.tail`), a loss of at most this much of V_low per step for
#: the window shapes and stencil entries of the noise tails (docs/benchmarks.md)
TAIL_MASS = 1e-3
#: the product's spans of an action bridge gaps of up to this many cells where it is not a
#: candidate (:func:`reach_ros.core.compiled.candidate_runs`)
RUN_GAP = 8


def axis_intervals(sigma: float, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The intervals of one noise axis: edges of the realised offset ``sigma z`` and masses.

    Parameters
    ----------
    sigma : float
        Standard deviation (0: a point mass at 0).
    k : int
        Equal intervals of z over [-CORE, CORE]; the two tails come on top.

    Returns
    -------
    edges : ndarray (n + 1,)
        Interval edges of the offset (``sigma z``), ascending; ``[0, 0]`` for sigma = 0.
    low, up : ndarray (n,)
        Normal masses rounded down (clipped at 0) and up.
    """
    if sigma == 0:
        return np.zeros(2), np.ones(1), np.ones(1)
    z = np.concatenate([[-NOISE_RANGE], np.linspace(-CORE, CORE, int(k) + 1), [NOISE_RANGE]])
    mass = ndtr(z[1:]) - ndtr(z[:-1])
    low = np.clip(mass - MASS_MARGIN, 0.0, 1.0)
    up = np.clip(mass + MASS_MARGIN, 0.0, 1.0)
    edges = sigma * z
    # the products sigma z are within half an ulp: widen the edges outwards by one ulp
    edges = np.concatenate([[np.nextafter(edges[0], -np.inf)], edges[1:-1],
                            [np.nextafter(edges[-1], np.inf)]])
    return edges, low, up


def _interval_product(a_lo, a_hi, b_lo, b_hi) -> tuple[np.ndarray, np.ndarray]:
    """[a] x [b] by the four corner products, widened by 2 eps relative (one rounding)."""
    c = np.stack(np.broadcast_arrays(a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi))
    lo, hi = c.min(axis=0), c.max(axis=0)
    return lo - 2 * _EPS * np.abs(lo), hi + 2 * _EPS * np.abs(hi)


def chord_factor_range(u_lo: np.ndarray, u_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The range of sin(u) / u (1 at 0) over [u_lo, u_hi], widened outwards.

    Even, decreasing in |u| on [0, pi] (so exact from the end points and 0 there); where the
    interval reaches beyond |u| = pi the global range [:data:`SINC_MIN`, 1] is used.

    Parameters
    ----------
    u_lo, u_hi : numpy.ndarray
        The interval of u (half the turn).

    Returns
    -------
    lo, hi : numpy.ndarray
        The enclosure of sin(u) / u.
    """
    u_lo, u_hi = np.broadcast_arrays(np.asarray(u_lo, float), np.asarray(u_hi, float))
    far = np.maximum(np.abs(u_lo), np.abs(u_hi))
    near = np.where((u_lo <= 0) & (u_hi >= 0), 0.0, np.minimum(np.abs(u_lo), np.abs(u_hi)))
    hi = np.sinc(near / np.pi) + VALUE_MARGIN
    lo = np.sinc(np.minimum(far, np.pi) / np.pi) - VALUE_MARGIN
    monotone = far <= np.pi
    lo = np.where(monotone, lo, SINC_MIN)
    hi = np.where(monotone, hi, 1.0 + VALUE_MARGIN)
    return lo, hi


def sincos_range(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, ...]:
    """Exact ranges ``(s_lo, s_hi, c_lo, c_hi)`` of sin and cos over [a, b] (any a <= b),
    the interval first widened by :data:`ANGLE_MARGIN` (which covers the reduction's
    round-off) and the values by :data:`VALUE_MARGIN`.

    Parameters
    ----------
    a, b : numpy.ndarray
        The angle interval, radians.

    Returns
    -------
    s_lo, s_hi, c_lo, c_hi : numpy.ndarray
        Enclosures of sin and cos over it.
    """
    a = np.asarray(a, float) - ANGLE_MARGIN
    b = np.asarray(b, float) + ANGLE_MARGIN
    a, b = np.broadcast_arrays(a, b)
    turn = 2 * np.pi
    k = np.floor(a / turn)
    a0, b0 = a - k * turn, b - k * turn  # a0 in [0, 2 pi), b0 < a0 + 2 pi unless full

    def holds(t: float) -> np.ndarray:
        return ((a0 <= t) & (t <= b0)) | ((a0 <= t + turn) & (t + turn <= b0))

    sa, sb, ca, cb = np.sin(a), np.sin(b), np.cos(a), np.cos(b)
    s_lo, s_hi = np.minimum(sa, sb), np.maximum(sa, sb)
    c_lo, c_hi = np.minimum(ca, cb), np.maximum(ca, cb)
    full = (b - a) >= turn
    s_hi = np.where(full | holds(np.pi / 2), 1.0, s_hi + VALUE_MARGIN)
    s_lo = np.where(full | holds(3 * np.pi / 2), -1.0, s_lo - VALUE_MARGIN)
    c_hi = np.where(full | holds(0.0) | holds(turn), 1.0, c_hi + VALUE_MARGIN)
    c_lo = np.where(full | holds(np.pi), -1.0, c_lo - VALUE_MARGIN)
    return (np.maximum(s_lo, -1.0), np.minimum(s_hi, 1.0), np.maximum(c_lo, -1.0),
            np.minimum(c_hi, 1.0))


def arc_box(psi_lo, psi_hi, v_lo, v_hi, w_lo, w_hi, t_lo, t_hi) -> tuple[np.ndarray, ...]:
    """The box of the unicycle's displacement and turn over a box of (start yaw, speed, turn
    rate, time): ``(dx_lo, dx_hi, dy_lo, dy_hi, turn_lo, turn_hi)`` (module docstring),
    rounded outwards (the final sums with a sub-box edge are rounded by ``_window``).

    Parameters
    ----------
    psi_lo, psi_hi : numpy.ndarray
        Start yaw interval, radians.
    v_lo, v_hi, w_lo, w_hi : numpy.ndarray
        Realised speed (m/s) and turn rate (rad/s) intervals.
    t_lo, t_hi : numpy.ndarray
        Time interval, seconds, >= 0.

    Returns
    -------
    tuple of numpy.ndarray
        ``dx_lo, dx_hi, dy_lo, dy_hi`` (metres) and ``turn_lo, turn_hi`` (radians), broadcast.
    """
    turn_lo, turn_hi = _interval_product(w_lo, w_hi, t_lo, t_hi)
    c_lo, c_hi = chord_factor_range(turn_lo / 2, turn_hi / 2)
    vt_lo, vt_hi = _interval_product(v_lo, v_hi, t_lo, t_hi)
    L_lo, L_hi = _interval_product(vt_lo, vt_hi, c_lo, c_hi)
    s_lo, s_hi, co_lo, co_hi = sincos_range(psi_lo + turn_lo / 2, psi_hi + turn_hi / 2)
    dx_lo, dx_hi = _interval_product(L_lo, L_hi, co_lo, co_hi)
    dy_lo, dy_hi = _interval_product(L_lo, L_hi, s_lo, s_hi)
    return dx_lo, dx_hi, dy_lo, dy_hi, turn_lo, turn_hi


@dataclass
class UnicycleBoundOperator:
    """The map-free part of the unicycle's bound operator on the (x, y, yaw) lattice.

    ``grid`` is the lattice; ``pairs`` per action the noise pairs ``(v_lo, v_hi, w_lo, w_hi)``
    (realised speed and turn rate) with masses ``pair_low``/``pair_up``; ``land`` (m, n_psi,
    P, 6) int32 the landing window of each (action, yaw plane, pair): anchor (x, y, yaw) and
    widths (x, y, yaw), relative to the sub-box; ``shapes`` the window widths (wx, wy, wyaw);
    the stencil entries sorted by (group g of :data:`HELD_SHAPES` consecutive shapes, plane
    p = a n_psi + j): ``ptr[g, p]:ptr[g, p + 1]`` are group g's entries of plane p, ``e_sid``
    (the shape), ``e_dpsi`` (yaw offset modulo n_psi), ``e_dy``, ``e_dx``, ``e_low``,
    ``e_up``; ``plane_entries`` the entries of each plane (the terms of one sum).
    """

    grid: Grid
    robot: Unicycle
    settings: BoundSettings
    pairs: list[np.ndarray]
    pair_low: list[np.ndarray]
    pair_up: list[np.ndarray]
    land: np.ndarray
    shapes: list[tuple[int, int, int]]
    ptr: np.ndarray
    e_sid: np.ndarray
    plane_entries: np.ndarray
    e_dpsi: np.ndarray
    e_dy: np.ndarray
    e_dx: np.ndarray
    e_low: np.ndarray
    e_up: np.ndarray
    tail: np.ndarray
    reach: int
    pieces: int
    #: float32 work arrays kept from one step to the next (:meth:`_scratch`)
    _work: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def n_actions(self) -> int:
        return self.robot.n_actions

    @property
    def columns(self) -> np.ndarray:
        """Every stencil entry (for the solve's info: their count)."""
        return self.e_sid

    @property
    def n_psi(self) -> int:
        return self.grid.counts[2]

    @classmethod
    def build(cls, robot: Unicycle, grid: Grid, settings: BoundSettings | None = None
              ) -> UnicycleBoundOperator:
        """Precompute the per-(action, yaw plane) stencils on the lattice of ``grid``."""
        if grid.ndim != 3 or grid.periodic != (False, False, True):
            raise BoundError("the unicycle's bounds need an (x, y, yaw) grid with periodic yaw")
        settings = settings or BoundSettings()
        lattice = settings.lattice(grid)
        rx, ry, rpsi = lattice.resolution
        n_psi = lattice.counts[2]
        dt = robot.dt
        std = robot.noise_std(robot.actions)
        pairs, lows, ups, left_out = [], [], [], []
        v_max = 0.0
        counts = interval_counts(robot, lattice, settings.intervals)
        for a, (v, w) in enumerate(robot.actions):
            sv, sw = std[a]
            k_v, k_w = counts[a]
            ev, lv, uv = axis_intervals(sv, k_v)
            ew, lw, uw = axis_intervals(sw, k_w)
            iv, iw = np.meshgrid(np.arange(len(lv)), np.arange(len(lw)), indexing="ij")
            iv, iw = iv.reshape(-1), iw.reshape(-1)
            pairs.append(np.stack([v + ev[iv], v + ev[iv + 1], w + ew[iw], w + ew[iw + 1]],
                                  axis=1))
            low = lv[iv] * lw[iw] * (1 - 4 * _EPS)
            up = np.minimum(uv[iv] * uw[iw] * (1 + 4 * _EPS), 1.0)
            keep = _heavy_pairs(up)
            # the left-out pairs' upper masses, summed exactly and rounded up
            left_out.append(math.fsum(up[~keep]) * (1 + 4 * _EPS))
            pairs[-1] = pairs[-1][keep]
            lows.append(low[keep])
            ups.append(up[keep])
            v_max = max(v_max, float(np.abs(pairs[-1][:, :2]).max()))
        beyond = 2 * 2.0 * float(ndtr(-NOISE_RANGE)) * (1 + 1e-6) + 1e-15
        tail = beyond + np.asarray(left_out) + 1e-15
        pieces = max(1, int(np.ceil(v_max * dt / min(rx, ry))))
        n_pair = max(len(p) for p in pairs)
        land = np.zeros((robot.n_actions, n_psi, n_pair, 6), np.int32)
        land[..., 3:] = 0  # padding pairs (none has mass) get empty windows
        psi0 = lattice.origin[2] + np.arange(n_psi) * rpsi
        for a in range(robot.n_actions):
            p = pairs[a]
            box = arc_box(psi0[:, None], psi0[:, None] + rpsi, p[None, :, 0], p[None, :, 1],
                          p[None, :, 2], p[None, :, 3], dt, dt)
            land[a, :, :len(p)] = _land_windows(box, (rx, ry, rpsi), n_psi)
        # stencil entries: per plane the distinct windows, masses summed (rounded by the
        # margin of the product, which adds one float64 rounding per term)
        keys_all, sid_map = [], {}
        plane_of, low_of, up_of = [], [], []
        for a in range(robot.n_actions):
            n = len(pairs[a])
            win = land[a, :, :n].reshape(-1, 6)
            planes = np.repeat(a * n_psi + np.arange(n_psi), n)
            keys = np.concatenate([planes[:, None], win], axis=1)
            uniq, inv = np.unique(keys, axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            keys_all.append(uniq)
            low_of.append(np.bincount(inv, np.tile(lows[a], n_psi), len(uniq)))
            up_of.append(np.bincount(inv, np.tile(ups[a], n_psi), len(uniq)))
            plane_of.append(uniq[:, 0])
        keys = np.concatenate(keys_all)
        shapes_arr, sid = np.unique(keys[:, 4:7], axis=0, return_inverse=True)
        for i, s in enumerate(shapes_arr):
            sid_map[i] = tuple(int(x) for x in s)
        sid = sid.reshape(-1)
        planes = keys[:, 0]
        n_planes = robot.n_actions * n_psi
        # entries sorted by (group of shapes, plane, shape, offsets): the product runs one
        # group of HELD_SHAPES window shapes at a time, every entry of a plane in one sum
        group = sid // HELD_SHAPES
        order = np.lexsort((keys[:, 1], keys[:, 2], keys[:, 3], sid, planes, group))
        sid_o, planes_o, group_o = sid[order], planes[order], group[order]
        n_groups = int(group.max(initial=-1)) + 1
        ptr = np.empty((n_groups, n_planes + 1), np.int64)
        start = np.searchsorted(group_o, np.arange(n_groups + 1))
        for i in range(n_groups):
            ptr[i] = start[i] + np.searchsorted(planes_o[start[i]:start[i + 1]],
                                                np.arange(n_planes + 1))
        e_low = np.concatenate(low_of)[order]
        e_up = np.concatenate(up_of)[order]
        reach = int(max(np.abs(land[..., :2]).max(initial=0),
                        np.abs(land[..., :2] + land[..., 3:5]).max(initial=0)))
        reach = max(reach, pieces + 2) + 1
        return cls(lattice, robot, settings, pairs, lows, ups, land,
                   [sid_map[i] for i in range(len(shapes_arr))], ptr,
                   sid_o.astype(np.int64), np.bincount(planes_o, minlength=n_planes),
                   np.mod(keys[order, 3], n_psi).astype(np.int64),
                   keys[order, 2].astype(np.int64), keys[order, 1].astype(np.int64),
                   e_low, e_up, tail, reach, pieces)

    # -- map-dependent part ---------------------------------------------------------------
    def footprints(self, a: int, j: int | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (x, y) windows of the pieces of the swept motion of action ``a`` from yaw plane
        ``j``: anchors and widths ``(P, K, 2)`` each (lattice cells, relative to B); for an
        array of planes ``(len(j), P, K, 2)``, elementwise the same."""
        rx, ry, rpsi = self.grid.resolution
        p = self.pairs[a]
        dt = self.robot.dt
        t = np.arange(self.pieces + 1) / self.pieces * dt
        j = np.asarray(j)
        psi0 = self.grid.origin[2] + j.reshape(j.shape + (1, 1)) * rpsi
        box = arc_box(psi0, psi0 + rpsi, p[:, None, 0], p[:, None, 1], p[:, None, 2],
                      p[:, None, 3], t[None, :-1], t[None, 1:])
        box = np.broadcast_arrays(*box)
        d_lo = np.stack([box[0] / rx, box[2] / ry], axis=-1)
        d_hi = np.stack([box[1] / rx, box[3] / ry], axis=-1)
        return window_cells(np.zeros(2), np.ones(2), d_lo, d_hi)

    def blocked_mass(self, safe_low: np.ndarray, live: np.ndarray) -> np.ndarray:
        """``(m n_psi, ny, nx)`` float32: per (action, yaw plane) and (x, y) lattice cell the
        mass (rounded up, to float32 too) of the noise pairs whose swept motion meets an
        (x, y) lattice cell outside ``safe_low`` (or leaves the grid) while their landing
        window holds no cell outside ``live`` (module docstring). Only cells within reach of
        an unsafe cell and in ``live`` are filled (elsewhere nothing is blocked, or the
        value is 0 anyway).

        ``safe_low`` is the (x, y) (or (yaw, y, x), reduced with all over yaw) certainly safe
        mask, ``live`` the (yaw, y, x) cells where V may be nonzero.

        The unsafe cells (padded) are cut into rectangles (:func:`_rectangles`); per window
        shape the anchors whose window holds a dead cell are one bit each
        (:func:`_window_dead`); per (action, yaw plane) the sparse table of the footprints'
        offset bits (:func:`reach_ros.core.compiled.footprint_offsets`,
        :func:`reach_ros.core.compiled.offset_table`) and the distinct landing windows go to
        :func:`reach_ros.core.compiled.blocked_planes`, which sums the masses in pair order."""
        safe = np.asarray(safe_low, bool)
        if safe.ndim == 3:
            safe = safe.all(axis=0)
        live = np.asarray(live, bool).reshape(self.grid.shape)
        n_psi, ny, nx = self.grid.shape
        r = self.reach
        m = self.n_actions
        out = np.zeros((m * n_psi, ny, nx), np.float32)
        unsafe = np.pad(~safe, r, constant_values=True)
        live_xy = live.any(axis=0)
        rects = _rectangles(unsafe)
        # per window shape: which anchors' windows hold a dead cell (V = 0 at every stage;
        # off the grid too), x packed in bits
        dead_bits = _window_dead(np.pad(~live, [(0, 0), (r, r), (r, r)], constant_values=True),
                                 self.shapes)
        keys = _shape_key(np.array(self.shapes, np.int64).reshape(-1, 3))
        shape_order = np.argsort(keys)
        shape_keys = keys[shape_order]
        margin = 4 * (max(len(p) for p in self.pairs) + 2) * _EPS
        near_of: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for a in range(m):
            n = len(self.pairs[a])
            n_words = -(-n // 64)
            p_low = np.ascontiguousarray(self.pair_low[a])
            feet = []
            for j0 in range(0, n_psi, 8):  # 8 planes at a time (the temporaries stay small)
                anchor, width = self.footprints(a, np.arange(j0, min(j0 + 8, n_psi)))
                feet += [tuple(np.ascontiguousarray(np.moveaxis(arr, -1, 0), np.int64)
                               for arr in (anchor[i], width[i])) for i in range(len(anchor))]
            # this action's footprints reach +- span cells: only cells that near an unsafe
            # cell can be blocked (every other cell's footprints are all safe)
            span = max(max(-px.min(), -py.min(), (px + qx).max() - 1, (py + qy).max() - 1)
                       for (px, py), (qx, qy) in feet)
            span = int(max(span, 0))
            if span > r:
                raise BoundError("a swept footprint leaves the operator's reach")
            if span not in near_of:
                w = 2 * span + 1
                near = maximum_filter(unsafe.astype(np.uint8), size=w)[r:-r, r:-r]
                cells = np.flatnonzero((near.astype(bool) & live_xy).reshape(-1))
                # per padded row y the rectangles that meet rows y - span..y + span
                y = np.arange(unsafe.shape[0])[:, None]
                meets = (rects[None, :, 0] <= y + span) & (rects[None, :, 1] >= y - span)
                rect_ptr = np.concatenate([[0], np.cumsum(meets.sum(axis=1))])
                near_of[span] = (cells.astype(np.int64), rect_ptr.astype(np.int64),
                                 np.nonzero(meets)[1].astype(np.int64))
            cells, rect_ptr, rect_of = near_of[span]
            if cells.size == 0:
                continue
            side = 2 * span + 1
            n_l = int(side).bit_length()
            table = np.empty((n_l, n_l, side, side, n_words), np.uint64)
            for j in range(n_psi):
                (px, py), (qx, qy) = feet[j]
                offset_table(footprint_offsets(px, py, qx, qy, span, n_words), table)
                wins, win_of = np.unique(self.land[a, j, :n], axis=0, return_inverse=True)
                wins = wins.astype(np.int64).T.copy()
                win_shape = shape_order[np.searchsorted(shape_keys, _shape_key(wins[3:].T))]
                run_split(blocked_planes, cells.size, cells, unsafe, rect_ptr, rect_of, rects,
                          r, table, win_of.reshape(-1).astype(np.int64), win_shape, wins[0],
                          wins[1], np.mod(j + wins[2], n_psi), dead_bits, p_low, margin,
                          out[a * n_psi + j].reshape(-1), span)
        return out

    # -- the one-step operator ------------------------------------------------------------
    def window_extremes(self, v: np.ndarray, lower: bool):
        """Yield ``(g, ext)`` for every group g of :data:`HELD_SHAPES` consecutive window
        shapes (:meth:`group_shapes`), one group at a time: ``ext[t]`` ``(n_psi, ny + 2R,
        nx + 2R)`` float32 the min (``lower``) or max of v over the window of the group's
        t-th shape anchored at each lattice cell, padded by R = reach zeros in x and y (off
        the grid V = 0; beyond the padding too), yaw wrapping; ``ext`` is overwritten by the
        next group. The shapes are sorted by (wx, wy, wyaw), so that the x and the (x, y)
        extremes are computed once per width and kept only while they are needed; each pass
        is :func:`reach_ros.core.compiled.slide_axis` (van Herk / Gil-Werman, compiled,
        every CPU)."""
        r = self.reach
        n_psi, ny, nx = self.grid.shape
        vp = self._scratch("v", (n_psi, ny + 2 * r, nx + 2 * r))
        vp.fill(0.0)
        vp[:, r:r + ny, r:r + nx] = np.asarray(v, np.float32).reshape(self.grid.shape)
        x_key, x_ext, xy_key, xy_ext = None, None, None, None
        held = self._scratch("held", (min(HELD_SHAPES, len(self.shapes)), *vp.shape))
        for g in range(self.ptr.shape[0]):
            for t, i in enumerate(self.group_shapes(g)):
                wx, wy, wpsi = self.shapes[i]
                if x_key != wx:
                    x_key, x_ext, xy_key, xy_ext = wx, None, None, None
                    x_ext = slide_axis(vp, wx, 2, lower, False, self._scratch("x", vp.shape))
                if xy_key != wy:
                    xy_key, xy_ext = wy, None
                    xy_ext = slide_axis(x_ext, wy, 1, lower, False,
                                        self._scratch("xy", vp.shape))
                if min(wpsi, self.n_psi) > 1:
                    slide_axis(xy_ext, min(wpsi, self.n_psi), 0, lower, True, held[t])
                else:
                    held[t] = xy_ext
            yield g, held

    def _scratch(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        """The float32 work array ``name`` of ``shape``, kept between calls: a step writes the
        memory the step before used, instead of fresh pages (each first write of a page
        faults, which at the shipped lattice cost more than the running extremes)."""
        buf = self._work.get(name)
        if buf is None or buf.shape != shape:
            buf = self._work[name] = np.empty(shape, np.float32)
        return buf

    def group_shapes(self, g: int) -> range:
        """The indices into ``shapes`` of group ``g`` (:meth:`window_extremes`)."""
        return range(g * HELD_SHAPES, min((g + 1) * HELD_SHAPES, len(self.shapes)))

    def margin(self) -> float:
        """gamma_{k+2} for the largest plane's k entries in float32, plus the float64
        roundings of the merged masses and of the scaling."""
        u = float(np.finfo(np.float32).eps) / 2
        k2 = int(self.plane_entries.max(initial=0)) + 2
        n_pair = max(len(p) for p in self.pairs)
        return k2 * u / (1.0 - k2 * u) + (n_pair + 2) * _EPS

    def q_values(self, v: np.ndarray, lower: bool, blocked: np.ndarray | None = None
                 ) -> np.ndarray:
        """Q_low (``lower``: rounded down, minus the blocked mass) or Q_up (rounded up, plus
        the mass beyond the noise range) of every action on every lattice cell against
        V_{k+1} = ``v``, ``(m, n_psi, ny, nx)`` float32 (:meth:`candidate_values` with every
        action a candidate of every cell)."""
        m = self.n_actions
        cells = tuple(c // f for c, f in zip(self.grid.shape, self.settings.factors(
            self.grid)[::-1]))
        every = np.broadcast_to(np.arange(m).reshape(m, 1, 1, 1), (m, *cells))
        return self.candidate_values(v, lower, blocked, np.ascontiguousarray(every))

    def candidate_values(self, v: np.ndarray, lower: bool, blocked: np.ndarray | None,
                         cand: np.ndarray, screen: np.ndarray | None = None,
                         ratio: tuple[int, int] = (1, 1)) -> np.ndarray:
        """The bound of each cell's candidate actions on its lattice cells: ``out[s, z, y,
        x]`` is Q_low (``lower``) or Q_up of action ``cand[s]`` of the cell holding lattice
        cell (z, y, x), against V_{k+1} = ``v``, float32 rounded outwards
        (:func:`reach_ros.core.compiled.shape_planes` a group of shapes at a time, then
        :func:`reach_ros.core.compiled.finish_planes`), tightened by ``screen`` (``(m, *box
        grid)`` float32 bounds for every point of the coarser boxes, ``ratio`` = (yaw, x and
        y) lattice cells per box) where given.

        Parameters
        ----------
        v : numpy.ndarray
            V_{k+1} on the lattice.
        lower : bool
            The lower bound (else the upper bound).
        blocked : numpy.ndarray or None
            The lower bound's blocked mass (:meth:`blocked_mass`), or None.
        cand : numpy.ndarray
            ``(k, nz, ny, nx)`` int64 candidate actions per cell (repeats allowed).
        screen : numpy.ndarray, optional
            Screening bounds of every action on the coarser boxes.
        ratio : tuple of int
            Lattice cells per screening box in yaw and in x and y.

        Returns
        -------
        numpy.ndarray
            ``(k, n_psi, ny, nx)`` float32.
        """
        n_psi, ny, nx = self.grid.shape
        m, r = self.n_actions, self.reach
        fx, _, fz = self.settings.factors(self.grid)
        cand = np.ascontiguousarray(cand, np.int64)
        k = cand.shape[0]
        run_ptr, run_x0, run_n = candidate_runs(cand, m, RUN_GAP)
        # rows whose every window reads only zeros of v have a sum of exactly 0
        rows = np.asarray(v).reshape(self.grid.shape).any(axis=(0, 2))
        rows = np.pad(rows, r)
        cum = np.concatenate([[0], np.cumsum(rows)])
        lo_y, hi_y = int(self.e_dy.min(initial=0)), int(self.e_dy.max(initial=0))
        span = hi_y - lo_y + max((wy for _, wy, _ in self.shapes), default=1)
        first = r + np.arange(ny) + lo_y
        live = cum[np.minimum(first + span, len(rows))] > cum[np.clip(first, 0, len(rows))]
        w_all = np.ascontiguousarray(self.e_low if lower else self.e_up, np.float32)
        acc = self._scratch("sums", (m, n_psi, ny, nx))  # set on the spans by group 0
        if self.ptr.shape[0] == 0:
            acc.fill(0.0)
        for g, ext in self.window_extremes(v, lower):
            ptr = np.ascontiguousarray(self.ptr[g])
            run_split(shape_planes, n_psi, ext, ptr, self.e_sid - g * HELD_SHAPES,
                      self.e_dpsi, self.e_dy, self.e_dx, w_all, n_psi, m, r, live, run_ptr,
                      run_x0, run_n, fz, fx, g == 0, acc)
            del ext
        gamma = self.margin()
        if lower:
            # float32 weights rounded to nearest: the margin's one rounding per input covers it
            scale, add = 1.0 - gamma, np.zeros(m)
        else:
            scale, add = 1.0 + 2.0 * gamma, np.asarray(self.tail, float)
        extra = blocked if lower and blocked is not None else np.zeros((0, 0, 0), np.float32)
        tight = screen if screen is not None else np.zeros((0, 0, 0, 0), np.float32)
        out = np.empty((k, n_psi, ny, nx), np.float32)
        run_split(finish_planes, k * n_psi * ny, acc, out, cand, fz, fx, scale, add, extra,
                  np.ascontiguousarray(tight, np.float32), ratio[0], ratio[1], lower)
        return out




def _rectangles(mask: np.ndarray) -> np.ndarray:
    """``(R, 4)`` int64 rectangles (first row, last row, first column, last column) whose
    union is the True cells of the 2-D ``mask``, disjoint: the runs of each row, a run
    continuing the rectangle above where that has the same columns."""
    rects: list[list[int]] = []
    open_: dict[tuple[int, int], int] = {}
    for y, row in enumerate(np.asarray(mask, bool)):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], row.view(np.int8), [0]])))
        now: dict[tuple[int, int], int] = {}
        for x0, x1 in zip(edges[::2].tolist(), (edges[1::2] - 1).tolist()):
            k = open_.get((x0, x1))
            if k is None:
                k = len(rects)
                rects.append([y, y, x0, x1])
            rects[k][1] = y
            now[(x0, x1)] = k
        open_ = now
    return np.array(rects, np.int64).reshape(-1, 4)


def _shape_key(shape: np.ndarray) -> np.ndarray:
    """One int64 per window shape ``(..., 3)`` (widths below 2^20)."""
    return (shape[..., 0] << 40) | (shape[..., 1] << 20) | shape[..., 2]


def _window_dead(dead: np.ndarray, shapes: list[tuple[int, int, int]]) -> np.ndarray:
    """``(S, n_psi, Y, ceil(X / 64))`` uint64: for each window shape (wx, wy, wyaw) of
    ``shapes``, bit x % 64 of word x // 64 of ``[s, z, y]`` set where the window
    ``dead[z:z + wyaw (wrapping), y:y + wy, x:x + wx]`` of the ``(n_psi, Y, X)`` mask holds
    a True cell (anchors whose window leaves the array: undefined). By doubling ORs of the
    packed mask shifted per axis (exact, bit operations only); the shapes sorted by (wx, wy),
    so the x and the (x, y) passes are shared."""
    n_psi, n_y, n_x = dead.shape
    n_xw = -(-n_x // 64)
    packed = np.packbits(dead, axis=2, bitorder="little")
    packed = np.pad(packed, [(0, 0), (0, 0), (0, n_xw * 8 - packed.shape[2])])
    packed = np.ascontiguousarray(packed).view("<u8").astype(np.uint64)
    out = np.empty((len(shapes), n_psi, n_y, n_xw), np.uint64)

    def grow(a: np.ndarray, w: int, shift_or) -> np.ndarray:
        a = a.copy()
        c = 1
        while c < w:  # a[i] = OR of the c cells from i; then of c + s cells
            s = min(c, w - c)
            shift_or(a, s)
            c += s
        return a

    def or_x(a: np.ndarray, s: int) -> None:
        q, r = divmod(s, 64)
        moved = np.zeros_like(a)
        if q < n_xw:
            if r == 0:
                moved[..., :n_xw - q] = a[..., q:]
            else:
                moved[..., :n_xw - q] = a[..., q:] >> np.uint64(r)
                moved[..., :n_xw - q - 1] |= a[..., q + 1:] << np.uint64(64 - r)
        a |= moved

    def or_y(a: np.ndarray, s: int) -> None:
        a[:, :-s] |= a[:, s:].copy()

    def or_yaw(a: np.ndarray, s: int) -> None:
        a |= np.roll(a, -s, axis=0)

    x_key, x_or, xy_key, xy_or = None, None, None, None
    for i in sorted(range(len(shapes)), key=lambda k: shapes[k]):
        wx, wy, wpsi = shapes[i]
        if x_key != wx:
            x_key, x_or, xy_key = wx, grow(packed, wx, or_x), None
        if xy_key != wy:
            xy_key, xy_or = wy, grow(x_or, wy, or_y)
        out[i] = grow(xy_or, min(wpsi, n_psi), or_yaw)
    return out


def _round_width(width: np.ndarray) -> np.ndarray:
    """Each width rounded up to the next of 1, 2, 3, 4, 6, 8, 12, 16, 24, ... (2^k and
    3 2^(k-1))."""
    w = np.maximum(np.asarray(width, np.int64), 1)
    p = 2 ** np.floor(np.log2(w)).astype(np.int64)  # the power of 2 at or below
    return np.where(w == p, w, np.where(w <= 3 * p // 2, 3 * p // 2, 2 * p))


def _heavy_pairs(up: np.ndarray, budget: float | None = None) -> np.ndarray:
    """Boolean per noise pair: False for the lightest pairs whose upper masses sum to at most
    ``budget`` (default :data:`TAIL_MASS`), which the operator leaves out of its sums (their
    mass counts 0 for V_low and 1 for V_up, like the mass beyond :data:`NOISE_RANGE`)."""
    budget = TAIL_MASS if budget is None else budget
    order = np.argsort(up, kind="stable")
    keep = np.ones(len(up), bool)
    keep[order[np.cumsum(up[order]) <= budget]] = False
    return keep


def _land_windows(box: tuple[np.ndarray, ...], res: tuple[float, float, float], n_psi: int
                  ) -> np.ndarray:
    """``(..., 6)`` int32: the lattice window (anchor x, y, yaw; widths x, y, yaw) that the
    landing box from one lattice cell meets (open cells, rounded outwards), yaw widths
    capped at ``n_psi``."""
    rx, ry, rpsi = res
    dx_lo, dx_hi, dy_lo, dy_hi, t_lo, t_hi = np.broadcast_arrays(*box)
    d_lo = np.stack([dx_lo / rx, dy_lo / ry, t_lo / rpsi], axis=-1)
    d_hi = np.stack([dx_hi / rx, dy_hi / ry, t_hi / rpsi], axis=-1)
    anchor, width = window_cells(np.zeros(3), np.ones(3), d_lo, d_hi)
    # widths rounded up to 1, 2, 3, 4, 6, 8, 12, 16, ...: a window grown beyond the box is
    # still a sound window (its min is lower, its max higher) and the shapes stay few
    width = _round_width(width)
    width[..., 2] = np.minimum(width[..., 2], n_psi)
    return np.concatenate([anchor, width], axis=-1).astype(np.int32)
