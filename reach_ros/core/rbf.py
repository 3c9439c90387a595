"""Gaussian radial-basis-function LP approximation (paper section 4.2, with sampled constraints).

Schmid & Lygeros, "Probabilistic Reachability and Invariance Computation of Stochastic Systems
using Linear Programming", approximate the value functions of the LP of section 3 by basis
functions, V_k(x) = sum_i alpha_i phi_i(x) with Gaussian RBFs phi_i(x) = exp(-eps^2 |x - c_i|^2),
and replace the constraint "for all x in A, u in U" by constraints at sampled states, sampled
inputs per state and sampled noise per state-input pair (the scenario approach), stage by stage
from k = N-1 to 0. Their example uses 15 x 15 centres, eps = 15/50, 800 states, 30 inputs and
15 noise samples. This module implements it with the following choices (all sizes and the seed
are parameters).

Basis. Centres on a per-axis lattice over the state box (the evaluation grid's bounding box):
``counts[d]`` centres per axis at the midpoints of equal slices of the box, ``epsilon`` (one
value or one per axis) in 1/(state unit). The Gaussian factorises over axes, so the features
of n points cost n * sum(counts) exponentials, and evaluation contracts one axis at a time in
chunks, never holding more than ~4M feature entries.

Sampling. ``states`` states are drawn uniformly (by rejection from the box) in the continue set:
A \\ T for reach-avoid, A for invariance, box \\ T for reach. They are drawn once and reused
at every stage, so every stage's LP has the same matrix and HiGHS warm-starts each stage from
the previous stage's optimal basis (only the right-hand sides change; fresh states per stage
gave the same accuracy on the paper room at several times the cost). The inputs must index the
system's discrete action list (the policy is an action index), so per state ``min(inputs, m)``
*distinct* actions are drawn uniformly without replacement (:func:`sample_inputs`): with the
paper's 30 inputs and 18 headings that is every action at every state. Drawing with
replacement would repeat constraints with the same left-hand side, whose largest noisy
right-hand side biases the fit upwards. For every state-input pair ``noise_samples`` fresh
noise draws are made at every stage (``common_noise=True``: the same draws for an input slot at
every state), and the right-hand side is the sample mean of V_{k+1} at the successors:

    r(x, u) = 1/L sum_l V_{k+1}(f(x, u, w_l)),
    V_{k+1}(x') = 1 on the `ones` set (the target), 0 outside `ones | cont` (and off the box),
                  clip(approximation, 0, 1) on the continue set;  V_N = 1 on the final set.

Clipping the approximation to [0, 1] (a probability is in [0, 1]) happens only there, inside
the recursion, and in the returned table.

Forms (``form``):

* ``"value"``: V_k(x) = sum_i alpha_i phi_i(x). The scenario rows V_k(x_s) >= r(x_s, u_j) of
  one state share their left-hand side, so they are one row with the largest right-hand side
  (smallest for the min-problems): the same LP with fewer rows. The policy is not part of the
  fit: it is read off by one-step look-ahead at each evaluation cell, with ``noise_samples``
  draws common to all cells, actions and stages (:meth:`RBFApproximation.lookahead`; for
  translation-invariant dynamics one separable lattice evaluation per action and draw).
* ``"q"``: Q_k(x, u) = sum_i beta_{i,u} phi_i(x) over state-action features phi_i(x) 1[u = a]
  (one coefficient vector per discrete action); V_k(x) = max_u Q_k(x, u) (min for the
  min-problems) and the policy is the maximising (minimising) action, read off Q without
  resampling. The LP separates into one LP per action and is solved as such (one block-diagonal
  LP is three times slower in HiGHS's dual simplex).

Objective and boundedness. The paper minimises the c-integral of V_k (of Q_k over states and
inputs) for the max-problems and maximises it for the min-problems. With c the Lebesgue
measure on the box (analytic through erf) the sampled LP is unbounded for Gaussian RBFs on the
paper room (HiGHS reports 'Unbounded' for 10 x 10 centres): nothing stops a combination of
Gaussians from diving where no state is sampled (inside walls and the target). Bounds
``0 <= V <= 1`` at the sampled states do not repair it: for a max-problem the upper bound
conflicts with the scenario rows (HiGHS reports 'Infeasible' for 5 x 5 centres), and the
lower bound is implied by them. Here c is the uniform distribution on the continue set,
integrated by the sample average over the sampled states themselves. Every constraint row is
then also an objective term, so the objective is bounded by the sum of the right-hand sides
and every stage LP has an optimum, with no artificial coefficient bounds. Each stage's fit is
"the lowest (highest, for min-problems) member of the span above (below) the sampled Bellman
targets, in the sample-average sense".

Accuracy (what to expect). That one-sided fit is the LP approximation's nature: for a max-
problem it overestimates wherever V has features narrower than the Gaussians (walls, the
target's edge) or the sampled targets are noisy, and the overestimate compounds over the
stages. On the paper room over 20 steps the two-norm distance to the 0.5 m grid DP falls as
centres are added, but the 20-step values are biased towards 1 and a policy read from them is
much worse than the DP's where the DP's value is high (see test/test_rbf.py and the benchmark).

Every LP goes through :class:`reach_ros.core.lp.HighsModel` (dual simplex, HiGHS's default
feasibility tolerance 1e-7: the RBF LPs are badly conditioned and their sampling error is far
larger); a non-optimal status raises :class:`reach_ros.core.lp.LPError`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import highspy
import numpy as np
import scipy.sparse as sp

from .dp import select_policy
from .grid import Grid
from .lp import HighsModel, LPError, highs_version
from .motion import path_clear
from .problems import Problem
from .regions import Box, Nothing, Region
from .systems import System
from .tables import ValueTable, base_metadata

ProgressFn = Callable[[int, int], None]

FORMS = ("value", "q")
#: Feasibility tolerance of the RBF LPs (HiGHS's default).
RBF_TOLERANCE = 1e-7
#: Feature values below this are left out of the LP matrices (HiGHS would drop entries below
#: its default small_matrix_value 1e-9 anyway); they move no fitted value by more than
#: DROP_BELOW * sum |coefficients| and make the matrices several times sparser.
DROP_BELOW = 1e-9
#: Feature-matrix entries evaluated at once (chunking of large point sets).
_CHUNK_ENTRIES = 1 << 22
_MAX_REJECTION_ROUNDS = 200
# region codes of successor states
_ONES, _CONT, _FINAL = 1, 2, 4


@dataclass(frozen=True)
class GaussianRBF:
    """Gaussian RBFs on a per-axis lattice of centres over the box ``[lower, upper]``.

    Feature ``i`` (C order over ``counts``) is ``exp(-sum_d eps_d^2 (x_d - c_{i,d})^2)``.
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    counts: tuple[int, ...]
    epsilon: tuple[float, ...]

    def __post_init__(self) -> None:
        lo = tuple(float(v) for v in self.lower)
        hi = tuple(float(v) for v in self.upper)
        d = len(lo)
        counts = tuple(int(c) for c in np.broadcast_to(np.asarray(self.counts), (d,)))
        eps = tuple(float(e) for e in np.broadcast_to(np.asarray(self.epsilon, float), (d,)))
        if len(hi) != d or d == 0:
            raise ValueError(f"RBF box bounds differ in dimension: {lo} vs {hi}")
        if any(not (h > low) for low, h in zip(lo, hi)):
            raise ValueError(f"RBF box upper bound must exceed the lower bound: {lo} .. {hi}")
        if any(c < 1 for c in counts):
            raise ValueError(f"RBF centres per axis must be at least 1, got {counts}")
        if any(not (np.isfinite(e) and e > 0) for e in eps):
            raise ValueError(f"RBF epsilon must be positive and finite, got {eps}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "epsilon", eps)

    @property
    def ndim(self) -> int:
        return len(self.counts)

    @property
    def n_features(self) -> int:
        return int(np.prod(self.counts))

    def axis_centres(self, axis: int) -> np.ndarray:
        lo, hi, m = self.lower[axis], self.upper[axis], self.counts[axis]
        return lo + (np.arange(m) + 0.5) * (hi - lo) / m

    def centres(self) -> np.ndarray:
        """All centres, ``(n_features, ndim)``, in feature order."""
        mesh = np.meshgrid(*[self.axis_centres(a) for a in range(self.ndim)], indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)

    def features(self, points: np.ndarray) -> np.ndarray:
        """Feature matrix ``(n, n_features)`` of ``points`` (n, ndim)."""
        factors = self.axis_factors(points)
        out = np.ones((len(factors[0]), 1))
        for fa in factors:
            out = (out[:, :, None] * fa[:, None, :]).reshape(len(fa), -1)
        return out

    def axis_factors(self, points: np.ndarray) -> list[np.ndarray]:
        """Per-axis Gaussian factors ``exp(-eps_d^2 (x_d - c_d)^2)``, each ``(n, counts[d])``."""
        x = np.asarray(points, float).reshape(-1, self.ndim)
        return [np.exp(-(self.epsilon[a] ** 2) * (x[:, a : a + 1] - self.axis_centres(a)) ** 2)
                for a in range(self.ndim)]

    def evaluate(self, points: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
        """``features(points) @ coeffs`` for coefficients ``(n_features, K)``, chunked.

        One function (K = 1, the value form) is evaluated by contracting one axis at a time
        (a matrix product for the first axis, then per-point products), which never forms the
        ``(n, n_features)`` feature matrix; several (the Q-form's one per action) go through
        chunks of the feature matrix and one matrix product, which is faster there.
        """
        x = np.asarray(points, float).reshape(-1, self.ndim)
        c = np.asarray(coeffs, float).reshape(self.n_features, -1)
        k = c.shape[1]
        out = np.empty((len(x), k))
        if k > 1 or self.ndim == 1:
            step = max(1, _CHUNK_ENTRIES // self.n_features)
            for s in range(0, len(x), step):
                out[s : s + step] = self.features(x[s : s + step]) @ c
            return out
        rest = self.n_features // self.counts[0]
        step = max(1, _CHUNK_ENTRIES // rest)
        c0 = c.reshape(self.counts[0], rest)
        for s in range(0, len(x), step):
            factors = self.axis_factors(x[s : s + step])
            t = factors[0] @ c0  # (n, m_1 * ... * m_{d-1})
            for f in factors[1:]:
                t = np.einsum("ni,nir->nr", f, t.reshape(len(f), f.shape[1], -1))
            out[s : s + step, 0] = t.reshape(-1)
        return out

    def evaluate_lattice(self, axes: Sequence[np.ndarray], coeffs: np.ndarray) -> np.ndarray:
        """The fitted functions on the lattice ``axes[0] x axes[1] x ...`` (state-axis order).

        Returns ``(len(axes[0]), ..., len(axes[-1]), K)`` for coefficients ``(n_features, K)``
        by contracting one axis factor at a time.
        """
        c = np.asarray(coeffs, float).reshape(*self.counts, -1)
        t = c
        for a, pts in enumerate(axes):
            p = np.asarray(pts, float).reshape(-1)
            f = np.exp(-(self.epsilon[a] ** 2) * (p[:, None] - self.axis_centres(a)) ** 2)
            # contract the leading (centre) axis; the new point axis goes to the end
            t = np.tensordot(t, f, axes=([0], [1]))
        # axes are now (K, n_0, ..., n_{d-1}); move K last
        return np.moveaxis(t, 0, -1)

    def evaluate_shifted_lattice(self, axes: Sequence[np.ndarray], shifts: np.ndarray,
                                 coeffs: np.ndarray) -> np.ndarray:
        """:meth:`evaluate_lattice` on the lattice moved by each row of ``shifts`` (J, ndim).

        Returns ``(J, len(axes[0]), ..., len(axes[-1]), K)``; batched over the shifts.
        """
        d = np.asarray(shifts, float).reshape(-1, self.ndim)
        c = np.asarray(coeffs, float).reshape(self.n_features, -1)
        n_shift, k = len(d), c.shape[1]
        t = np.broadcast_to(c.reshape(1, 1, self.counts[0], -1),
                            (n_shift, 1, self.counts[0], c.size // self.counts[0]))
        for a, pts in enumerate(axes):
            p = np.asarray(pts, float).reshape(1, -1, 1) + d[:, a].reshape(-1, 1, 1)
            f = np.exp(-(self.epsilon[a] ** 2) * (p - self.axis_centres(a)) ** 2)  # (J, n, m)
            n_pts, n_in, rest = t.shape[1], t.shape[2], t.shape[3]
            # batched (n_a x m_a) @ (m_a x P*R), then back to (J, P, n_a, R)
            t = np.matmul(f, t.transpose(0, 2, 1, 3).reshape(n_shift, n_in, n_pts * rest))
            t = t.reshape(n_shift, -1, n_pts, rest).transpose(0, 2, 1, 3)
            nxt = self.counts[a + 1] if a + 1 < self.ndim else 1
            t = t.reshape(n_shift, -1, nxt, t.shape[-1] // nxt)
        return t.reshape(n_shift, *[len(np.asarray(x).reshape(-1)) for x in axes], k)

    def to_dict(self) -> dict:
        return {"lower": list(self.lower), "upper": list(self.upper),
                "centres": list(self.counts), "epsilon": list(self.epsilon)}


def problem_regions(
    problem: Problem, safe: Region, target: Region, box: Box
) -> tuple[Region, Region, Region]:
    """Continuous ``(final, ones, cont)`` regions of a problem, all inside the state box.

    The same split as :meth:`reach_ros.core.problems.Problem.sets` on the grid; leaving the
    box counts as leaving A and never reaching T, as leaving the grid does for the kernels.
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

    def _clear(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray | float:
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
        membership are computed once when they fit in memory (``_CHUNK_ENTRIES`` points),
        else per call in chunks. ``k = -1`` gives the look-ahead of V_0.
        """
        x = np.asarray(points, float).reshape(-1, self.basis.ndim)
        system = self.system
        m, L = system.n_actions, self.noise_samples
        w = system.sample_noise(rng, L)
        u = np.repeat(system.actions, L, axis=0)
        w_all = np.tile(w, (m, 1))
        n = len(x)
        if n * m * L <= _CHUNK_ENTRIES:
            xs, us, ws = np.repeat(x, m * L, axis=0), np.tile(u, (n, 1)), np.tile(w_all, (n, 1))
            nxt = system.next_state(xs, us, ws)
            codes = self._codes(nxt)
            clear = self._clear(xs, us, ws)

            def cached(k: int) -> np.ndarray:
                vals = self._successor_values(nxt, k, codes) * clear
                return vals.reshape(n, m, L).mean(axis=2)

            return cached
        step = max(1, _CHUNK_ENTRIES // (m * L))

        def chunked(k: int) -> np.ndarray:
            out = np.empty((n, m))
            for s in range(0, n, step):
                xs = x[s : s + step]
                xr, ur = np.repeat(xs, m * L, axis=0), np.tile(u, (len(xs), 1))
                wr = np.tile(w_all, (len(xs), 1))
                nxt = system.next_state(xr, ur, wr)
                vals = self._successor_values(nxt, k) * self._clear(xr, ur, wr)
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
            clear = np.stack([self._clear(centres, np.repeat(u_all[j : j + 1], len(cells), 0),
                                          np.repeat(w_rep[j : j + 1], len(cells), 0))
                              for j in range(m * L)])
        else:
            clear = 1.0
        axes = [grid.axis_centres(a) for a in range(grid.ndim)]
        step = max(1, _CHUNK_ENTRIES // (grid.n_cells * max(self.basis.counts)))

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
        the policy uses :func:`reach_ros.core.dp.select_policy` with Q of stage k and, as the
        DP's tie-break, Q one step further out. Q is the fitted Q-function (Q-form; for k = 0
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
        policy = np.full((n_steps, *shape), -1, np.int16)
        for k in range(n_steps):
            if k > 0:
                further = qs[k - 1]
            elif q_of is not None:
                further = q_full(-1)
            else:
                further = qs[0]
            policy[k] = select_policy(qs[k], further, cont, self.problem.maximise, tie_tol)
        return ValueTable(values, policy, actions, safe_mask, target_mask, metadata)


def _sample_states(region: Region, lower: np.ndarray, upper: np.ndarray, n: int,
                   rng: np.random.Generator) -> np.ndarray:
    """``n`` states uniform in ``region`` (within the box) by rejection sampling."""
    got: list[np.ndarray] = []
    count = 0
    batch = max(4 * n, 1024)
    for _ in range(_MAX_REJECTION_ROUNDS):
        pts = lower + rng.random((batch, len(lower))) * (upper - lower)
        pts = pts[region.contains(pts)]
        got.append(pts)
        count += len(pts)
        if count >= n:
            return np.concatenate(got)[:n]
    raise ValueError(
        f"could not sample {n} states in the continue set of the problem ({count} found in "
        f"{_MAX_REJECTION_ROUNDS * batch} uniform draws over the box): is it empty or a "
        "set of measure zero?"
    )


def sample_inputs(rng: np.random.Generator, states: int, n_actions: int, inputs: int
                  ) -> np.ndarray:
    """Action indices ``(states, min(inputs, n_actions))``: distinct per state, uniform.

    With ``inputs >= n_actions`` every state gets every action (in index order).
    """
    n_in = min(int(inputs), int(n_actions))
    if n_in == n_actions:
        return np.tile(np.arange(n_actions), (states, 1))
    return np.argsort(rng.random((states, n_actions)), axis=1)[:, :n_in]


def _as_counts(centres, ndim: int) -> tuple[int, ...]:
    arr = np.atleast_1d(np.asarray(centres))
    if arr.size == 1:
        arr = np.repeat(arr, ndim)
    if arr.shape != (ndim,) or not np.all(arr == np.round(arr)) or np.any(arr < 1):
        raise ValueError(f"RBF centres must be {ndim} positive integers (per axis), got {centres}")
    return tuple(int(v) for v in arr)


def fit_rbf(
    problem: str | Problem,
    system: System,
    safe_region: Region,
    target_region: Region,
    lower: Sequence[float],
    upper: Sequence[float],
    horizon: int,
    centres: Sequence[int] | int = (15, 15),
    epsilon: float | Sequence[float] = 0.3,
    states: int = 800,
    inputs: int = 30,
    noise_samples: int = 15,
    seed: int = 0,
    form: str = "q",
    time_limit: float = 600.0,
    progress: ProgressFn | None = None,
    common_noise: bool = False,
    motion: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> RBFApproximation:
    """Fit the RBF approximation stage by stage (see the module docstring).

    ``lower``/``upper`` bound the state box that carries the centres; ``centres`` are per
    axis (or one number for all axes), ``epsilon`` in 1/(state unit), one value or per axis.
    ``states``, ``inputs`` and ``noise_samples`` are the sampling sizes, ``seed`` seeds every
    draw, ``form`` is ``"value"`` or ``"q"``. ``common_noise=True`` uses the same
    ``noise_samples`` draws for an input slot at every state (common random numbers) instead
    of independent draws per state-input pair: the sampled right-hand side is then a smooth
    function of the state, and the upper fit no longer rides on the envelope of independent
    noise (on the paper room it cuts the distance to the fine-grid DP by 10-25 %).
    ``time_limit`` bounds each HiGHS run, in seconds. ``motion(x, u, w)`` (swept-path
    semantics) is 1 where a sampled transition's motion stays clear and 0 where it fails:
    the sampled right-hand sides then count only the clear motions.
    """
    prob = problem if isinstance(problem, Problem) else Problem(problem)
    if form not in FORMS:
        raise ValueError(f"unknown RBF form {form!r}; expected one of {FORMS}")
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 0:
        raise ValueError(f"horizon must be a non-negative integer, got {horizon!r}")
    for name, val in (("states", states), ("inputs", inputs), ("noise_samples", noise_samples)):
        if isinstance(val, bool) or int(val) != val or val < 1:
            raise ValueError(f"RBF {name} must be a positive integer, got {val!r}")
    horizon, states, inputs, noise_samples = int(horizon), int(states), int(inputs), \
        int(noise_samples)
    lo = np.asarray(lower, float)
    hi = np.asarray(upper, float)
    if lo.shape != (system.state_dim,) or hi.shape != lo.shape:
        raise ValueError(f"the RBF box must have {system.state_dim} bounds per side, got "
                         f"{lo.tolist()} .. {hi.tolist()}")
    basis = GaussianRBF(tuple(lo), tuple(hi), _as_counts(centres, len(lo)), epsilon)
    box = Box(tuple(lo), tuple(hi))
    cont = problem_regions(prob, safe_region, target_region, box)[2]
    m = system.n_actions
    actions = np.asarray(system.actions, float).reshape(m, -1)
    n_in = min(inputs, m)
    M = basis.n_features
    rng = np.random.default_rng(seed)

    approx = RBFApproximation(prob, form, basis, system, safe_region, target_region, box, [],
                              noise_samples, seed, motion=motion)
    t0 = time.perf_counter()
    stage_stats: list[dict] = []
    if horizon > 0:
        xs = _sample_states(cont, lo, hi, states, rng)
        chosen = sample_inputs(rng, states, m, inputs)
        phi = basis.features(xs)
        models = _build_models(prob, form, phi, chosen, m, time_limit)
        succ_u = np.repeat(actions[chosen.reshape(-1)], noise_samples, axis=0)
        succ_x = np.repeat(xs, n_in * noise_samples, axis=0)
        for k in range(horizon - 1, -1, -1):
            if common_noise:
                w = np.tile(system.sample_noise(rng, n_in * noise_samples), (states, 1))
            else:
                w = system.sample_noise(rng, len(succ_x))
            nxt = system.next_state(succ_x, succ_u, w)
            # V_{k+1} at the successors: stage k+1 is approx.coeffs[0] while fitting
            r = approx.value(nxt, 0 if approx.coeffs else horizon)
            r = r * approx._clear(succ_x, succ_u, w)
            r = r.reshape(states, n_in, noise_samples).mean(axis=2)
            coeffs, stats = _solve_stage(models, prob, form, r, chosen, m, M, k)
            approx.coeffs.insert(0, coeffs)
            stage_stats.append(stats)
            if progress is not None:
                progress(horizon - k, horizon)
    approx.info = {
        "stages": stage_stats,
        "seconds": time.perf_counter() - t0,
        "inputs_per_state": n_in,
        "lps_per_stage": (m if form == "q" else 1) if horizon else 0,
    }
    return approx


def _build_models(prob: Problem, form: str, phi: np.ndarray, chosen: np.ndarray, m: int,
                  time_limit: float) -> list[tuple[np.ndarray, HighsModel]]:
    """One HiGHS model per action (Q-form) or one for V (value form), with placeholder rows.

    Each entry is ``(state indices of its rows, model)``. The objective is the sample average
    of the fitted function over its rows (uniform c on the continue set), scaled to max 1.
    """
    inf = np.full(1, highspy.kHighsInf)
    groups: list[np.ndarray] = []
    if form == "q":
        for a in range(m):
            groups.append(np.flatnonzero((chosen == a).any(axis=1)))
    else:
        groups.append(np.arange(len(phi)))
    models = []
    for a, rows in enumerate(groups):
        block = phi[rows]
        mat = sp.csr_matrix(np.where(block >= DROP_BELOW, block, 0.0))
        cost = np.asarray(mat.sum(axis=0)).reshape(-1) / max(1, len(rows))
        cost = cost / max(float(np.abs(cost).max()), 1e-300)
        n = len(rows)
        lo = np.zeros(n) if prob.maximise else np.repeat(-inf, n)
        hi = np.repeat(inf, n) if prob.maximise else np.zeros(n)
        label = f"the RBF LP of action {a}" if form == "q" else "the RBF value LP"
        models.append((rows, HighsModel(cost, mat, lo, hi, maximise=not prob.maximise,
                                        time_limit=time_limit, label=label,
                                        tolerance=RBF_TOLERANCE)))
    return models


def _solve_stage(models, prob: Problem, form: str, r: np.ndarray, chosen: np.ndarray, m: int,
                 M: int, k: int) -> tuple[np.ndarray, dict]:
    """Solve stage k's LPs for right-hand sides ``r`` (states, inputs); coefficients + stats."""
    inf = highspy.kHighsInf
    stats = {"k": k, "objective": 0.0, "iterations": 0, "seconds": 0.0}
    if form == "q":
        coeffs = np.zeros((M, m))
        for a, (rows, model) in enumerate(models):
            # row i of action a is the pair (rows[i], a); its input slot holds action a
            slot = (chosen[rows] == a).argmax(axis=1)
            res = _run(model, r[rows, slot], prob, inf, k)
            coeffs[:, a] = res.x
            _accumulate(stats, res)
    else:
        rows, model = models[0]
        rhs = r.max(axis=1) if prob.maximise else r.min(axis=1)
        res = _run(model, rhs[rows], prob, inf, k)
        coeffs = res.x[:, None]
        _accumulate(stats, res)
    return coeffs, stats


def _run(model: HighsModel, rhs: np.ndarray, prob: Problem, inf: float, k: int):
    big = np.full(len(rhs), inf)
    label = f"{model.label} at stage {k}"
    if prob.maximise:
        return model.solve(rhs, big, label=label)
    return model.solve(-big, rhs, label=label)


def _accumulate(stats: dict, res) -> None:
    stats["objective"] += res.objective
    stats["iterations"] += res.iterations
    stats["seconds"] += res.seconds


def solve_rbf(
    problem: str | Problem,
    system: System,
    safe_region: Region,
    target_region: Region,
    grid: Grid,
    horizon: int,
    actions: np.ndarray | None = None,
    metadata: dict | None = None,
    centres: Sequence[int] | int = (15, 15),
    epsilon: float | Sequence[float] = 0.3,
    states: int = 800,
    inputs: int = 30,
    noise_samples: int = 15,
    seed: int = 0,
    form: str = "q",
    progress: ProgressFn | None = None,
    common_noise: bool = False,
    time_limit: float = 600.0,
    path: str = "landing",
    substeps: int = 1,
) -> ValueTable:
    """The paper's RBF LP approximation, evaluated on the cell centres of ``grid``.

    The state box is ``grid``'s bounding box; see :func:`fit_rbf` for the parameters and the
    module docstring for the method. Returns a :class:`ValueTable` with
    ``metadata["method"] == "rbf"``, the RBF settings under ``metadata["rbf"]`` and the HiGHS
    statistics under ``metadata["solver"]``. Raises :class:`reach_ros.core.lp.LPError` if an
    LP is not solved to optimality and ``ValueError`` for bad settings. With ``path =
    'swept'`` a sampled transition counts only if its motion (``system.path`` with
    ``substeps``) crosses gridded safe cells alone, as in the swept kernels.
    """
    prob = problem if isinstance(problem, Problem) else Problem(problem)
    t0 = time.perf_counter()
    safe_mask = safe_region.mask(grid)
    target_mask = target_region.mask(grid)
    motion = None
    if path == "swept":
        def motion(x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
            return path_clear(grid, safe_mask, system.path(x, u, w, substeps))
    elif path != "landing":
        raise ValueError(f"path must be swept or landing, got {path!r}")
    approx = fit_rbf(prob, system, safe_region, target_region, grid.origin, grid.upper,
                     horizon, centres, epsilon, states, inputs, noise_samples, seed, form,
                     time_limit=time_limit, progress=progress, common_noise=common_noise,
                     motion=motion)
    if actions is None:
        actions = system.interface_actions()
    actions = np.asarray(actions, float).reshape(system.n_actions, -1)
    stages = sorted(approx.info["stages"], key=lambda s: s["k"])
    meta = base_metadata(grid, prob.name, approx.horizon, method="rbf")
    meta.update(metadata or {})
    meta["method"] = "rbf"
    meta["rbf"] = {
        **approx.basis.to_dict(),
        "form": form,
        "states": int(states),
        "inputs": int(inputs),
        "inputs_per_state": approx.info["inputs_per_state"],
        "input_sampling": "distinct actions per state, uniform without replacement",
        "noise_samples": int(noise_samples),
        "common_noise": bool(common_noise),
        "seed": int(seed),
        "objective": "sample average over the sampled states (uniform c on the continue set)",
        "clip": "V_{k+1} at successors and the table values are clipped to [0, 1]",
        "path": path,
    }
    meta["solver"] = {
        "name": "highs",
        "version": highs_version(),
        "algorithm": "dual simplex, warm-started across stages",
        "feasibility_tolerance": RBF_TOLERANCE,
        "status": "Optimal" if stages else "no stages",
        "lps": int(approx.info["lps_per_stage"] * len(stages)),
        "objective": float(sum(s["objective"] for s in stages)),
        "iterations": int(sum(s["iterations"] for s in stages)),
        "seconds": float(sum(s["seconds"] for s in stages)),
        "fit_seconds": float(approx.info["seconds"]),
        "stages": {
            "k": [s["k"] for s in stages],
            "objective": [float(s["objective"]) for s in stages],
            "iterations": [int(s["iterations"]) for s in stages],
            "seconds": [round(float(s["seconds"]), 6) for s in stages],
        },
    }
    table = approx.table(grid, safe_mask, target_mask, actions, meta)
    table.metadata["solver"]["wall_seconds"] = time.perf_counter() - t0
    return table


__all__ = [
    "FORMS",
    "GaussianRBF",
    "LPError",
    "RBFApproximation",
    "fit_rbf",
    "problem_regions",
    "sample_inputs",
    "solve_rbf",
]
