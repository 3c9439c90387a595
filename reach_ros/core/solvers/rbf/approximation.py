"""A fitted RBF approximation: values, Q-functions and look-ahead anywhere; tables on grids.

docs/rbf.md, "Forms": the value form reads the policy off a one-step look-ahead of the
fitted V (common noise draws for every cell, action and stage); the Q-form reads it off the
fitted Q. Both go through the one policy rule of :mod:`reach_ros.core.solvers.policy`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ...grid import Grid
from ...problems import Problem
from ...regions import Box, Nothing, Region
from ...systems import System
from ...tables import ValueTable
from ..policy import extract_policies
from .basis import CHUNK_ENTRIES, GaussianRBF

__all__ = ["FORMS", "RBFApproximation", "problem_regions"]

FORMS = ("value", "q")
# region codes of successor states
_ONES, _CONT, _FINAL = 1, 2, 4


def problem_regions(
    problem: Problem, safe: Region, target: Region, box: Box
) -> tuple[Region, Region, Region]:
    """Continuous ``(final, ones, cont)`` regions of a problem, all inside the state box.

    The same split as :meth:`reach_ros.core.problems.Problem.sets` on the grid; leaving the
    box counts as leaving A and never reaching T, as leaving the grid does for the kernels.

    Parameters
    ----------
    problem : Problem
        The problem.
    safe, target : Region
        A and T.
    box : Box
        The state box.

    Returns
    -------
    tuple of Region
        ``(final, ones, cont)``.
    """
    if problem.kind == "invariance":
        inside = safe & box
        return inside, Nothing(), inside
    hit = target & box
    if problem.kind == "reach":
        return hit, hit, box - target
    return hit, hit, (safe - target) & box




@dataclass
class RBFApproximation:
    """A solved RBF approximation: per-stage coefficients, evaluable at any points.

    ``coeffs[k]`` is ``(n_features, m)`` for the Q-form (one column per action) and
    ``(n_features, 1)`` for the value form, k = 0..N-1; V_N is the indicator of ``final``
    (the sets of :func:`problem_regions` for ``safe``, ``target`` and the state ``box``).
    """

    problem: Problem
    form: str
    basis: GaussianRBF
    system: System
    safe: Region
    target: Region
    box: Box
    coeffs: list[np.ndarray]
    noise_samples: int
    seed: int
    info: dict = field(default_factory=dict)
    #: swept-path semantics: ``motion(x, u, w)`` is 1 where the motion from x under (u, w)
    #: stays clear of the unsafe set and 0 where it fails (None: landing semantics)
    motion: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None

    def clear(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray | float:
        """1/0 per transition under swept semantics, else the scalar 1."""
        return 1.0 if self.motion is None else self.motion(x, u, w).astype(float)

    @property
    def horizon(self) -> int:
        return len(self.coeffs)

    def _opt(self, q: np.ndarray) -> np.ndarray:
        return q.max(axis=1) if self.problem.maximise else q.min(axis=1)

    def raw(self, points: np.ndarray, k: int) -> np.ndarray:
        """The fitted function of stage k at points: Q ``(n, m)`` or V ``(n, 1)``, unclipped."""
        return self.basis.evaluate(points, self.coeffs[k])

    def value(self, points: np.ndarray, k: int) -> np.ndarray:
        """V_k at points: 1 on ``ones``, 0 outside ``ones | cont``, else the clipped fit.

        For the Q-form the fit is the best Q over actions; V_N is the final indicator (the
        sets are those of :func:`problem_regions`).
        """
        x = np.asarray(points, float).reshape(-1, self.basis.ndim)
        return self._values(x, k, self._codes(x))

    def _values(self, x: np.ndarray, k: int, codes: np.ndarray) -> np.ndarray:
        if k >= self.horizon:
            return ((codes & _FINAL) > 0).astype(float)
        out = ((codes & _ONES) > 0).astype(float)
        inside = np.flatnonzero(((codes & _CONT) > 0) & (out == 0))
        if len(inside):
            out[inside] = np.clip(self._opt(self.raw(x[inside], k)), 0.0, 1.0)
        return out

    def _codes(self, points: np.ndarray) -> np.ndarray:
        """Bit codes of the final / ones / cont sets, evaluating each region once."""
        inbox = self.box.contains(points)
        if self.problem.kind == "invariance":
            safe = inbox & self.safe.contains(points)
            return (safe * (_CONT | _FINAL)).astype(np.int8)
        hit = inbox & self.target.contains(points)
        cont = inbox & ~hit
        if self.problem.kind == "reach_avoid":
            cont &= self.safe.contains(points)
        return (hit * (_ONES | _FINAL) + cont * _CONT).astype(np.int8)

    def _successor_values(self, nxt: np.ndarray, k: int, codes: np.ndarray | None = None
                          ) -> np.ndarray:
        """V_{k+1} at successor points; ``codes`` are their precomputed region codes."""
        return self._values(nxt, k + 1, self._codes(nxt) if codes is None else codes)

    def lookahead(self, points: np.ndarray, rng: np.random.Generator
                  ) -> Callable[[int], np.ndarray]:
        """Monte Carlo Q-functions at ``points`` from the fitted V, as ``k -> (n, m)``.

        ``Q_k(x, a) = 1/L sum_l V_{k+1}(f(x, a, w_l))`` with ``L = noise_samples`` draws that
        are common to every point, action and stage (common random numbers: the comparison
        between actions is not blurred by independent noise). The successors and their region
        membership are computed once when they fit in memory (``CHUNK_ENTRIES`` points),
        else per call in chunks. ``k = -1`` gives the look-ahead of V_0.
        """
        x = np.asarray(points, float).reshape(-1, self.basis.ndim)
        system = self.system
        m, L = system.n_actions, self.noise_samples
        w = system.sample_noise(rng, L)
        u = np.repeat(system.actions, L, axis=0)
        w_all = np.tile(w, (m, 1))
        n = len(x)
        if n * m * L <= CHUNK_ENTRIES:
            xs, us, ws = np.repeat(x, m * L, axis=0), np.tile(u, (n, 1)), np.tile(w_all, (n, 1))
            nxt = system.next_state(xs, us, ws)
            codes = self._codes(nxt)
            clear = self.clear(xs, us, ws)

            def cached(k: int) -> np.ndarray:
                vals = self._successor_values(nxt, k, codes) * clear
                return vals.reshape(n, m, L).mean(axis=2)

            return cached
        step = max(1, CHUNK_ENTRIES // (m * L))

        def chunked(k: int) -> np.ndarray:
            out = np.empty((n, m))
            for s in range(0, n, step):
                xs = x[s : s + step]
                xr, ur = np.repeat(xs, m * L, axis=0), np.tile(u, (len(xs), 1))
                wr = np.tile(w_all, (len(xs), 1))
                nxt = system.next_state(xr, ur, wr)
                vals = self._successor_values(nxt, k) * self.clear(xr, ur, wr)
                out[s : s + step] = vals.reshape(len(xs), m, L).mean(axis=2)
            return out

        return chunked

    def _lattice_lookahead(self, grid: Grid, cells: np.ndarray, rng: np.random.Generator
                           ) -> Callable[[int], np.ndarray]:
        """:meth:`lookahead` at the cell centres of ``grid`` for translation-invariant dynamics.

        Every cell moves by the same displacement d(a, w_l), so V_{k+1} at all the shifted
        centres is a separable lattice evaluation per (action, draw), batched over the draws
        (:meth:`GaussianRBF.evaluate_shifted_lattice`), instead of one feature row per
        successor. The region membership of the shifted centres is computed once.
        """
        system = self.system
        m, L = system.n_actions, self.noise_samples
        w = system.sample_noise(rng, L)
        x0 = np.asarray(grid.origin, float)[None, :]
        disp = system.next_state(np.repeat(x0, m * L, axis=0), np.repeat(system.actions, L, axis=0),
                                 np.tile(w, (m, 1))) - x0
        centres = grid.centres()[cells]
        codes = np.stack([self._codes(centres + d) for d in disp])  # (m * L, cells)
        if self.motion is not None:
            u_all = np.repeat(system.actions, L, axis=0)
            w_rep = np.tile(w, (m, 1))
            clear = np.stack([self.clear(centres, np.repeat(u_all[j : j + 1], len(cells), 0),
                                          np.repeat(w_rep[j : j + 1], len(cells), 0))
                              for j in range(m * L)])
        else:
            clear = 1.0
        axes = [grid.axis_centres(a) for a in range(grid.ndim)]
        step = max(1, CHUNK_ENTRIES // (grid.n_cells * max(self.basis.counts)))

        def q_of(k: int) -> np.ndarray:
            if k + 1 >= self.horizon:
                v = ((codes & _FINAL) > 0).astype(float)
            else:
                v = ((codes & _ONES) > 0).astype(float)
                inside = ((codes & _CONT) > 0) & (v == 0)
                for s in range(0, len(disp), step):
                    raw = self.basis.evaluate_shifted_lattice(axes, disp[s : s + step],
                                                              self.coeffs[k + 1])
                    # (J, n_0, ..., n_{d-1}, K), state-axis order -> grid array order, flat
                    raw = raw.transpose((0, *range(grid.ndim, 0, -1), grid.ndim + 1))
                    best = self._opt(raw.reshape(-1, raw.shape[-1]))
                    best = best.reshape(len(raw), grid.n_cells)[:, cells]
                    v[s : s + step] = np.where(inside[s : s + step], np.clip(best, 0.0, 1.0),
                                               v[s : s + step])
            return (v * clear).reshape(m, L, len(cells)).mean(axis=1).T

        return q_of

    def table(
        self,
        grid: Grid,
        safe_mask: np.ndarray,
        target_mask: np.ndarray,
        actions: np.ndarray,
        metadata: dict,
        tie_tol: float = 1e-12,
    ) -> ValueTable:
        """Values and policies on the cell centres of ``grid`` as a :class:`ValueTable`.

        Cells follow the grid masks (V = 1 on target cells, 0 outside the continue cells);
        the policy is :func:`reach_ros.core.solvers.policy.extract_policies` of every stage's Q (the
        DP's rule, tie-breaks included). Q is the fitted Q-function (Q-form; for k = 0
        the tie-break uses Q_0 itself) or the look-ahead of the fitted V (value form, see
        :meth:`lookahead`).
        """
        n_steps = self.horizon
        centres = grid.centres()
        shape = grid.shape
        m = self.system.n_actions
        final, ones, cont = self.problem.sets(safe_mask, target_mask)
        flat_ones, flat_cont = ones.reshape(-1), cont.reshape(-1)
        values = np.empty((n_steps + 1, *shape))
        values[n_steps] = final
        cells = np.flatnonzero(flat_cont)
        rng = np.random.default_rng([self.seed, 1])
        q_of: Callable[[int], np.ndarray] | None = None
        if self.form == "value" and len(cells) and n_steps:
            if self.system.translation_invariant and grid.ndim == self.basis.ndim:
                q_of = self._lattice_lookahead(grid, cells, rng)
            else:
                q_of = self.lookahead(centres[cells], rng)

        def q_full(k: int) -> np.ndarray:
            q = np.zeros((grid.n_cells, m))
            if len(cells):
                q[cells] = self.raw(centres[cells], k) if q_of is None else q_of(k)
            return q.T.reshape((m, *shape))

        qs = [q_full(k) for k in range(n_steps)]
        for k in range(n_steps):
            v = flat_ones.astype(float)
            if len(cells):
                if self.form == "q":
                    best = self._opt(qs[k].reshape(m, -1)[:, cells].T)
                else:
                    best = self.raw(centres[cells], k)[:, 0]
                v[cells] = np.clip(best, 0.0, 1.0)
            values[k] = v.reshape(shape)
        # the tie-break of mu_0 is the look-ahead of V_0 (value form) or Q_0 itself (Q-form)
        q_before = None if not n_steps else (q_full(-1) if q_of is not None else qs[0])
        policy = extract_policies(qs, q_before, cont, self.problem.maximise, tie_tol)
        return ValueTable(values, policy, actions, safe_mask, target_mask, metadata)

