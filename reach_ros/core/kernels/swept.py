"""Swept-path kernels of translation-invariant dynamics on a map (docs/design.md, "Path semantics").

Under ``swept`` semantics a transition's mass reaches its landing cell only if the motion
passes through traversable cells alone. For translation-invariant dynamics the kernel is
:class:`SweptStencilKernel`: the landing stencil applied to ``1_trav * v`` minus a sparse
correction that holds, for the cells near untraversable ones, the mass of the motions that
would cross them (:class:`MotionStencil` groups the motions of each action by landing offset
and by the set of cells they cross; each set's clearance is a shifted AND of the traversable
mask).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .base import ROUNDOFF_FLOOR, Kernel, check_entries, unique_rows
from .stencil import StencilKernel

__all__ = ["MotionStencil", "SweptStencilKernel", "swept_matrix"]


@dataclass(frozen=True)
class MotionStencil:
    """The swept motions from a cell centre, independent of the map (translation invariant).

    ``sets[s]`` is an ``(k_s, d)`` array of cell offsets (state-axis order) that motions of
    set ``s`` cross strictly between their start cell and their landing cell; per action,
    ``groups[a] = (landing offsets (g, d), set ids (g,), weights (g,))``: the probability of a
    motion that lands at that offset after crossing that set.
    """

    sets: tuple[np.ndarray, ...]
    groups: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]

    @property
    def reach(self) -> int:
        """The largest |offset| on any axis of any crossed or landing cell."""
        parts = [np.abs(s).max() for s in self.sets if len(s)]
        parts += [np.abs(land).max() for land, _, _ in self.groups if len(land)]
        return int(max(parts, default=0))

    @classmethod
    def from_paths(
        cls,
        landing: np.ndarray,
        offsets: np.ndarray,
        valid: np.ndarray,
        weights: list[tuple[np.ndarray, np.ndarray]],
    ) -> MotionStencil:
        """Group motions by (landing offset, crossed set).

        ``landing`` (R, d), ``offsets`` (R, K, d) and ``valid`` (R, K) describe R motions
        (:func:`reach_ros.core.motion.path_offsets` from the start cell); ``weights[a] =
        (rows, w)`` gives action a's motions and their probabilities.
        """
        d = landing.shape[1]
        reach = int(max(np.abs(landing).max(initial=0), np.abs(offsets[valid]).max(initial=0)))
        base = 2 * reach + 1
        scale = base ** np.arange(d)

        def encode(off: np.ndarray) -> np.ndarray:
            return (off + reach) @ scale

        land_key = encode(landing)
        keys = encode(offsets)
        between = valid & (keys != encode(np.zeros(d, np.int64))) & (keys != land_key[:, None])
        rows = np.sort(np.where(between, keys, -1), axis=1)
        uniq, set_id = unique_rows(rows)
        sets = []
        for row in uniq:
            k = row[row >= 0]
            sets.append(np.stack([(k // base**a) % base - reach for a in range(d)], axis=1)
                        if len(k) else np.zeros((0, d), np.int64))
        groups = []
        for idx, w in weights:
            combo = land_key[idx] * len(uniq) + set_id[idx]
            u, inv = np.unique(combo, return_inverse=True)
            wsum = np.bincount(inv.reshape(-1), weights=w, minlength=len(u))
            keep = wsum > 0
            u, wsum = u[keep], wsum[keep]
            lk = u // len(uniq)
            land = np.stack([(lk // base**a) % base - reach for a in range(d)], axis=1)
            groups.append((land.astype(np.int64), (u % len(uniq)).astype(np.int64), wsum))
        return cls(tuple(sets), tuple(groups))


def swept_matrix(landing: sp.csr_matrix, correction: sp.csr_matrix, mask: sp.dia_matrix
                 ) -> sp.csr_matrix:
    """One action's swept kernel as a matrix: ``1_trav (S_a - C_a) 1_trav``, the round-off of
    the difference flushed to exact zeros (docs/design.md, "Path semantics").

    Parameters
    ----------
    landing : scipy.sparse.csr_matrix
        The landing stencil S_a over all cells.
    correction : scipy.sparse.csr_matrix
        The swept correction C_a (the mass of motions that cross an untraversable cell).
    mask : scipy.sparse.dia_matrix
        ``diag(1_trav)`` over all cells.

    Returns
    -------
    scipy.sparse.csr_matrix
        The kernel matrix of the action.
    """
    mat = sp.csr_matrix(mask @ (landing - correction) @ mask)
    mat.data[mat.data < ROUNDOFF_FLOOR] = 0.0
    mat.eliminate_zeros()
    return mat


class SweptStencilKernel(Kernel):
    """Swept-path kernel of translation-invariant dynamics on a map (module docstring).

    ``Q[a] = 1_trav * (S_a(1_trav v) - C_a (1_trav v))`` with ``S_a`` the landing stencil and
    ``C_a`` the mass of the motions from traversable cells that cross an untraversable cell
    (or leave the grid) on the way; ``C`` has rows only near untraversable cells.
    """

    path = "swept"

    def __init__(self, landing: StencilKernel, motion: MotionStencil, traversable: np.ndarray):
        self.grid = landing.grid
        self.landing = landing
        self.motion = motion
        self.traversable = np.asarray(traversable, bool).reshape(self.grid.shape)
        self.n_actions = landing.n_actions
        self.method = landing.method
        self.info = dict(landing.info)
        self._stacked = None
        self._matrices = None
        self._trav_flat = self.traversable.reshape(-1).astype(float)
        # C's rows that hold mass (a few near untraversable cells) and C on those rows only:
        # a CSR matrix of all m x n rows would hold an index per row (4 to 8 B per cell and
        # action, more than the rest of the kernel on a large site)
        self._corr_rows, self._corr = self._build_correction()

    def with_traversable(self, traversable: np.ndarray) -> SweptStencilKernel:
        """The same motions on another map (self where the mask is unchanged)."""
        mask = np.asarray(traversable, bool).reshape(self.grid.shape)
        if np.array_equal(mask, self.traversable):
            return self
        return SweptStencilKernel(self.landing, self.motion, mask)

    @property
    def correction(self) -> sp.csr_matrix:
        """C as an (m n) x n CSR matrix (row ``a n + c``: action a from cell c)."""
        n = self.grid.n_cells
        coo = self._corr.tocoo()
        return sp.csr_matrix((coo.data, (self._corr_rows[coo.row], coo.col)),
                             shape=(self.n_actions * n, n))

    def _build_correction(self) -> tuple[np.ndarray, sp.csr_matrix]:
        grid, motion = self.grid, self.motion
        n, d = grid.n_cells, grid.ndim
        counts = np.asarray(grid.counts)
        r = max(motion.reach, 1)
        # traversable mask padded by r untraversable cells on every side (off the grid)
        padded = np.pad(self.traversable, r, constant_values=False)
        pcounts = counts + 2 * r
        pstrides = np.concatenate([[1], np.cumprod(pcounts[:-1])]).astype(np.int64)
        # candidate start cells: traversable and within r cells of an untraversable one
        from scipy.ndimage import maximum_filter

        near = maximum_filter((~padded).astype(np.uint8), size=2 * r + 1, mode="constant",
                              cval=1)[(slice(r, -r),) * d].astype(bool)
        cand = np.flatnonzero((near & self.traversable).reshape(-1))
        shape = self.grid.shape
        if cand.size == 0:
            return np.zeros(0, np.int64), sp.csr_matrix((0, n))
        axes = np.stack(np.unravel_index(cand, shape)[::-1], axis=1)  # state-axis order
        pflat = (axes + r) @ pstrides
        trav_flat = padded.reshape(-1)
        # blocked[s, i]: a motion of crossed set s from candidate i meets an untraversable cell;
        # one gather per distinct crossed offset, then a sparse (sets x offsets) product
        sizes = [len(c) for c in motion.sets]
        flat_off = (np.concatenate([c for c in motion.sets if len(c)]) @ pstrides
                    if sum(sizes) else np.zeros(0, np.int64))
        uniq_off, which = np.unique(flat_off, return_inverse=True)
        hits = (~trav_flat[pflat[None, :] + uniq_off[:, None]]).astype(np.float32)
        incidence = sp.csr_matrix(
            (np.ones(len(flat_off), np.float32),
             (np.repeat(np.arange(len(sizes)), sizes), which.reshape(-1))),
            shape=(len(sizes), len(uniq_off)))
        blocked = np.asarray(incidence @ hits) > 0
        # per (action, landing offset): the blocked mass from each candidate, a matrix product
        # of the group weights (pairs x sets) with the blocked indicator (sets x candidates)
        pair_rows, pair_cols, pair_w, pair_land, pair_action = [], [], [], [], []
        for a, (land, sid, w) in enumerate(motion.groups):
            uland, inv = np.unique(land, axis=0, return_inverse=True)
            pair_rows.append(len(pair_land) + inv.reshape(-1))
            pair_cols.append(sid)
            pair_w.append(w)
            pair_land += list(uland)
            pair_action += [a] * len(uland)
        weights = sp.csr_matrix((np.concatenate(pair_w), (np.concatenate(pair_rows),
                                                          np.concatenate(pair_cols))),
                                shape=(len(pair_land), len(motion.sets)))
        p_land = np.asarray(pair_land, np.int64).reshape(-1, d)
        p_action = np.asarray(pair_action, np.int64)
        land_pflat = p_land @ pstrides  # the padding is as wide as the landing reach
        land_flat = p_land @ grid.strides()
        rows, cols, data = [], [], []
        step = max(1, (1 << 24) // max(len(p_land), 1))
        for first in range(0, len(cand), step):
            sl = slice(first, first + step)
            mass = np.asarray(weights @ blocked[:, sl].astype(float))  # (pairs, candidates)
            mass *= trav_flat[pflat[None, sl] + land_pflat[:, None]]  # lands on the map
            pi, ci = np.nonzero(mass)
            src = cand[ci + first]
            rows.append(p_action[pi] * n + src)
            cols.append(src + land_flat[pi])
            data.append(mass[pi, ci])
        if not rows:
            return np.zeros(0, np.int64), sp.csr_matrix((0, n))
        used, row = np.unique(np.concatenate(rows), return_inverse=True)
        return used, sp.csr_matrix((np.concatenate(data), (row.reshape(-1),
                                                           np.concatenate(cols))),
                                   shape=(len(used), n))

    def validate(self) -> None:
        """The landing stencil's check; the correction only removes landing mass."""
        self.landing.validate()
        check_entries(self._corr.data, "the swept correction")

    def expectation(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values, float).reshape(-1) * self._trav_flat
        q = self.landing.expectation(v.reshape(self.grid.shape))
        if self._corr.nnz:
            q.reshape(-1)[self._corr_rows] -= self._corr @ v
        q *= self._trav_flat.reshape(self.grid.shape)
        q[q < ROUNDOFF_FLOOR] = 0.0  # cancellation round-off, as the FFT path flushes it
        return q

    def matrices(self) -> list[sp.csr_matrix]:
        if self._matrices is not None:
            return self._matrices
        n = self.grid.n_cells
        mask = sp.diags(self._trav_flat)
        correction = self.correction
        self._matrices = [swept_matrix(full, correction[a * n : (a + 1) * n], mask)
                          for a, full in enumerate(self.landing.matrices())]
        return self._matrices

    def to_dict(self) -> dict:
        return {**self.landing.to_dict(), "path": "swept",
                "motion_sets": len(self.motion.sets),
                "correction_nonzeros": int(self._corr.nnz)}
