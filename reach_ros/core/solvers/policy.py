"""Policy extraction from the Q-functions of every stage: one rule for every solver.

The DP, both LPs and the RBF approximation all end with per-stage Q-functions
``Q_k(u, x) = E[V_{k+1}(x') | x, u]`` (the kernel's expectation, the LP's tight constraints, or
the fitted Q / look-ahead); :class:`PolicyPass` turns them into the time-varying policy
mu_0..mu_{N-1} by one deterministic rule (docs/design.md, "Policy tie-breaking"):

1. the candidates at stage k are the actions within ``tie_tol`` of the optimum of Q_k;
2. among them, keep those best at the shorter horizons, by sum_{i>k} Q_i (the expected
   V_{k+2} + ... + V_N of the successor, a running sum): the action that attains the value
   sooner, e.g. stepping into the target instead of waiting next to it;
3. then take the one best one step further from the horizon (Q_{k-1}, against V_k: far from
   the target, where every action has value 0, this is the action that heads towards it);
4. only if that still ties, the lowest index.

The policy is -1 where no action matters: outside the continue set (the value is fixed there)
and where all actions tie at all three stages. The pass streams: it holds two stages' Q and the
running sum, never all N.

The same rule in two halves, for solvers that cannot keep Q_k until Q_{k-1} exists (the
blocked DP, :mod:`.blocked`): :func:`stage_candidates` applies rules 1 and 2 as
soon as Q_k and the running sum are known and keeps only the candidate set (:class:`Candidates`,
a few bytes per cell instead of m floats); :func:`settle_candidates` applies rule 3 and the
-1 rule with Q_{k-1}. ``settle_candidates(stage_candidates(Q_k, ...), Q_{k-1})`` equals
:func:`select_policy` bit for bit (the same comparisons in the same floating-point order).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["ALL_TIED", "Candidates", "PolicyPass", "SOME_TIED", "extract_policies", "q_spread",
           "select_policy", "settle_candidates", "stage_candidates"]


def q_spread(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell maximum and minimum of a Q-function over actions.

    Parameters
    ----------
    q : numpy.ndarray
        Q-function, shape ``(m, *grid.shape)``.

    Returns
    -------
    tuple of numpy.ndarray
        ``(max over actions, min over actions)``, each shaped like the grid (one compiled
        pass, :func:`reach_ros.core.compiled.spread_cells`).
    """
    from .. import compiled

    flat = _cells(q)
    qmax, qmin = np.empty(flat.shape[1]), np.empty(flat.shape[1])
    compiled.run_split(compiled.spread_cells, flat.shape[1], flat, qmax, qmin)
    return qmax.reshape(q.shape[1:]), qmin.reshape(q.shape[1:])


def _cells(q: np.ndarray) -> np.ndarray:
    """``q`` as a C-contiguous float64 ``(m, n_cells)`` array (a view where it already is)."""
    q = np.asarray(q, float)
    return np.ascontiguousarray(q).reshape(q.shape[0], -1)


def select_policy(
    q: np.ndarray,
    q_further: np.ndarray,
    cont: np.ndarray,
    maximise: bool,
    tie_tol: float,
    q_sooner: np.ndarray | None = None,
    stats: tuple[np.ndarray, np.ndarray] | None = None,
    stats_further: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The policy of one stage from its Q-function and its neighbours in time.

    The rule of the module docstring, cell by cell in one compiled pass
    (:func:`reach_ros.core.compiled.policy_cells`).

    Parameters
    ----------
    q : numpy.ndarray
        Q_k (against V_{k+1}), shape ``(m, *grid.shape)``.
    q_further : numpy.ndarray
        Q_{k-1} (against V_k, one step more to go), same shape.
    cont : numpy.ndarray
        Boolean continue set (where the value is not fixed), grid-shaped.
    maximise : bool
        True for the max-problems, False for the min-problems.
    tie_tol : float
        Actions within this of the best count as tied.
    q_sooner : numpy.ndarray or None
        sum_{i>k} Q_i (the shorter horizons); None at k = N-1.
    stats, stats_further : tuple of numpy.ndarray or None
        Precomputed :func:`q_spread` of ``q`` and ``q_further``.

    Returns
    -------
    numpy.ndarray
        Action indices (int16, grid-shaped), -1 where no action matters (module docstring).
    """
    from .. import compiled

    qmax, qmin = stats if stats is not None else q_spread(q)
    fmax, fmin = stats_further if stats_further is not None else q_spread(q_further)
    flat_q, flat_f = _cells(q), _cells(q_further)
    flat_s = flat_q if q_sooner is None else _cells(q_sooner)
    flat_cont = np.ascontiguousarray(cont, bool).reshape(-1)
    policy = np.full(flat_cont.shape, -1, np.int16)
    spreads = [np.ascontiguousarray(s, float).reshape(-1) for s in (qmax, qmin, fmax, fmin)]
    compiled.run_split(compiled.policy_cells, flat_cont.size, flat_q, flat_f, flat_s,
                       q_sooner is not None, *spreads, flat_cont, 1.0 if maximise else -1.0,
                       float(tie_tol), policy)
    return policy.reshape(np.shape(cont))


#: :attr:`Candidates.choice` of a cell where every action is a candidate
ALL_TIED = -1
#: :attr:`Candidates.choice` of a cell whose candidates are a row of :attr:`Candidates.mask`
SOME_TIED = -2


@dataclass(frozen=True)
class Candidates:
    """Rules 1 and 2 of the tie rule settled for one stage k (module docstring).

    Attributes
    ----------
    maximise : bool
        True for the max-problems.
    tie_tol : float
        The tie tolerance.
    cont : numpy.ndarray
        Boolean continue set, grid-shaped.
    flag : numpy.ndarray
        Boolean, grid-shaped: in the continue set, all actions tie at Q_k and (where a
        running sum exists) at sum_{i>k} Q_i; where Q_{k-1} ties too no action matters.
    choice : numpy.ndarray
        int16, grid-shaped: the one candidate, or :data:`ALL_TIED`, or :data:`SOME_TIED`.
    cells : numpy.ndarray
        Flat indices of the :data:`SOME_TIED` cells.
    mask : numpy.ndarray
        Boolean ``(len(cells), m)``: their candidates.
    """

    maximise: bool
    tie_tol: float
    cont: np.ndarray
    flag: np.ndarray
    choice: np.ndarray
    cells: np.ndarray
    mask: np.ndarray


def stage_candidates(
    q: np.ndarray,
    cont: np.ndarray,
    maximise: bool,
    tie_tol: float,
    q_sooner: np.ndarray | None = None,
    stats: tuple[np.ndarray, np.ndarray] | None = None,
) -> Candidates:
    """Rules 1 and 2 of :func:`select_policy` for stage k, before Q_{k-1} is known.

    Parameters
    ----------
    q : numpy.ndarray
        Q_k, shape ``(m, *grid.shape)``.
    cont : numpy.ndarray
        Boolean continue set, grid-shaped.
    maximise : bool
        True for the max-problems.
    tie_tol : float
        Actions within this of the best count as tied.
    q_sooner : numpy.ndarray or None
        sum_{i>k} Q_i; None at k = N-1.
    stats : tuple of numpy.ndarray or None
        Precomputed :func:`q_spread` of ``q``.

    Returns
    -------
    Candidates
        The candidates after rules 1 and 2, for :func:`settle_candidates`.
    """
    qmax, qmin = stats if stats is not None else q_spread(q)
    m = q.shape[0]
    cont = np.asarray(cont, bool)
    flat_cont = cont.reshape(-1)
    flag = ((qmax - qmin <= tie_tol).reshape(-1) & flat_cont)
    q2 = q.reshape(m, -1)
    # rule 1 as select_policy's score >= max(score) - tol, score = sign * q (negation is
    # exact: for the min-problems -q >= -min(q) - tol, i.e. q <= -(-min(q) - tol))
    if maximise:
        tied = q2 >= (qmax.reshape(-1) - tie_tol)
    else:
        tied = q2 <= -((-qmin.reshape(-1)) - tie_tol)
    if q_sooner is not None:
        # one action at a time, so that nothing but the tie set is m x cells; max and min
        # are exact, and rule 2 leaves a cell with one candidate as it is
        s2 = q_sooner.reshape(m, -1)
        smax, smin = s2[0].copy(), s2[0].copy()
        for a in range(1, m):
            np.maximum(smax, s2[a], out=smax)
            np.minimum(smin, s2[a], out=smin)
        flag &= smax - smin <= tie_tol
        sign = 1.0 if maximise else -1.0
        best = np.full(smax.shape, -np.inf)
        for a in range(m):
            np.maximum(best, np.where(tied[a], sign * s2[a], -np.inf), out=best)
        best -= tie_tol
        for a in range(m):
            tied[a] &= sign * s2[a] >= best
    count = tied.sum(axis=0)
    choice = np.where(count == 1, tied.argmax(axis=0),
                      np.where(count == m, ALL_TIED, SOME_TIED)).astype(np.int16)
    some = np.flatnonzero((count > 1) & (count < m) & flat_cont)
    return Candidates(maximise, tie_tol, cont, flag.reshape(cont.shape),
                      choice.reshape(cont.shape), some, tied[:, some].T)


def _first_best(rows: np.ndarray, maximise: bool) -> np.ndarray:
    # argmax (argmin) over axis 0, the first on ties, without numpy's contiguous copy of the
    # transposed (m x cells) array
    best, index = rows[0].copy(), np.zeros(rows.shape[1], np.int64)
    for a in range(1, rows.shape[0]):
        better = rows[a] > best if maximise else rows[a] < best
        index[better] = a
        np.copyto(best, rows[a], where=better)
    return index


def settle_candidates(
    cands: Candidates,
    q_further: np.ndarray | None,
    stats_further: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Rule 3 and the -1 rule of :func:`select_policy`: the policy of stage k.

    Parameters
    ----------
    cands : Candidates
        :func:`stage_candidates` of Q_k.
    q_further : numpy.ndarray or None
        Q_{k-1} (against V_k), shape ``(m, *grid.shape)``; None where it is 0 everywhere.
    stats_further : tuple of numpy.ndarray or None
        Precomputed :func:`q_spread` of ``q_further``.

    Returns
    -------
    numpy.ndarray
        Action indices (int16, grid-shaped), -1 where no action matters; equal to
        ``select_policy(Q_k, Q_{k-1}, ...)``.
    """
    shape = cands.cont.shape
    policy = np.full(shape, -1, np.int16)
    flat_cont = cands.cont.reshape(-1)
    if q_further is None:
        indifferent = cands.flag.reshape(-1)  # a spread of 0 is within any tie_tol >= 0
    else:
        fmax, fmin = stats_further if stats_further is not None else q_spread(q_further)
        indifferent = cands.flag.reshape(-1) & (fmax - fmin <= cands.tie_tol).reshape(-1)
    live = flat_cont & ~indifferent
    choice = cands.choice.reshape(-1)
    flat = policy.reshape(-1)
    flat[live] = choice[live]
    every = np.flatnonzero(live & (choice == ALL_TIED))
    some_live = live[cands.cells]
    some, mask = cands.cells[some_live], cands.mask[some_live]
    if q_further is None:
        # argmax over the candidates of an all-zero Q_{k-1}: the lowest candidate
        flat[every] = 0
        flat[some] = mask.argmax(axis=1)
        return policy
    f2 = q_further.reshape(q_further.shape[0], -1)
    if every.size:
        flat[every] = _first_best(f2, cands.maximise)[every]
    if some.size:
        sign = 1.0 if cands.maximise else -1.0
        flat[some] = np.where(mask, sign * f2[:, some].T, -np.inf).argmax(axis=1)
    return policy


class PolicyPass:
    """Streaming policy extraction: feed Q_{N-1}, Q_{N-2}, ..., Q_0, then Q_{-1}.

    Each :meth:`push` of Q_{k-1} settles mu_k (it needs Q_k, Q_{k-1} and the running sum of
    the later stages); :meth:`finish` with Q_{-1} (against V_0) settles mu_0 and returns all.

    Parameters
    ----------
    horizon : int
        N, the number of stages.
    cont : numpy.ndarray
        Boolean continue set, grid-shaped.
    maximise : bool
        True for the max-problems.
    tie_tol : float
        Tie tolerance of :func:`select_policy`.
    """

    def __init__(self, horizon: int, cont: np.ndarray, maximise: bool, tie_tol: float):
        self.cont = np.asarray(cont, bool)
        self.maximise = maximise
        self.tie_tol = tie_tol
        self.policy = np.full((horizon, *self.cont.shape), -1, np.int16)
        self._next_k = horizon - 1  # the stage whose Q the next push brings
        self._pending: tuple[int, np.ndarray, tuple[np.ndarray, np.ndarray]] | None = None
        self._sooner: np.ndarray | None = None

    def push(self, q: np.ndarray) -> None:
        """Add the next Q (stage N-1 first, down to 0); settles the previous stage's policy.

        Parameters
        ----------
        q : numpy.ndarray
            Q_k of the next stage, shape ``(m, *grid.shape)``.
        """
        if self._next_k < 0:
            raise ValueError("every stage's Q has been pushed; call finish(Q_-1)")
        stats = q_spread(q)
        self._settle(q, stats)
        self._pending = (self._next_k, q, stats)
        self._next_k -= 1

    def finish(self, q_further: np.ndarray | None) -> np.ndarray:
        """Settle mu_0 with Q_{-1} (the expectation of V_0) and return every stage's policy.

        Parameters
        ----------
        q_further : numpy.ndarray or None
            Q_{-1}, shape ``(m, *grid.shape)``; None only for a horizon of 0.

        Returns
        -------
        numpy.ndarray
            mu_0..mu_{N-1}, int16, shape ``(N, *grid.shape)``.
        """
        if self._next_k >= 0:
            raise ValueError(f"stage {self._next_k}'s Q is still missing")
        if self._pending is not None:
            self._settle(q_further, q_spread(q_further))
        return self.policy

    def _settle(self, q_further: np.ndarray, stats_further: tuple[np.ndarray, np.ndarray]
                ) -> None:
        if self._pending is None:
            return
        j, q_j, stats_j = self._pending
        self.policy[j] = select_policy(q_j, q_further, self.cont, self.maximise, self.tie_tol,
                                       self._sooner, stats_j, stats_further)
        self._sooner = q_j.copy() if self._sooner is None else np.add(self._sooner, q_j,
                                                                       out=self._sooner)


def extract_policies(
    qs: Sequence[np.ndarray], q_before: np.ndarray | None, cont: np.ndarray, maximise: bool,
    tie_tol: float,
) -> np.ndarray:
    """mu_0..mu_{N-1} from every stage's Q-function (:class:`PolicyPass` over a list).

    Parameters
    ----------
    qs : sequence of numpy.ndarray
        ``qs[k]`` is Q_k, k = 0..N-1, each ``(m, *grid.shape)``.
    q_before : numpy.ndarray or None
        Q_{-1} (against V_0), the tie-break of mu_0; None only when ``qs`` is empty.
    cont : numpy.ndarray
        Boolean continue set, grid-shaped.
    maximise : bool
        True for the max-problems.
    tie_tol : float
        Tie tolerance of :func:`select_policy`.

    Returns
    -------
    numpy.ndarray
        int16 policy, shape ``(N, *grid.shape)``.
    """
    passes = PolicyPass(len(qs), cont, maximise, tie_tol)
    for q in reversed(qs):
        passes.push(q)
    return passes.finish(q_before)
