"""Q_h(x, u) of every table action at one cell: the table kernel's one-step expectation.

For an (x, y, yaw) table solved with the heading stencil kernel
(:class:`reach_ros.core.kernels.heading.HeadingStencilKernel`), the DP's Q at horizon h is
``Q_h[a] = E_a[V_{h-1}]`` with ``E_a v = 1_trav (S_a (1_trav v) - C_a (1_trav v))`` (the
landing stencil of action a in the cell's yaw bin, less the swept correction's row; no trav
factors under landing semantics). :class:`OneStep` evaluates exactly that at one cell: a few
hundred stencil entries per action, never work proportional to the grid, so a command can be
judged in microseconds. ``max_a Q_h(c, a) = V_h(c)`` on the continue set, as the DP computed
it (pinned against the kernel's whole-grid expectation in the tests).
"""

from __future__ import annotations

import numpy as np

from ..core.kernels.heading import HeadingStencilKernel

__all__ = ["JUMP_SLACK", "OneStep"]


#: cells (in x, y and yaw bins) by which a landing may miss the stencil's sampled support and
#: still be the model's step (:meth:`OneStep.reachable`)
JUMP_SLACK = 1

class OneStep:
    """The one-step distribution of every action from one (x, y, yaw) cell of a table's grid."""

    def __init__(self, kernel: HeadingStencilKernel):
        if not isinstance(kernel, HeadingStencilKernel):
            raise ValueError("the shield needs the heading stencil kernel of an (x, y, yaw) "
                             f"table, got {type(kernel).__name__}")
        grid = kernel.grid
        self.grid = grid
        self.n_actions = kernel.n_actions
        self.n_yaw, self.ny, self.nx = grid.shape
        self._n = grid.n_cells
        trav = kernel.traversable
        self._trav = None if trav is None else np.asarray(trav, bool).reshape(-1)
        # per (action, yaw bin) plane: landing bin, dy, dx and weight of each stencil entry
        planes: list[list[tuple[np.ndarray, ...]]] = []
        for a in range(self.n_actions):
            bins, off, w = kernel.bins[a], kernel.offsets[a], kernel.weights[a]
            per_bin = []
            for b in range(self.n_yaw):
                sel = bins == b
                per_bin.append((np.mod(b + off[sel, 2], self.n_yaw), off[sel, 1].copy(),
                                off[sel, 0].copy(), w[sel].copy()))
            planes.append(per_bin)
        self._planes = planes
        # per yaw bin, every action's entries at once (action, landing bin, dy, dx, weight)
        self._bins = []
        for b in range(self.n_yaw):
            parts = [planes[a][b] for a in range(self.n_actions)]
            act = np.concatenate([np.full(len(p[3]), a) for a, p in enumerate(parts)])
            self._bins.append((act,) + tuple(np.concatenate([p[k] for p in parts])
                                             for k in range(4)))
        corr = kernel.correction.tocsr()  # rows a * n + cell: the swept correction
        self._corr = (corr.indptr, corr.indices, corr.data)

    def cell_of(self, cell: int) -> tuple[int, int, int]:
        """``(yaw bin, row, column)`` of a flat cell index."""
        b, rest = divmod(int(cell), self.ny * self.nx)
        i, j = divmod(rest, self.nx)
        return b, i, j

    def landing(self, cell: int, action: int) -> tuple[np.ndarray, np.ndarray]:
        """Flat landing cells and weights of ``action`` from ``cell`` (landings off the grid
        dropped: they leave A and count 0)."""
        b, i, j = self.cell_of(cell)
        lb, dy, dx, w = self._planes[action][b]
        ii, jj = i + dy, j + dx
        on = (ii >= 0) & (ii < self.ny) & (jj >= 0) & (jj < self.nx)
        return (lb[on] * self.ny + ii[on]) * self.nx + jj[on], w[on]

    def q(self, values_next: np.ndarray, cell: int) -> np.ndarray:
        """``Q[a] = E_a[V_{h-1}](cell)`` for every action, ``values_next`` being V_{h-1} over
        the grid (any shape with ``grid.n_cells`` entries)."""
        v = np.asarray(values_next, float).reshape(-1)
        m = self.n_actions
        plane = self.ny * self.nx
        if self._trav is not None and not self._trav[int(cell) % plane]:
            return np.zeros(m)
        b, i, j = self.cell_of(cell)
        act, lb, dy, dx, w = self._bins[b]
        ii, jj = i + dy, j + dx
        on = (ii >= 0) & (ii < self.ny) & (jj >= 0) & (jj < self.nx)
        flat = (lb[on] * self.ny + ii[on]) * self.nx + jj[on]
        src = v[flat]
        if self._trav is not None:
            src = src * self._trav[flat % plane]
        out = np.bincount(act[on], weights=w[on] * src, minlength=m)
        indptr, indices, data = self._corr
        rows = np.arange(m) * self._n + int(cell)
        lo, hi = indptr[rows], indptr[rows + 1]
        for a in np.flatnonzero(hi > lo):
            cols = indices[lo[a]:hi[a]]
            out[a] -= float(data[lo[a]:hi[a]] @ (v[cols] * self._trav[cols % plane]))
        out[out < 1e-14] = 0.0
        return out

    def distribution(self, cell: int, action: int) -> tuple[np.ndarray, np.ndarray]:
        """The model's next-cell distribution of ``action`` from ``cell``: distinct flat
        cells and their probabilities (net of the swept correction; the missing mass is the
        motions that fail: off the grid, into or across an untraversable cell), so that
        ``Q[a] = p @ V_{h-1}[cells]``. For checks and simulation of the grid chain."""
        planar = int(cell) % (self.ny * self.nx)
        if self._trav is not None and not self._trav[planar]:
            return np.zeros(0, np.int64), np.zeros(0)
        flat, w = self.landing(cell, action)
        indptr, indices, data = self._corr
        r = action * self._n + int(cell)
        cells = np.concatenate([flat, indices[indptr[r]:indptr[r + 1]]])
        mass = np.concatenate([w, -data[indptr[r]:indptr[r + 1]]])
        if self._trav is not None:
            mass = mass * self._trav[cells % (self.ny * self.nx)]
        uniq, inv = np.unique(cells, return_inverse=True)
        p = np.bincount(inv, weights=mass, minlength=len(uniq))
        keep = p > 1e-14
        return uniq[keep], p[keep]

    def reachable(self, cell: int, action: int, landed: int, slack: int = JUMP_SLACK) -> bool:
        """Whether ``landed`` lies within ``slack`` cells (in x, in y and in yaw bins, yaw
        wrapping) of a cell the model gives a positive probability after ``action`` from
        ``cell``; a pose that lands farther jumped (the step was not the model's: a
        relocalisation, a push).

        The slack is there because the stencil is a Monte Carlo sample of the landing law
        (``kernel.samples`` draws per action and yaw bin): at a long decision period (3 s,
        motions of up to 1.5 m with heading noise of 0.3 rad and more) its support misses
        cells the continuous robot does reach, and counting those as jumps restarted the
        budget mid-episode (docs/benchmarks.md, "Shield")."""
        flat, w = self.landing(cell, action)
        flat = flat[w > 0]
        if flat.size == 0:
            return False
        plane = self.ny * self.nx
        lb, rest = np.divmod(flat, plane)
        li, lj = np.divmod(rest, self.nx)
        b, i, j = self.cell_of(landed)
        dyaw = np.abs(np.mod(lb - b + self.n_yaw // 2, self.n_yaw) - self.n_yaw // 2)
        near = (np.abs(li - i) <= slack) & (np.abs(lj - j) <= slack) & (dyaw <= slack)
        return bool(near.any())
