"""Sound bounds for linear-Gaussian systems: the heading robot's argument over the image box
of B.

For x' = A x + B u + w with w = L z, z ~ N(0, I) (L the Cholesky factor of the noise
covariance), split every noise axis into intervals of rigorous normal mass (within
[-:data:`NOISE_RANGE`, :data:`NOISE_RANGE`]) and take their products, the noise boxes Z. For x
in a lattice cell B and z in Z the next state lies in the box ``A B + B u + L Z`` (interval
arithmetic, rounded outwards), so

    Q_low(B, u) = sum_Z p_low(Z) min_{B' met by the box} V_low(B')

is a lower bound on E[V_low(x') | x, u] for every x in B (and the same with max and p_up, plus
the mass beyond the range charged 1, for V_up). Unlike the heading robot the box depends on
B (A is not the identity), so the operator is a sparse matrix from window extremes to lattice
cells, built once; a step is one sparse product. A window that leaves the grid contributes 0
to the lower bound (off the grid V = 0) and is cut to the grid for the upper bound.

Swept semantics (``path: swept``) are certified only for the :class:`DoubleIntegrator`, whose
motion within the step is known (constant acceleration ``u + w_v / dt``): the positions and
velocities over each of :data:`PATH_PIECES` time pieces are bounded by interval arithmetic and
an interval is charged 0 where such a box meets a lattice cell that is not certainly safe. A
generic linear-Gaussian system only interpolates its motion, so swept bounds are refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.special import ndtr, ndtri

from ..grid import Grid
from ..systems import DoubleIntegrator, LinearGaussian

__all__ = ["NOISE_RANGE", "PATH_PIECES", "LinearBoundOperator", "noise_boxes"]

#: each standard-normal noise axis is cut to [-8, 8]; the mass outside (< 1.3e-15 per axis)
#: counts 0 for the lower bound and 1 for the upper bound
NOISE_RANGE = 8.0
#: time pieces of the double integrator's motion checked under swept semantics
PATH_PIECES = 8
#: absolute margin on each interval's normal mass (ndtr is accurate to ~1e-16)
_MASS_MARGIN = 1e-14
_EPS = float(np.finfo(float).eps)
#: cells x noise boxes per chunk of the operator build
_CHUNK = 1 << 21


def noise_boxes(system: LinearGaussian, lattice: Grid, max_intervals: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """The noise boxes Z: their image boxes ``L Z`` and masses rounded down and up.

    An axis of z whose image over the whole range is below 1e-3 lattice cells gets one
    interval; the others ``min(max_intervals, ceil(4 x image in lattice cells))`` intervals of
    equal normal mass, so that a central interval's image is about a quarter of a cell.

    Parameters
    ----------
    system : LinearGaussian
        The system (its noise covariance).
    lattice : Grid
        The lattice the bound is computed on.
    max_intervals : int
        The most intervals per noise axis (``bounds.intervals``).

    Returns
    -------
    lo, hi : ndarray (n_Z, n)
        The image boxes ``L Z``, rounded outwards.
    p_low, p_up : ndarray (n_Z,)
        Masses of the boxes, rounded down and up.
    tail : float
        An upper bound on the mass outside every box.
    """
    L = np.linalg.cholesky(system.noise_cov)
    res = np.asarray(lattice.resolution)
    n = L.shape[0]
    edges, lows, ups = [], [], []
    for j in range(n):
        spread = 2 * NOISE_RANGE * float(np.max(np.abs(L[:, j]) / res))
        k = 1 if spread < 1e-3 else int(min(max_intervals, np.ceil(4 * spread)))
        q = np.linspace(ndtr(-NOISE_RANGE), ndtr(NOISE_RANGE), k + 1)
        e = ndtri(q)
        e[0], e[-1] = -NOISE_RANGE, NOISE_RANGE
        e = np.maximum.accumulate(e)
        mass = ndtr(e[1:]) - ndtr(e[:-1])
        edges.append(e)
        lows.append(np.clip(mass - _MASS_MARGIN, 0.0, 1.0))
        ups.append(np.clip(mass + _MASS_MARGIN, 0.0, 1.0))
    grids = np.meshgrid(*[np.arange(len(e) - 1) for e in edges], indexing="ij")
    idx = [g.reshape(-1) for g in grids]
    z_lo = np.stack([edges[j][idx[j]] for j in range(n)], axis=1)
    z_hi = np.stack([edges[j][idx[j] + 1] for j in range(n)], axis=1)
    p_low = np.prod([lows[j][idx[j]] for j in range(n)], axis=0) * (1 - 2 * n * _EPS)
    p_up = np.prod([ups[j][idx[j]] for j in range(n)], axis=0) * (1 + 2 * n * _EPS)
    lo, hi = _image(L, z_lo, z_hi)
    tail = n * 2.0 * float(ndtr(-NOISE_RANGE)) * (1 + 1e-6) + 1e-15
    return lo, hi, p_low, p_up, tail


def _image(M: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box ``M [lo, hi]`` (rows of lo/hi are boxes), rounded outwards rigorously: each
    product and the sum err by at most (n + 1) eps of the sum of the magnitudes."""
    a = lo[:, None, :] * M[None]
    b = hi[:, None, :] * M[None]
    err = (M.shape[1] + 2) * _EPS * (np.abs(a) + np.abs(b)).sum(axis=2)
    return (np.minimum(a, b).sum(axis=2) - err, np.maximum(a, b).sum(axis=2) + err)


def _cells(lattice: Grid, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index ranges [first, last] per axis of the open lattice cells the boxes meet (a box edge
    exactly on a grid line does not meet the cell beyond it), rounded outwards."""
    origin, res = np.asarray(lattice.origin), np.asarray(lattice.resolution)
    f_lo = (lo - origin) / res
    f_hi = (hi - origin) / res
    slack = 4 * _EPS * (np.abs(f_lo) + np.abs(f_hi) + np.abs(origin / res)) + 1e-300
    first = np.floor(f_lo - slack).astype(np.int64)
    last = np.ceil(f_hi + slack).astype(np.int64) - 1
    return first, np.maximum(last, first)


@dataclass
class LinearBoundOperator:
    """The bound operator of a linear-Gaussian system on the sub-box lattice (module
    docstring): sparse matrices ``S_low``/``S_up`` ((m x n_lattice) x (n_shapes x n_lattice))
    from the window extremes of V to Q, and the window shapes."""

    grid: Grid
    system: LinearGaussian
    settings: object
    shapes: list[tuple[int, int]]
    s_low: sparse.csr_matrix
    s_up: sparse.csr_matrix
    tail: float
    box_lo: np.ndarray = field(repr=False)
    box_hi: np.ndarray = field(repr=False)
    p_low: np.ndarray = field(repr=False)
    gamma: float = field(init=False)

    def __post_init__(self) -> None:
        k = max(int(np.diff(self.s_low.indptr).max(initial=1)),
                int(np.diff(self.s_up.indptr).max(initial=1)))
        self.gamma = (k + 2) * _EPS / (1 - (k + 2) * _EPS)

    @property
    def n_actions(self) -> int:
        return self.system.n_actions

    @property
    def columns(self) -> np.ndarray:
        """The distinct (row, window) entries of the lower operator (for the solve's info)."""
        return self.s_low.indices

    @classmethod
    def build(cls, system: LinearGaussian, grid: Grid, settings) -> LinearBoundOperator:
        """Precompute the sparse operators for ``system`` on the lattice of ``grid``."""
        lattice = settings.lattice(grid)
        z_lo, z_hi, p_low, p_up, tail = noise_boxes(system, lattice, settings.intervals)
        counts = np.asarray(lattice.counts)
        centres = lattice.centres()
        half = np.asarray(lattice.resolution) / 2
        b_lo, b_hi = _image(system.A, centres - half, centres + half)  # A B per lattice cell
        m, n_lat, n_z = system.n_actions, lattice.n_cells, len(p_low)
        shift = system.actions @ system.B.T  # (m, n)
        shape_ids: dict[tuple[int, ...], int] = {}
        parts_low: list[tuple[np.ndarray, ...]] = []
        parts_up: list[tuple[np.ndarray, ...]] = []
        step = max(1, _CHUNK // max(1, n_z))
        strides = lattice.strides()
        for u in range(m):
            for c0 in range(0, n_lat, step):
                c1 = min(n_lat, c0 + step)
                lo = b_lo[c0:c1, None] + shift[u] + z_lo[None]  # (cells, n_Z, n)
                hi = b_hi[c0:c1, None] + shift[u] + z_hi[None]
                err = 2 * _EPS * (np.abs(lo) + np.abs(hi))
                first, last = _cells(lattice, lo - err, hi + err)
                rows = np.broadcast_to(u * n_lat + np.arange(c0, c1)[:, None], first.shape[:2])
                probs = (p_low, p_up)
                for upper, parts in ((False, parts_low), (True, parts_up)):
                    if upper:
                        f = np.maximum(first, 0)
                        l_ = np.minimum(last, counts - 1)
                        keep = np.all(f <= l_, axis=2)
                    else:
                        f, l_ = first, last
                        keep = np.all((first >= 0) & (last < counts), axis=2)
                    width = (l_ - f + 1)[keep]
                    anchor = (f[keep] * strides).sum(axis=1)
                    uniq, inv = _unique_rows(width)
                    sid = np.array([shape_ids.setdefault(tuple(int(v) for v in w), len(shape_ids))
                                    for w in uniq], np.int64)
                    cols = sid[inv] * n_lat + anchor
                    weights = np.broadcast_to(probs[upper][None], keep.shape)[keep]
                    parts.append((rows[keep], cols, weights))
        shapes = [tuple(int(v) for v in w) for w in shape_ids]
        n_cols = max(1, len(shapes)) * n_lat

        def assemble(parts):
            r = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
            c = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.int64)
            w = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)
            mat = sparse.csr_matrix((w, (r, c)), shape=(m * n_lat, n_cols))
            mat.sum_duplicates()
            return mat

        return cls(lattice, system, settings, shapes, assemble(parts_low), assemble(parts_up),
                   tail, z_lo, z_hi, p_low)

    # -- map-dependent part ---------------------------------------------------------------
    def blocked_mass(self, safe_low: np.ndarray, live: np.ndarray) -> np.ndarray:
        """``(m, n_lattice)``: the lower-rounded mass of the noise boxes whose motion may meet
        a lattice cell outside ``safe_low`` (or leave the grid) while their landing window
        lies in ``live`` (double integrator only; module docstring)."""
        system, lattice = self.system, self.grid
        if not isinstance(system, DoubleIntegrator):
            raise ValueError("swept bounds need a motion model (the double integrator)")
        counts = np.asarray(lattice.counts)
        sat_bad = _summed_area(~np.asarray(safe_low, bool))
        sat_dead = _summed_area(~np.asarray(live, bool))
        centres = lattice.centres()
        half = np.asarray(lattice.resolution) / 2
        p_lo, p_hi = centres[:, 0] - half[0], centres[:, 0] + half[0]
        v_lo, v_hi = centres[:, 1] - half[1], centres[:, 1] + half[1]
        dt = system.dt
        m, n_lat, n_z = system.n_actions, lattice.n_cells, len(self.p_low)
        out = np.zeros((m, n_lat))
        b_lo, b_hi = _image(system.A, centres - half, centres + half)
        shift = system.actions @ system.B.T
        step = max(1, _CHUNK // max(1, n_z * PATH_PIECES))
        t = np.linspace(0.0, dt, PATH_PIECES + 1)
        for u in range(m):
            acc = float(system.actions[u, 0])
            a_lo = acc + self.box_lo[:, 1] / dt  # (n_Z,): the held acceleration
            a_hi = acc + self.box_hi[:, 1] / dt
            for c0 in range(0, n_lat, step):
                c1 = min(n_lat, c0 + step)
                sl = slice(c0, c1)
                hit = np.zeros((c1 - c0, n_z), bool)
                for k in range(PATH_PIECES):
                    t0, t1 = t[k], t[k + 1]
                    pos_lo = (p_lo[sl, None] + np.minimum(v_lo[sl] * t0, v_lo[sl] * t1)[:, None]
                              + np.minimum(a_lo * t0 * t0, a_lo * t1 * t1)[None] / 2)
                    pos_hi = (p_hi[sl, None] + np.maximum(v_hi[sl] * t0, v_hi[sl] * t1)[:, None]
                              + np.maximum(a_hi * t0 * t0, a_hi * t1 * t1)[None] / 2)
                    vel_lo = v_lo[sl, None] + np.minimum(a_lo * t0, a_lo * t1)[None]
                    vel_hi = v_hi[sl, None] + np.maximum(a_hi * t0, a_hi * t1)[None]
                    lo = np.stack(np.broadcast_arrays(pos_lo, vel_lo), axis=2)
                    hi = np.stack(np.broadcast_arrays(pos_hi, vel_hi), axis=2)
                    err = 8 * _EPS * (np.abs(lo) + np.abs(hi) + 1.0)
                    hit |= _meets(sat_bad, counts, *_cells(lattice, lo - err, hi + err))
                lo = b_lo[sl, None] + shift[u] + self.box_lo[None]
                hi = b_hi[sl, None] + shift[u] + self.box_hi[None]
                err = 2 * _EPS * (np.abs(lo) + np.abs(hi))
                dead = _meets(sat_dead, counts, *_cells(lattice, lo - err, hi + err))
                out[u, sl] = (hit & ~dead) @ self.p_low
        return out * (1.0 + 1e-12)

    # -- the one-step operator ------------------------------------------------------------
    def window_extremes(self, v: np.ndarray, lower: bool) -> np.ndarray:
        """``(n_shapes, ny, nx)``: per shape (wx, wy), the min (``lower``) or max of v over
        the window anchored at each cell (windows that would leave the grid are never used)."""
        v = np.asarray(v, float).reshape(self.grid.shape)
        ny, nx = v.shape
        op = np.min if lower else np.max
        out = np.zeros((max(1, len(self.shapes)), ny, nx))
        for k, (wx, wy) in enumerate(self.shapes):
            a = np.lib.stride_tricks.sliding_window_view(v, wx, axis=1)
            a = op(a, axis=-1)
            a = op(np.lib.stride_tricks.sliding_window_view(a, wy, axis=0), axis=-1)
            out[k, : a.shape[0], : a.shape[1]] = a
        return out

    def q_values(self, v: np.ndarray, lower: bool, blocked: np.ndarray | None = None
                 ) -> np.ndarray:
        """Q_low (``lower``: rounded down, minus the blocked mass) or Q_up (rounded up, plus
        the mass beyond the noise range) against V_{k+1} = ``v`` on the lattice, shaped
        ``(m, *lattice.shape)``. One sparse product; its round-off is at most gamma_{k+2}
        relative (k terms per row, all non-negative)."""
        ext = self.window_extremes(v, lower).reshape(-1)
        m = self.n_actions
        if lower:
            q = (self.s_low @ ext) * (1.0 - self.gamma)
            q = q.reshape(m, -1)
            if blocked is not None:
                q = q - blocked
        else:
            q = (self.s_up @ ext) * (1.0 + 2.0 * self.gamma) + self.tail
            q = q.reshape(m, -1)
        return np.clip(q, 0.0, 1.0).reshape(m, *self.grid.shape)


def _unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if len(a) == 0:
        return a.reshape(0, a.shape[1] if a.ndim == 2 else 0), np.zeros(0, np.int64)
    uniq, inv = np.unique(a, axis=0, return_inverse=True)
    return uniq, inv.reshape(-1)


def _summed_area(mask: np.ndarray) -> np.ndarray:
    """Summed-area table of a 2-D mask with a leading row and column of zeros."""
    return np.pad(np.asarray(mask, np.int32), [(1, 0), (1, 0)]).cumsum(0).cumsum(1)


def _meets(sat: np.ndarray, counts: np.ndarray, first: np.ndarray, last: np.ndarray
           ) -> np.ndarray:
    """Whether each window [first, last] (per axis (x, y)) meets a marked cell or leaves the
    grid."""
    off = np.any((first < 0) | (last >= counts), axis=-1)
    f = np.clip(first, 0, counts - 1)
    l_ = np.clip(last, 0, counts - 1)
    x0, y0 = f[..., 0], f[..., 1]
    x1, y1 = l_[..., 0] + 1, l_[..., 1] + 1
    inside = (sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0]) > 0
    return off | inside
