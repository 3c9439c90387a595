"""A small HiGHS wrapper: one LP per instance, optimal or an exception (used by lp and rbf).

:class:`HighsModel` hands a row-wise sparse LP to HiGHS in one ``passModel`` call and
re-solves it with new row bounds (a warm start from the previous basis). Malformed input
(shapes, NaN, inverted bounds) raises ``ValueError``; every model status other than optimal
(infeasible, unbounded, time or iteration limit, interrupted, solver error) raises
:class:`LPError` naming the status. A run can be interrupted: ``solve(poll=...)`` calls
``poll()`` from HiGHS's simplex and IPM interrupt callbacks (at most every
:data:`POLL_SECONDS`); whatever ``poll`` raises stops HiGHS and is re-raised once it returns.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import highspy
import numpy as np
import scipy.sparse as sp

try:  # the pybind11 class without highspy's Python callbacks: with output_flag switched off
    # before any other call it logs nothing, not even the licence banner on stdout
    from highspy._core import _Highs as _HighsCore
except ImportError:  # pragma: no cover - another highspy layout
    _HighsCore = highspy.Highs

__all__ = [
    "FEASIBILITY_TOL",
    "HIGHS_INF",
    "HighsModel",
    "HighsResult",
    "LPError",
    "POLL_SECONDS",
    "SMALL_MATRIX_VALUE",
    "highs_solve",
    "highs_version",
]

#: HiGHS's infinity (a row or column bound this large is no bound)
HIGHS_INF = highspy.kHighsInf
#: HiGHS feasibility tolerances; the default 1e-7 leaves joint-LP values ~3e-7 off the DP.
FEASIBILITY_TOL = 1e-10
#: Matrix entries below this are dropped by HiGHS (its default, 1e-9, is too coarse here).
SMALL_MATRIX_VALUE = 1e-12
#: Least time between two calls of a run's ``poll`` from HiGHS's callbacks, seconds.
POLL_SECONDS = 0.2


class LPError(RuntimeError):
    """An LP could not be solved to optimality, or is too big to build."""


@dataclass(frozen=True)
class HighsResult:
    """Solution and statistics of one HiGHS run."""

    x: np.ndarray
    row_activity: np.ndarray
    status: str
    objective: float
    iterations: int
    seconds: float
    max_primal_infeasibility: float


def highs_version() -> str:
    """The HiGHS version string (without printing HiGHS's banner).

    Returns
    -------
    str
        e.g. ``"1.11.0"``.
    """
    h = _HighsCore()
    h.setOptionValue("output_flag", False)
    return str(h.version())


def _finite_array(name: str, a: np.ndarray, length: int, allow_inf: bool) -> np.ndarray:
    out = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
    if out.shape != (length,):
        raise ValueError(f"malformed LP: {name} has {out.size} entries, expected {length}")
    bad = np.isnan(out) if allow_inf else ~np.isfinite(out)
    if bad.any():
        raise ValueError(f"malformed LP: {name} has {int(bad.sum())} non-finite entries")
    return out


class _Interrupt:
    """HiGHS callback: calls ``poll`` now and then; an exception from it stops the run."""

    def __init__(self, poll: Callable[[], None]):
        self.poll = poll
        self.error: BaseException | None = None
        self._last = -np.inf

    def __call__(self, kind, message, data_out, data_in, user_data) -> None:
        if self.error is not None:
            data_in.user_interrupt = True
            return
        now = time.perf_counter()
        if now - self._last < POLL_SECONDS:
            return
        self._last = now
        try:
            self.poll()
        except BaseException as exc:  # noqa: BLE001 - re-raised after HiGHS returns
            self.error = exc
            data_in.user_interrupt = True


class HighsModel:
    """An LP held by one HiGHS instance: ``min/max cost.x  s.t.  row_lower <= A x <= row_upper``.

    Parameters
    ----------
    cost : numpy.ndarray
        Objective coefficients, one per column.
    matrix : scipy.sparse.csr_matrix
        The constraint matrix A (rows x columns).
    row_lower, row_upper : numpy.ndarray
        Row bounds (``-inf``/``inf`` allowed).
    col_lower, col_upper : numpy.ndarray or None
        Column bounds (default: free columns).
    maximise : bool
        Maximise instead of minimise.
    time_limit : float
        Seconds per :meth:`solve`.
    solver : str
        HiGHS's ``solver`` option (``"simplex"``, ``"ipm"``, ...).
    label : str
        Name of the LP in error messages.
    tolerance : float
        Primal and dual feasibility tolerance.

    Notes
    -----
    :meth:`solve` may be called again with new row bounds (matrix and cost unchanged): HiGHS
    then starts from the previous optimal basis, which stays dual feasible, so a sequence of
    LPs that differ only in their right-hand sides (the RBF stages) costs a few dual simplex
    iterations each.
    """

    def __init__(
        self,
        cost: np.ndarray,
        matrix: sp.csr_matrix,
        row_lower: np.ndarray,
        row_upper: np.ndarray,
        col_lower: np.ndarray | None = None,
        col_upper: np.ndarray | None = None,
        maximise: bool = False,
        time_limit: float = 600.0,
        solver: str = "simplex",
        label: str = "LP",
        tolerance: float = FEASIBILITY_TOL,
    ) -> None:
        a = sp.csr_matrix(matrix)
        if a.nnz >= 2**31 or max(a.shape) >= 2**31:
            raise LPError(f"{label} is too big for HiGHS's 32-bit indices ({a.nnz:,} nonzeros)")
        self.n_row, self.n_col = a.shape
        self.nnz = int(a.nnz)
        self.label = label
        cost = _finite_array("cost", cost, self.n_col, allow_inf=False)
        inf = HIGHS_INF
        cl = np.full(self.n_col, -inf) if col_lower is None else _finite_array(
            "col_lower", col_lower, self.n_col, allow_inf=True)
        cu = np.full(self.n_col, inf) if col_upper is None else _finite_array(
            "col_upper", col_upper, self.n_col, allow_inf=True)
        lo, hi = self._row_bounds(row_lower, row_upper)
        if not np.all(np.isfinite(a.data)):
            raise ValueError(f"malformed LP: the constraint matrix of {label} has non-finite "
                             "entries")
        if np.any(cl > cu):
            raise ValueError(f"malformed LP: {label} has a column lower bound above its upper "
                             "bound")
        if not time_limit >= 0:
            raise ValueError(f"time_limit must be non-negative, got {time_limit}")
        self.time_limit = float(time_limit)

        lp = highspy.HighsLp()
        lp.num_col_ = self.n_col
        lp.num_row_ = self.n_row
        lp.col_cost_ = cost
        lp.col_lower_ = cl
        lp.col_upper_ = cu
        lp.row_lower_ = lo
        lp.row_upper_ = hi
        lp.sense_ = highspy.ObjSense.kMaximize if maximise else highspy.ObjSense.kMinimize
        lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
        lp.a_matrix_.num_col_ = self.n_col
        lp.a_matrix_.num_row_ = self.n_row
        lp.a_matrix_.start_ = a.indptr.astype(np.int32, copy=False)
        lp.a_matrix_.index_ = a.indices.astype(np.int32, copy=False)
        lp.a_matrix_.value_ = a.data.astype(np.float64, copy=False)

        h = _HighsCore()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("solver", solver)
        h.setOptionValue("presolve", "on")
        h.setOptionValue("primal_feasibility_tolerance", float(tolerance))
        h.setOptionValue("dual_feasibility_tolerance", float(tolerance))
        # a warning (not an error) is how HiGHS reports that it dropped entries below
        # small_matrix_value; those change no value by more than 1e-12 per unit coefficient
        h.setOptionValue("small_matrix_value", SMALL_MATRIX_VALUE)
        if h.passModel(lp) == highspy.HighsStatus.kError:
            raise ValueError(f"malformed LP: HiGHS rejected the model of {label}")
        self._highs = h

    def _row_bounds(self, row_lower, row_upper) -> tuple[np.ndarray, np.ndarray]:
        lo = _finite_array("row_lower", row_lower, self.n_row, allow_inf=True)
        hi = _finite_array("row_upper", row_upper, self.n_row, allow_inf=True)
        if np.any(lo > hi):
            raise ValueError(f"malformed LP: {self.label} has a row lower bound above its "
                             "upper bound")
        return lo, hi

    def solve(
        self, row_lower: np.ndarray | None = None, row_upper: np.ndarray | None = None,
        label: str | None = None, poll: Callable[[], None] | None = None,
    ) -> HighsResult:
        """Run HiGHS (after replacing the row bounds, if given) and return the optimum.

        Parameters
        ----------
        row_lower, row_upper : numpy.ndarray or None
            New row bounds (both or either; None keeps the current ones).
        label : str or None
            Name of this run in error messages (default: the model's label).
        poll : callable or None
            Called during the run (module docstring); what it raises interrupts HiGHS and
            propagates from here.

        Returns
        -------
        HighsResult
            The optimal solution, row activities, status name and statistics.
        """
        h = self._highs
        label = label or self.label
        if row_lower is not None or row_upper is not None:
            lo, hi = self._row_bounds(row_lower, row_upper)
            h.changeRowsBounds(self.n_row, np.arange(self.n_row, dtype=np.int32), lo, hi)
        # HiGHS's time limit counts the instance's total run time; allow this run its own
        h.setOptionValue("time_limit", float(h.getRunTime()) + self.time_limit)
        interrupt = _Interrupt(poll) if poll is not None else None
        if interrupt is not None:
            h.setCallback(interrupt, None)
            h.startCallback(highspy.cb.HighsCallbackType.kCallbackSimplexInterrupt)
            h.startCallback(highspy.cb.HighsCallbackType.kCallbackIpmInterrupt)
        t0 = time.perf_counter()
        try:
            h.run()
        finally:
            if interrupt is not None:
                h.stopCallback(highspy.cb.HighsCallbackType.kCallbackSimplexInterrupt)
                h.stopCallback(highspy.cb.HighsCallbackType.kCallbackIpmInterrupt)
        seconds = time.perf_counter() - t0
        if interrupt is not None and interrupt.error is not None:
            raise interrupt.error
        status = h.getModelStatus()
        name = h.modelStatusToString(status)
        if status != highspy.HighsModelStatus.kOptimal:
            raise LPError(
                f"HiGHS did not solve {label} to optimality: model status {name!r} after "
                f"{seconds:.2f} s ({self.n_row} rows, {self.n_col} columns, {self.nnz} "
                f"nonzeros, time limit {self.time_limit:g} s)"
            )
        info = h.getInfo()
        sol = h.getSolution()
        iterations = int(info.simplex_iteration_count) + max(0, int(info.ipm_iteration_count))
        return HighsResult(
            x=np.asarray(sol.col_value, float),
            row_activity=np.asarray(sol.row_value, float),
            status=name,
            objective=float(info.objective_function_value),
            iterations=iterations,
            seconds=seconds,
            max_primal_infeasibility=float(max(0.0, info.max_primal_infeasibility)),
        )


def highs_solve(
    cost: np.ndarray,
    matrix: sp.csr_matrix,
    row_lower: np.ndarray,
    row_upper: np.ndarray,
    col_lower: np.ndarray | None = None,
    col_upper: np.ndarray | None = None,
    maximise: bool = False,
    time_limit: float = 600.0,
    solver: str = "simplex",
    label: str = "LP",
    tolerance: float = FEASIBILITY_TOL,
    poll: Callable[[], None] | None = None,
) -> HighsResult:
    """Solve one LP by HiGHS (:class:`HighsModel`); :class:`LPError` unless optimal.

    Parameters
    ----------
    cost, matrix, row_lower, row_upper, col_lower, col_upper, maximise, time_limit, solver, \
label, tolerance
        As for :class:`HighsModel`.
    poll : callable or None
        As for :meth:`HighsModel.solve`.

    Returns
    -------
    HighsResult
        The optimum.
    """
    return HighsModel(cost, matrix, row_lower, row_upper, col_lower, col_upper, maximise,
                      time_limit, solver, label, tolerance).solve(poll=poll)
