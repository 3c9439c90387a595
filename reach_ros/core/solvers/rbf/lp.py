"""The RBF stage LPs: one HiGHS model per action (Q-form) or one for V (value form).

docs/rbf.md, "Objective and boundedness": c is the uniform measure on the continue set,
estimated at the sampled states, so every constraint row is also an objective term and every
stage LP is bounded. The models keep their matrix across stages; only the right-hand sides
change, and HiGHS warm-starts from the previous basis.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ...problems import Problem
from ..highs import HIGHS_INF, HighsModel, HighsResult

__all__ = ["DROP_BELOW", "RBF_TOLERANCE", "build_models", "solve_stage"]

#: Feasibility tolerance of the RBF LPs (HiGHS's default): the RBF LPs are badly conditioned
#: and their sampling error is far larger.
RBF_TOLERANCE = 1e-7
#: Feature values below this are left out of the LP matrices (HiGHS would drop entries below
#: its default small_matrix_value 1e-9 anyway); they move no fitted value by more than
#: DROP_BELOW * sum |coefficients| and make the matrices several times sparser.
DROP_BELOW = 1e-9

Models = list[tuple[np.ndarray, HighsModel]]


def build_models(prob: Problem, form: str, phi: np.ndarray, chosen: np.ndarray, m: int,
                 time_limit: float) -> Models:
    """One HiGHS model per action (Q-form) or one for V (value form), with placeholder rows.

    Parameters
    ----------
    prob : Problem
        The problem (its sense decides the objective and the row direction).
    form : str
        ``"value"`` or ``"q"``.
    phi : numpy.ndarray
        Features of the sampled states, ``(states, n_features)``.
    chosen : numpy.ndarray
        Sampled action indices per state (:func:`reach_ros.core.solvers.rbf.sample_inputs`).
    m : int
        Number of actions.
    time_limit : float
        Seconds per HiGHS run.

    Returns
    -------
    list of tuple
        ``(state indices of its rows, model)`` per LP. The objective is the sample average of
        the fitted function over its rows (uniform c on the continue set), scaled to max 1.
    """
    inf = np.full(1, HIGHS_INF)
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


def solve_stage(models: Models, prob: Problem, form: str, r: np.ndarray, chosen: np.ndarray,
                m: int, n_features: int, k: int) -> tuple[np.ndarray, dict]:
    """Solve stage k's LPs for the sampled Bellman targets.

    Parameters
    ----------
    models : list of tuple
        From :func:`build_models`.
    prob : Problem
        The problem.
    form : str
        ``"value"`` or ``"q"``.
    r : numpy.ndarray
        Sampled right-hand sides ``(states, inputs)``.
    chosen : numpy.ndarray
        The sampled action indices ``(states, inputs)``.
    m : int
        Number of actions.
    n_features : int
        Number of basis functions.
    k : int
        The stage (for error messages and statistics).

    Returns
    -------
    tuple
        Coefficients ``(n_features, m)`` (Q-form) or ``(n_features, 1)``, and the stage's
        HiGHS statistics.
    """
    M = n_features
    inf = HIGHS_INF
    stats = {"k": k, "objective": 0.0, "iterations": 0, "seconds": 0.0, "status": set()}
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


def _run(model: HighsModel, rhs: np.ndarray, prob: Problem, inf: float, k: int) -> HighsResult:
    big = np.full(len(rhs), inf)
    label = f"{model.label} at stage {k}"
    if prob.maximise:
        return model.solve(rhs, big, label=label)
    return model.solve(-big, rhs, label=label)


def _accumulate(stats: dict, res: HighsResult) -> None:
    stats["objective"] += res.objective
    stats["iterations"] += res.iterations
    stats["seconds"] += res.seconds
    stats["status"].add(res.status)

