"""The kernel of a robot with a heading on an (x, y, yaw) grid: one stencil per yaw bin.

A unicycle's transition is translation invariant in (x, y) but rotates with yaw, so the kernel
(paper section 4.1, the gridded kernel T(c' | c, u)) is a small stencil of (dx, dy, dyaw) cell
offsets per action and per yaw bin, shared by every (x, y) cell of that bin (docs/design.md,
"Heading tables"). The stencils come from ``samples`` Monte Carlo draws per (action, yaw bin),
common random numbers across the cells of a bin, each draw starting uniformly in its cell
(``start = 'cell'``, the cell average of the transition probability) or at its centre.

Applying it: for every (x, y) offset u of any stencil, the yaw slices of ``v`` shifted by u are
stacked, and one sparse matrix W (rows (action, yaw bin), columns (u, yaw bin of the
landing), periodic in yaw) maps the stack to all actions' expectations; the plane is processed
in bands of rows, and bands whose input is identically zero are skipped (their expectation is
exactly zero). Mass that leaves the (x, y) grid is lost (zero padding), never wrapped; yaw
wraps.

Swept semantics (``path = 'swept'``, docs/design.md, "Path semantics"): the obstacles live on
the (x, y) projection, so a draw's motion (``system.path`` with ``substeps`` exact points of
the arc, joined by chords) crosses a set of (x, y) cells; the kernel is the landing stencil
applied to ``1_trav v`` minus a sparse correction that holds, for the cells near untraversable
ones, the mass of the draws whose crossed set meets an untraversable cell (or leaves the
grid), as :class:`reach_ros.core.kernel.SweptStencilKernel` does in 2-D.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.ndimage import maximum_filter

from .grid import Grid
from .kernel import (
    KERNEL_TOL,
    PATH_SEMANTICS,
    ROUNDOFF_FLOOR,
    START_RULES,
    Kernel,
    KernelError,
    _check_entries,
    _unique_rows,
)
from .motion import path_offsets
from .systems import System

__all__ = ["HeadingStencilKernel", "heading_stencil_kernel", "planar_mask"]

#: plane rows per band of :meth:`HeadingStencilKernel.expectation` (4 measured 1.34x faster
#: than 16 at 0.25 m x 72 bins: docs/benchmarks.md, issue 10)
_BAND_ROWS = 4


def planar_mask(mask: np.ndarray, grid: Grid) -> np.ndarray:
    """The (x, y) mask of a mask over an (x, y, yaw) grid that does not depend on yaw.

    Parameters
    ----------
    mask : numpy.ndarray
        Boolean, shaped ``grid.shape`` (``(n_yaw, n_y, n_x)``) or ``grid.planar().shape``.
    grid : Grid
        The (x, y, yaw) grid.

    Returns
    -------
    numpy.ndarray
        Boolean ``(n_y, n_x)``.

    Raises
    ------
    ValueError
        A wrong shape, or a mask that differs between yaw bins (obstacles live in (x, y)).
    """
    arr = np.asarray(mask, bool)
    if arr.shape == grid.planar().shape:
        return arr
    if arr.shape != grid.shape:
        raise ValueError(f"traversable mask has shape {arr.shape}, expected {grid.shape} or "
                         f"{grid.planar().shape}")
    if not (arr == arr[:1]).all():
        raise ValueError("the traversable mask of a heading grid must be the same in every yaw "
                         "bin (obstacles live on the (x, y) projection)")
    return arr[0]


def _check_heading_grid(grid: Grid) -> None:
    if grid.ndim != 3 or grid.periodic != (False, False, True):
        raise ValueError("the heading stencil kernel needs an (x, y, yaw) grid with periodic yaw "
                         f"(reach_ros.core.grid.heading_grid), got {grid.ndim} axes, periodic "
                         f"{grid.periodic}")
    if not np.isclose(grid.resolution[2] * grid.counts[2], 2 * np.pi):
        raise ValueError("the yaw axis must cover 2 pi, got "
                         f"{grid.resolution[2] * grid.counts[2]:g} rad")


class HeadingStencilKernel(Kernel):
    """Per (action, yaw bin) stencils of (dx, dy, dyaw) offsets (module docstring).

    ``bins[a]``, ``offsets[a]`` (K, 3) and ``weights[a]`` hold action a's stencil entries:
    from a cell of yaw bin ``bins[a][k]`` the mass ``weights[a][k]`` lands ``offsets[a][k]``
    cells away (yaw offset taken modulo the number of bins). With ``traversable`` (an (x, y)
    mask) and a ``correction`` the kernel is swept (:func:`heading_stencil_kernel`).
    """

    def __init__(self, grid: Grid, bins: list[np.ndarray], offsets: list[np.ndarray],
                 weights: list[np.ndarray], info: dict, traversable: np.ndarray | None = None,
                 correction: sp.csr_matrix | None = None):
        _check_heading_grid(grid)
        self.grid = grid
        self.n_actions = len(offsets)
        self.bins = [np.asarray(b, np.int64).reshape(-1) for b in bins]
        self.offsets = [np.asarray(o, np.int64).reshape(-1, 3) for o in offsets]
        self.weights = [np.asarray(w, float).reshape(-1) for w in weights]
        self.method = "heading_stencil"
        self.info = dict(info)
        self._stacked = None
        self._matrices = None
        self.path = "landing" if traversable is None else "swept"
        self.traversable = None if traversable is None else planar_mask(traversable, grid)
        n = grid.n_cells
        self._correction = (sp.csr_matrix((self.n_actions * n, n)) if correction is None
                            else sp.csr_matrix(correction))
        self._build_operator()

    def _build_operator(self) -> None:
        n_yaw = self.grid.counts[2]
        allo = np.concatenate(self.offsets) if self.offsets else np.zeros((0, 3), np.int64)
        xy = allo[:, :2] if len(allo) else np.zeros((1, 2), np.int64)
        self._shifts, which = np.unique(xy, axis=0, return_inverse=True)
        which = which.reshape(-1)
        self._reach = int(np.abs(self._shifts).max(initial=0))
        rows, cols, data, first = [], [], [], 0
        for a, (b, off, w) in enumerate(zip(self.bins, self.offsets, self.weights)):
            u = which[first : first + len(w)]
            first += len(w)
            rows.append(a * n_yaw + b)
            cols.append(u * n_yaw + np.mod(b + off[:, 2], n_yaw))
            data.append(w)
        shape = (self.n_actions * n_yaw, len(self._shifts) * n_yaw)
        self._operator = sp.csr_matrix(
            (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=shape)
        self._operator.sum_duplicates()

    @property
    def reach(self) -> int:
        """The largest |offset| in x or y of any landing cell (swept motions: crossed cells)."""
        return max(self._reach, int(self.info.get("motion_reach", 0)))

    def validate(self) -> None:
        """Raise :class:`KernelError` unless every (action, yaw bin) stencil is sub-stochastic
        (a row holds a subset of its stencil; the swept correction only removes mass)."""
        for a, w in enumerate(self.weights):
            _check_entries(w, f"the stencil of action {a}")
        sums = np.asarray(self._operator.sum(axis=1)).reshape(-1)
        if sums.size and sums.max() > 1.0 + KERNEL_TOL:
            worst = int(sums.argmax())
            n_yaw = self.grid.counts[2]
            raise KernelError(f"malformed kernel: the stencil of action {worst // n_yaw} in yaw "
                              f"bin {worst % n_yaw} sums to {sums.max():.6g} > 1")
        _check_entries(self._correction.data, "the swept correction")

    def _landing_expectation(self, v: np.ndarray) -> np.ndarray:
        n_yaw, ny, nx = self.grid.shape
        r = self._reach
        width = nx + 2 * r
        padded = np.zeros((n_yaw, ny + 2 * r + 1, width))  # one spare row: bands read past
        padded[:, r : r + ny, r : r + nx] = v
        flat = padded.reshape(n_yaw, -1)
        base = r * width + r
        starts = self._shifts[:, 1] * width + self._shifts[:, 0]
        out = np.zeros((self.n_actions * n_yaw, ny * width))
        for y0 in range(0, ny, _BAND_ROWS):
            lo, hi = y0 * width, min(ny, y0 + _BAND_ROWS) * width
            stack = np.stack([flat[:, base + s + lo : base + s + hi] for s in starts])
            if not stack.any():
                continue
            out[:, lo:hi] = self._operator @ stack.reshape(len(starts) * n_yaw, hi - lo)
        return out.reshape(self.n_actions, n_yaw, ny, width)[..., :nx]

    def expectation(self, values: np.ndarray) -> np.ndarray:
        """``Q[a] = 1_trav (S_a (1_trav v) - C_a (1_trav v))``, shaped ``(m, n_yaw, n_y, n_x)``
        (no trav factors and no correction under landing semantics)."""
        v = np.asarray(values, float).reshape(self.grid.shape)
        if self.traversable is None:
            return self._landing_expectation(v)
        trav = self.traversable[None].astype(float)
        v = v * trav
        q = self._landing_expectation(v)
        if self._correction.nnz:
            q -= (self._correction @ v.reshape(-1)).reshape(q.shape)
        q *= trav[None]
        q[q < ROUNDOFF_FLOOR] = 0.0  # cancellation round-off of the correction
        return q

    def matrices(self) -> list[sp.csr_matrix]:
        """One CSR matrix per action over all cells (for the LP and checks: small grids)."""
        if self._matrices is not None:
            return self._matrices
        grid = self.grid
        nx, ny, n_yaw = grid.counts
        n = grid.n_cells
        jx, iy = np.meshgrid(np.arange(nx), np.arange(ny))
        jx, iy = jx.reshape(-1), iy.reshape(-1)
        trav = None if self.traversable is None else self.traversable.reshape(-1)
        mats = []
        for a, (bins, off, w) in enumerate(zip(self.bins, self.offsets, self.weights)):
            dx, dy = jx[None] + off[:, :1], iy[None] + off[:, 1:2]
            ok = (dx >= 0) & (dx < nx) & (dy >= 0) & (dy < ny)
            k, cell = np.nonzero(ok)
            src = bins[k] * nx * ny + iy[cell] * nx + jx[cell]
            dst = np.mod(bins[k] + off[k, 2], n_yaw) * nx * ny + dy[k, cell] * nx + dx[k, cell]
            mat = sp.csr_matrix((w[k], (src, dst)), shape=(n, n))
            mat.sum_duplicates()
            if trav is not None:
                mask = sp.diags(np.tile(trav, n_yaw).astype(float))
                mat = sp.csr_matrix(mask @ (mat - self._correction[a * n : (a + 1) * n]) @ mask)
                mat.data[mat.data < ROUNDOFF_FLOOR] = 0.0
                mat.eliminate_zeros()
            mats.append(mat)
        self._matrices = mats
        return mats

    def to_dict(self) -> dict:
        out = {**super().to_dict(), "stencil_nonzeros": int(self._operator.nnz),
               "xy_shifts": int(len(self._shifts))}
        if self.path == "swept":
            out.update(path="swept", correction_nonzeros=int(self._correction.nnz))
        return out


def _draws(system: System, grid: Grid, a: int, samples: int, rng: np.random.Generator,
           start: str, path: str, substeps: int):
    """``samples`` draws of action a from every yaw bin, starting in the cell (0, 0, bin)."""
    n_yaw = grid.counts[2]
    res = np.asarray(grid.resolution)
    bins = np.repeat(np.arange(n_yaw), samples)
    frac = (rng.uniform(0.0, 1.0, (len(bins), 3)) if start == "cell"
            else np.full((len(bins), 3), 0.5))
    x = np.empty((len(bins), 3))
    x[:, :2] = frac[:, :2] * res[:2]  # the start cell's lower corner at (0, 0)
    x[:, 2] = -np.pi + (bins + frac[:, 2]) * res[2]
    u = np.repeat(system.actions[a : a + 1], len(bins), axis=0)
    w = system.sample_noise(rng, len(bins))
    states = system.path(x, u, w, substeps) if path == "swept" else None
    end = states[-1] if states is not None else system.next_state(x, u, w)
    cell_xy = np.floor(end[:, :2] / res[:2]).astype(np.int64)
    end_bin = np.floor(np.mod(end[:, 2] + np.pi, 2 * np.pi) / res[2]).astype(np.int64) % n_yaw
    dyaw = np.mod(end_bin - bins + n_yaw // 2, n_yaw) - n_yaw // 2
    landing = np.concatenate([cell_xy, dyaw[:, None]], axis=1)
    return bins, landing, states


def _group(keys: np.ndarray, weight: float) -> tuple[np.ndarray, np.ndarray]:
    uniq, counts = np.unique(keys, axis=0, return_counts=True)
    return uniq, counts * weight


def heading_stencil_kernel(
    system: System, grid: Grid, samples: int = 1000, seed: int = 0, path: str = "landing",
    traversable: np.ndarray | None = None, substeps: int = 8, start: str = "cell",
) -> HeadingStencilKernel:
    """Monte Carlo stencils per (action, yaw bin) of a system invariant under (x, y) shifts.

    Valid for dynamics whose (x, y) displacement, yaw change and swept motion do not depend on
    the (x, y) position (the unicycle, :class:`reach_ros.core.systems.Unicycle`); then it is
    the per-pair Monte Carlo kernel (:func:`reach_ros.core.kernel.monte_carlo_kernel`) with
    common random numbers across the (x, y) cells of each yaw bin.

    Parameters
    ----------
    system : System
        The dynamics, state (x, y, yaw).
    grid : Grid
        An (x, y, yaw) grid (:func:`reach_ros.core.grid.heading_grid`).
    samples : int
        Draws per (action, yaw bin).
    seed : int
        Seed of the draws.
    path : str
        Path semantics, ``"landing"`` or ``"swept"``.
    traversable : numpy.ndarray or None
        The gridded safe set, the same in every yaw bin (shaped ``grid.shape`` or
        ``grid.planar().shape``); required for ``"swept"``.
    substeps : int
        Exact points of each arc joined by chords for ``"swept"``.
    start : str
        ``"cell"`` (uniform in the (x, y, yaw) cell) or ``"centre"``.

    Returns
    -------
    HeadingStencilKernel
        The kernel (swept on ``traversable`` for ``"swept"``).
    """
    _check_heading_grid(grid)
    if isinstance(samples, bool) or int(samples) != samples or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    if path not in PATH_SEMANTICS:
        raise ValueError(f"path must be one of {PATH_SEMANTICS}, got {path!r}")
    if start not in START_RULES:
        raise ValueError(f"start must be one of {START_RULES}, got {start!r}")
    if getattr(system, "state_dim", 0) != 3:
        raise ValueError("the heading stencil kernel needs a system with state (x, y, yaw)")
    trav = None
    if path == "swept":
        if traversable is None:
            raise ValueError("a swept kernel needs the traversable mask (the gridded safe set)")
        trav = planar_mask(traversable, grid)
    rng = np.random.default_rng(seed)
    share = 1.0 / samples
    bins, offsets, weights, motions = [], [], [], []
    for a in range(system.n_actions):
        b, landing, states = _draws(system, grid, a, int(samples), rng, start, path,
                                    int(substeps))
        uniq, w = _group(np.concatenate([b[:, None], landing], axis=1), share)
        bins.append(uniq[:, 0])
        offsets.append(uniq[:, 1:])
        weights.append(w)
        if states is not None:
            motions.append((a, b, landing, states))
    info = {"samples": int(samples), "seed": int(seed), "start": start}
    if trav is None:
        return HeadingStencilKernel(grid, bins, offsets, weights, info)
    correction, motion_reach = _swept_correction(grid, motions, trav, share, system.n_actions)
    info["motion_reach"] = motion_reach
    return HeadingStencilKernel(grid, bins, offsets, weights, info, trav, correction)


def _swept_correction(grid: Grid, motions: list, trav: np.ndarray, share: float,
                      n_actions: int) -> tuple[sp.csr_matrix, int]:
    """The mass, per (action, cell, landing cell), of the draws from traversable cells near
    untraversable ones whose arc crosses an untraversable (x, y) cell (or leaves the grid)."""
    nx, ny, n_yaw = grid.counts
    n, n_xy = grid.n_cells, nx * ny
    planar = Grid((0.0, 0.0), grid.resolution[:2], (nx, ny))
    rows_a, rows_b, lands, crossed, valid = [], [], [], [], []
    for a, b, landing, states in motions:
        offs, ok = path_offsets(planar, np.zeros((len(b), 2), np.int64), states[..., :2])
        rows_a.append(np.full(len(b), a))
        rows_b.append(b)
        lands.append(landing)
        crossed.append(offs)
        valid.append(ok)
    width = max(c.shape[1] for c in crossed)
    crossed = np.concatenate([np.pad(c, ((0, 0), (0, width - c.shape[1]), (0, 0)))
                              for c in crossed])
    valid = np.concatenate([np.pad(v, ((0, 0), (0, width - v.shape[1]))) for v in valid])
    act, b, land = np.concatenate(rows_a), np.concatenate(rows_b), np.concatenate(lands)
    reach = int(max(np.abs(land[:, :2]).max(initial=0), np.abs(crossed[valid]).max(initial=0)))
    base = 2 * reach + 1
    keys = (crossed[..., 0] + reach) + (crossed[..., 1] + reach) * base
    land_key = (land[:, 0] + reach) + (land[:, 1] + reach) * base
    between = valid & (keys != reach + reach * base) & (keys != land_key[:, None])
    set_rows = np.sort(np.where(between, keys, -1), axis=1)
    sets, set_id = _unique_rows(set_rows)
    # candidates: traversable cells within reach of an untraversable one (off the grid counts)
    r = max(reach, 1)
    padded = np.pad(trav, r, constant_values=False)
    near = maximum_filter((~padded).astype(np.uint8), size=2 * r + 1, mode="constant",
                          cval=1)[r:-r, r:-r].astype(bool)
    cand = np.flatnonzero((near & trav).reshape(-1))
    if cand.size == 0:
        return sp.csr_matrix((n_actions * n, n)), reach
    pw = nx + 2 * r
    pflat = (cand // nx + r) * pw + cand % nx + r
    ptrav = padded.reshape(-1)
    # blocked[s, i]: set s from candidate i meets an untraversable cell
    set_cells = [row[row >= 0] for row in sets]
    sizes = np.array([len(c) for c in set_cells])
    flat_keys = np.concatenate(set_cells) if sizes.sum() else np.zeros(0, np.int64)
    shift = (flat_keys // base - reach) * pw + flat_keys % base - reach
    uniq_shift, which = np.unique(shift, return_inverse=True)
    hits = sp.csr_matrix(~ptrav[pflat[None, :] + uniq_shift[:, None]], dtype=float)
    incidence = sp.csr_matrix((np.ones(len(shift)), (np.repeat(np.arange(len(sets)), sizes),
                                                     which.reshape(-1))),
                              shape=(len(sets), len(uniq_shift)))
    blocked = sp.csr_matrix(incidence @ hits)
    blocked.data[:] = 1.0
    # groups of draws (action, bin, landing, set) with their probabilities
    combo = np.concatenate([act[:, None], b[:, None], land, set_id[:, None]], axis=1)
    groups, gw = _group(combo, share)
    gsets = groups[:, 5]
    has_block = np.asarray(blocked.sum(axis=1)).reshape(-1) > 0
    keep = has_block[gsets]
    groups, gw, gsets = groups[keep], gw[keep], gsets[keep]
    mass = sp.csr_matrix((gw, (np.arange(len(gw)), gsets)), shape=(len(gw), len(sets)))
    mass = sp.coo_matrix(mass @ blocked)  # (groups, candidates)
    g, i = mass.row, mass.col
    land_xy = groups[g, 2:4]
    lands_on = ptrav[pflat[i] + land_xy[:, 1] * pw + land_xy[:, 0]]
    g, i, data = g[lands_on], i[lands_on], mass.data[lands_on]
    a_g, b_g, d_g = groups[g, 0], groups[g, 1], groups[g, 4]
    src = b_g * n_xy + cand[i]
    dst = (np.mod(b_g + d_g, n_yaw) * n_xy + cand[i] + groups[g, 3] * nx + groups[g, 2])
    correction = sp.csr_matrix((data, (a_g * n + src, dst)), shape=(n_actions * n, n))
    correction.sum_duplicates()
    return correction, reach
