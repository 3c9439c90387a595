"""The kernel of a robot with a heading on an (x, y, yaw) grid: one stencil per yaw bin.

A unicycle's transition is translation invariant in (x, y) but rotates with yaw, so the kernel
(paper section 4.1, the gridded kernel T(c' | c, u)) is a small stencil of (dx, dy, dyaw) cell
offsets per action and per yaw bin, shared by every (x, y) cell of that bin (docs/design.md,
"Heading tables"). The stencils come from ``samples`` Monte Carlo draws per (action, yaw bin),
common random numbers across the cells of a bin, each draw starting uniformly in its cell
(``start = 'cell'``, the cell average of the transition probability) or at its centre.

Applying it: each (action, yaw bin) plane of Q is a sum of shifted rows of the yaw slices of
``v``, one per stencil entry, in a compiled loop over planes on every CPU
(:func:`reach_ros.core.compiled.stencil_planes`); only the (x, y) box within reach of the
support of ``v`` and its rows with a nonzero source are computed (elsewhere Q is exactly 0).
Mass that leaves the (x, y) grid is lost (zero padding), never wrapped; yaw wraps.

Swept semantics (``path = 'swept'``, docs/design.md, "Path semantics"): the obstacles live on
the (x, y) projection, so a draw's motion (``system.path`` with ``substeps`` exact points of
the arc, joined by chords) crosses a set of (x, y) cells; the kernel is the landing stencil
applied to ``1_trav v`` minus a sparse correction that holds, for the cells near untraversable
ones, the mass of the draws whose crossed set meets an untraversable cell (or leaves the
grid), as :class:`reach_ros.core.kernels.swept.SweptStencilKernel` does in 2-D.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.ndimage import maximum_filter, maximum_filter1d

from ..grid import Grid
from ..motion import path_offsets
from ..systems import System
from .base import (
    KERNEL_TOL,
    PATH_SEMANTICS,
    ROUNDOFF_FLOOR,
    START_RULES,
    Kernel,
    KernelError,
    check_entries,
    unique_rows,
)
from .swept import swept_matrix

__all__ = ["HeadingStencilKernel", "heading_stencil_kernel", "planar_mask"]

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
        self._matrices = None
        self.path = "landing" if traversable is None else "swept"
        self.traversable = None if traversable is None else planar_mask(traversable, grid)
        n = grid.n_cells
        self._correction = (sp.csr_matrix((self.n_actions * n, n)) if correction is None
                            else sp.csr_matrix(correction))
        self._build_operator()

    def _build_operator(self) -> None:
        """Sort the stencil entries by plane (action, yaw bin) and compress the correction's
        rows, the layout of :func:`reach_ros.core.compiled.stencil_planes`."""
        n_yaw = self.grid.counts[2]
        n_xy = self.grid.n_cells // n_yaw
        empty = np.zeros(0, np.int64)
        planes = np.concatenate([a * n_yaw + b for a, b in enumerate(self.bins)] or [empty])
        order = np.argsort(planes, kind="stable")
        allo = np.concatenate(self.offsets or [np.zeros((0, 3), np.int64)])[order]
        bins = np.concatenate(self.bins or [empty])[order]
        self._plane_ptr = np.searchsorted(planes[order], np.arange(self.n_actions * n_yaw + 1))
        self._entry_bin = np.mod(bins + allo[:, 2], n_yaw)
        self._entry_dy = np.ascontiguousarray(allo[:, 1])
        self._entry_dx = np.ascontiguousarray(allo[:, 0])
        self._entry_w = np.concatenate(self.weights or [np.zeros(0)])[order]
        self._reach = int(np.abs(allo[:, :2]).max(initial=0))
        rows = np.flatnonzero(np.diff(self._correction.indptr))
        compressed = self._correction[rows]
        self._corr_ptr = np.searchsorted(rows // n_xy, np.arange(self.n_actions * n_yaw + 1))
        self._corr_cell = rows % n_xy
        self._corr_rows = (compressed.indptr.astype(np.int64), compressed.indices.astype(np.int64),
                           compressed.data.astype(float))

    @property
    def correction(self) -> sp.csr_matrix:
        """The swept correction C, rows ``a * n + cell`` (action a from a cell), columns the
        cells whose mass the motion loses (all zero under landing semantics); read-only by
        convention: the kernel's operator was built from it."""
        return self._correction

    @property
    def reach(self) -> int:
        """The largest |offset| in x or y of any landing cell (swept motions: crossed cells)."""
        return max(self._reach, int(self.info.get("motion_reach", 0)))

    def validate(self) -> None:
        """Raise :class:`KernelError` unless every (action, yaw bin) stencil is sub-stochastic
        (a row holds a subset of its stencil; the swept correction only removes mass)."""
        for a, w in enumerate(self.weights):
            check_entries(w, f"the stencil of action {a}")
        planes = np.repeat(np.arange(len(self._plane_ptr) - 1), np.diff(self._plane_ptr))
        sums = np.bincount(planes, weights=self._entry_w, minlength=len(self._plane_ptr) - 1)
        if sums.size and sums.max() > 1.0 + KERNEL_TOL:
            worst = int(sums.argmax())
            n_yaw = self.grid.counts[2]
            raise KernelError(f"malformed kernel: the stencil of action {worst // n_yaw} in yaw "
                              f"bin {worst % n_yaw} sums to {sums.max():.6g} > 1")
        check_entries(self._correction.data, "the swept correction")

    def expectation(self, values: np.ndarray) -> np.ndarray:
        """``Q[a] = 1_trav (S_a (1_trav v) - C_a (1_trav v))``, shaped ``(m, n_yaw, n_y, n_x)``
        (no trav factors and no correction under landing semantics).

        Computed only in the box of (x, y) cells within :attr:`reach` of the support of v and
        only on rows with a nonzero source within reach: elsewhere every term is exactly 0.
        """
        from .. import compiled

        n_yaw, ny, nx = self.grid.shape
        v = np.asarray(values, float).reshape(self.grid.shape)
        if self.traversable is not None:
            trav = self.traversable.astype(float)
            v = v * trav[None]
        else:
            trav = np.zeros((0, 0))
        planes = self.n_actions * n_yaw
        out = np.zeros((planes, ny, nx))
        rows, cols = v.any(axis=(0, 2)), v.any(axis=(0, 1))
        if not rows.any():
            return out.reshape(self.n_actions, n_yaw, ny, nx)
        reach, r = self.reach, self._reach
        ys, xs = np.flatnonzero(rows), np.flatnonzero(cols)
        box = np.array([max(ys[0] - reach, 0), min(ys[-1] + reach + 1, ny),
                        max(xs[0] - reach, 0), min(xs[-1] + reach + 1, nx)], np.int64)
        live = maximum_filter1d(rows.astype(np.uint8), 2 * r + 1, mode="constant") > 0
        padded = np.zeros((n_yaw, ny + 2 * r, nx + 2 * r))
        padded[:, r : r + ny, r : r + nx] = v
        compiled.run_split(compiled.stencil_planes, planes, padded, r, self._plane_ptr,
                           self._entry_bin, self._entry_dy, self._entry_dx, self._entry_w, live,
                           box, self._corr_ptr, self._corr_cell, *self._corr_rows,
                           v.reshape(-1), trav, ROUNDOFF_FLOOR, out)
        return out.reshape(self.n_actions, n_yaw, ny, nx)

    def matrices(self) -> list[sp.csr_matrix]:
        """One CSR matrix per action over all cells (for the LP and checks: small grids)."""
        if self._matrices is not None:
            return self._matrices
        grid = self.grid
        nx, ny, n_yaw = grid.counts
        n = grid.n_cells
        jx, iy = np.meshgrid(np.arange(nx), np.arange(ny))
        jx, iy = jx.reshape(-1), iy.reshape(-1)
        mask = (None if self.traversable is None
                else sp.diags(np.tile(self.traversable.reshape(-1), n_yaw).astype(float)))
        mats = []
        for a, (bins, off, w) in enumerate(zip(self.bins, self.offsets, self.weights)):
            dx, dy = jx[None] + off[:, :1], iy[None] + off[:, 1:2]
            ok = (dx >= 0) & (dx < nx) & (dy >= 0) & (dy < ny)
            k, cell = np.nonzero(ok)
            src = bins[k] * nx * ny + iy[cell] * nx + jx[cell]
            dst = np.mod(bins[k] + off[k, 2], n_yaw) * nx * ny + dy[k, cell] * nx + dx[k, cell]
            mat = sp.csr_matrix((w[k], (src, dst)), shape=(n, n))
            mat.sum_duplicates()
            if mask is not None:
                mat = swept_matrix(mat, self._correction[a * n : (a + 1) * n], mask)
            mats.append(mat)
        self._matrices = mats
        return mats

    def to_dict(self) -> dict:
        shifts = np.unique(np.stack([self._entry_dx, self._entry_dy], axis=1), axis=0)
        out = {**super().to_dict(), "stencil_nonzeros": int(self._entry_w.size),
               "xy_shifts": int(len(shifts))}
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
    """The distinct rows of the integer ``keys`` (sorted) and ``weight`` times their counts.

    Each row is packed into one int64 by mixed radix over the columns' ranges (a 1-D sort,
    about 10x faster than ``np.unique(axis=0)``); rows too wide to pack use the row sort.
    """
    keys = np.asarray(keys, np.int64)
    lo = keys.min(axis=0, initial=0)
    span = keys.max(axis=0, initial=0) - lo + 1
    if len(keys) == 0 or np.sum(np.log2(span.astype(float))) >= 62:
        uniq, counts = np.unique(keys, axis=0, return_counts=True)
        return uniq, counts * weight
    radix = np.concatenate([np.cumprod(span[::-1])[::-1][1:], [1]])
    packed, counts = np.unique((keys - lo) @ radix, return_counts=True)
    uniq = (packed[:, None] // radix[None]) % span[None] + lo[None]
    return uniq, counts * weight


def heading_stencil_kernel(
    system: System, grid: Grid, samples: int = 1000, seed: int = 0, path: str = "landing",
    traversable: np.ndarray | None = None, substeps: int = 8, start: str = "cell",
) -> HeadingStencilKernel:
    """Monte Carlo stencils per (action, yaw bin) of a system invariant under (x, y) shifts.

    Valid for dynamics whose (x, y) displacement, yaw change and swept motion do not depend on
    the (x, y) position (the unicycle, :class:`reach_ros.core.systems.Unicycle`); then it is
    the per-pair Monte Carlo kernel (:func:`reach_ros.core.kernels.sampled.monte_carlo_kernel`) with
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
    untraversable ones whose arc crosses an untraversable (x, y) cell (or leaves the grid).

    A draw's crossed cells (other than its start and landing cells) are a set of offsets in the
    window of half-width ``reach`` around its start; each set is kept as a row of packed bits
    over that window, so that draws are grouped by a 1-D sort of 64-bit row hashes.
    """
    nx, ny, n_yaw = grid.counts
    n, n_xy = grid.n_cells, nx * ny
    res = np.asarray(grid.resolution[:2])
    planar = Grid((0.0, 0.0), grid.resolution[:2], (nx, ny))
    # every crossed cell lies in the floor-box of its chord's end points
    reach = int(max(max(np.abs(land[:, :2]).max(initial=0),
                        np.abs(np.floor(states[..., :2] / res)).max(initial=0))
                    for _, _, land, states in motions))
    side = 2 * reach + 1
    centre = reach * side + reach
    acts, bins_, lands, packed = [], [], [], []
    for a, b, landing, states in motions:
        offs, ok = path_offsets(planar, np.zeros((len(b), 2), np.int64), states[..., :2])
        keys = (offs[..., 1] + reach) * side + offs[..., 0] + reach
        land_key = (landing[:, 1] + reach) * side + landing[:, 0] + reach
        row, col = np.nonzero(ok & (keys != centre) & (keys != land_key[:, None]))
        occupied = np.zeros((len(b), side * side), bool)
        occupied[row, keys[row, col]] = True
        acts.append(np.full(len(b), a))
        bins_.append(b)
        lands.append(landing)
        packed.append(np.packbits(occupied, axis=1))
    act, b, land = np.concatenate(acts), np.concatenate(bins_), np.concatenate(lands)
    packed = np.concatenate(packed)
    words = -(-packed.shape[1] // 8)
    packed = np.pad(packed, ((0, 0), (0, 8 * words - packed.shape[1])))
    sets, set_id = unique_rows(np.ascontiguousarray(packed).view(np.uint64))
    # occupancy[s, j]: set s holds window cell j = (dy + reach) * side + dx + reach
    occupancy = np.unpackbits(np.ascontiguousarray(sets).view(np.uint8), axis=1)[:, : side * side]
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
    used = np.flatnonzero(occupancy.any(axis=0))
    shift = (used // side - reach) * pw + used % side - reach
    hits = sp.csr_matrix(~ptrav[pflat[None, :] + shift[:, None]], dtype=float)
    incidence = sp.csr_matrix(occupancy[:, used], dtype=float)
    blocked = sp.csr_matrix(incidence @ hits)
    blocked.data[:] = 1.0
    # groups of draws (action, bin, landing, set) with their probabilities
    combo = np.concatenate([act[:, None], b[:, None], land, set_id[:, None]], axis=1)
    groups, gw = _group(combo, share)
    gsets = groups[:, 5]
    has_block = np.asarray(blocked.sum(axis=1)).reshape(-1) > 0
    keep = has_block[gsets]
    groups, gw, gsets = groups[keep], gw[keep], gsets[keep]
    # action by action (the groups are sorted by action): the (group, candidate) product of
    # one action is ~1/m of the whole, which bounds the build's peak memory; rows of different
    # actions never meet, so every sum is the one of a single product
    starts = np.searchsorted(groups[:, 0], np.arange(n_actions + 1))
    gx, gy, g_bin, g_dyaw = (np.ascontiguousarray(groups[:, k]) for k in (2, 3, 1, 4))
    parts = []
    for a in range(n_actions):
        lo, hi = starts[a], starts[a + 1]
        mass = sp.csr_matrix((gw[lo:hi], (np.arange(hi - lo), gsets[lo:hi])),
                             shape=(hi - lo, len(sets)))
        mass = sp.coo_matrix(mass @ blocked)  # (groups of action a, candidates)
        g, i = mass.row + lo, mass.col
        lands_on = ptrav[pflat[i] + gy[g] * pw + gx[g]]
        g, i, data = g[lands_on], i[lands_on], mass.data[lands_on]
        b_g, cell = g_bin[g], cand[i]
        src = b_g * n_xy + cell
        dst = np.mod(b_g + g_dyaw[g], n_yaw) * n_xy + cell + gy[g] * nx + gx[g]
        parts.append(sp.csr_matrix((data, (src, dst)), shape=(n, n)))
    correction = sp.vstack(parts, format="csr")
    correction.sum_duplicates()
    return correction, reach
