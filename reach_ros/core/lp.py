"""The six problems as linear programs solved by HiGHS (paper section 3.2 and Theorem 2).

Schmid & Lygeros, "Probabilistic Reachability and Invariance Computation of Stochastic Systems
using Linear Programming", show that the value functions of the DP recursions are the optimum
of linear programs: for a max-problem

    min  sum_k  integral c(dx) V_k(x)
    s.t. V_k(x) >= integral V_{k+1}(x') T(dx' | x, u)     for all x in A, u in U,  V_N fixed,

and for a min-problem the same with ``max`` and the inequality reversed. With the gridding
approximation (paper section 4.1) the integrals become the kernel matrices, and with a weight
``c > 0`` on every cell whose value is free the LP optimum equals the DP solution (the paper's
theorem; :mod:`test.test_lp` checks it to 1e-7 for all six problems).

Cells whose value is fixed are constants, not variables: in the notation of
:mod:`reach_ros.core.problems`, V_k = 1 on ``ones``, 0 outside ``ones | cont``, and only the
``cont`` cells carry variables. The constraint of cell x and action u is therefore

    V_k(x) - sum_{x' in cont} T(x' | x, u) V_{k+1}(x')  >=  T(ones | x, u)

(reversed for the min-problems). For reach-avoid this is the paper's reach-avoid LP: the
target mass T(T | x, u) enters the right-hand side. The reach problems are solved directly in
this form (cont = not T, ones = T); the duality theorem (reach = 1 - invariance of the
complement) is checked numerically in the tests, not used.

Two variants:

* **stage-wise** (``joint=False``, method ``"lp"``): one LP per stage k = N-1..0, given the
  solved V_{k+1}; variables V_k on the cont cells, one row per (action, cell).
* **joint** (``joint=True``, method ``"lp-joint"``): all stages in one LP, variables V_0..V_{N-1}
  on the cont cells (V_N = 1_final is fixed), one row per (stage, action, cell). Its size is
  estimated before anything is built (:func:`estimate_joint_size`); an LP over
  ``max_nonzeros`` or over the memory the machine has free is refused with :class:`LPError`.

Constraint matrices are assembled vectorised from the stacked CSR kernel (no Python loop over
rows, cells or stages) and passed to HiGHS in one ``passModel`` call. HiGHS runs its dual
simplex after presolve with feasibility tolerances of 1e-10 (so the values agree with the DP
to far better than 1e-7); any model status other than optimal raises :class:`LPError`.

The policy is read from the tight constraints: the Q-function of stage k is the constraint's
kernel term (row activity), and an action is tight where its Q attains V_k within ``tie_tol``.
Among the tight actions :func:`reach_ros.core.dp.select_policy` applies the DP's tie-breaking
rule, so LP and DP policies agree wherever the DP's choice is not a numerical tie. ``tie_tol``
defaults to 1e-9, above the LP's solution accuracy, so that actions the DP finds exactly tied
are also tied here.

Values are clipped to [0, 1] after each solve only to remove solver round-off (the amount is
recorded as ``metadata["solver"]["max_clip"]``), as the DP clips its FFT round-off.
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

from .dp import select_policy
from .kernel import Kernel
from .problems import Problem
from .tables import ValueTable, base_metadata

ProgressFn = Callable[[int, int], None]

#: HiGHS feasibility tolerances; the default 1e-7 leaves joint-LP values ~3e-7 off the DP.
FEASIBILITY_TOL = 1e-10
#: Matrix entries below this are dropped by HiGHS (its default, 1e-9, is too coarse here).
SMALL_MATRIX_VALUE = 1e-12
#: Peak memory of the joint LP is planned as BYTES_PER_NONZERO per constraint nonzero plus
#: BYTES_PER_ROW per row and column (scipy assembly, HiGHS's row- and column-wise copies,
#: presolve, basis). Fitted to the peak RSS of paper-room joint LPs (0.2 to 12 million
#: nonzeros) and rounded up by about 25 %.
BYTES_PER_NONZERO = 150
BYTES_PER_ROW = 1500
#: Fraction of the currently available memory a joint LP may plan to use.
MEMORY_FRACTION = 0.7
#: Tolerance of the kernel checks (row sums at most one, entries non-negative).
KERNEL_TOL = 1e-9


class LPError(RuntimeError):
    """An LP could not be solved to optimality, is too big, or its input is malformed."""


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
    """The HiGHS version string (without printing HiGHS's banner)."""
    h = _HighsCore()
    h.setOptionValue("output_flag", False)
    return str(h.version())


def _finite_array(name: str, a: np.ndarray, length: int, allow_inf: bool) -> np.ndarray:
    out = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
    if out.shape != (length,):
        raise LPError(f"malformed LP: {name} has {out.size} entries, expected {length}")
    bad = np.isnan(out) if allow_inf else ~np.isfinite(out)
    if bad.any():
        raise LPError(f"malformed LP: {name} has {int(bad.sum())} non-finite entries")
    return out


class HighsModel:
    """An LP held by one HiGHS instance: ``min/max cost.x  s.t.  row_lower <= A x <= row_upper``.

    The sparse matrix is handed over row-wise in one ``passModel`` call. :meth:`solve` runs
    HiGHS and may be called again with new row bounds (the matrix and cost unchanged): HiGHS
    then starts from the previous optimal basis, which stays dual feasible, so a sequence of
    LPs that differ only in their right-hand sides (the RBF stages) costs a few dual simplex
    iterations each. Malformed input (shapes, NaN, inverted bounds) and every model status
    other than optimal (infeasible, unbounded, time or iteration limit, solver error) raise
    :class:`LPError` naming the status.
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
        inf = highspy.kHighsInf
        cl = np.full(self.n_col, -inf) if col_lower is None else _finite_array(
            "col_lower", col_lower, self.n_col, allow_inf=True)
        cu = np.full(self.n_col, inf) if col_upper is None else _finite_array(
            "col_upper", col_upper, self.n_col, allow_inf=True)
        lo, hi = self._row_bounds(row_lower, row_upper)
        if not np.all(np.isfinite(a.data)):
            raise LPError(f"malformed LP: the constraint matrix of {label} has non-finite entries")
        if np.any(cl > cu):
            raise LPError(f"malformed LP: {label} has a column lower bound above its upper bound")
        if not time_limit >= 0:
            raise LPError(f"time_limit must be non-negative, got {time_limit}")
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
            raise LPError(f"malformed LP: HiGHS rejected the model of {label}")
        self._highs = h

    def _row_bounds(self, row_lower, row_upper) -> tuple[np.ndarray, np.ndarray]:
        lo = _finite_array("row_lower", row_lower, self.n_row, allow_inf=True)
        hi = _finite_array("row_upper", row_upper, self.n_row, allow_inf=True)
        if np.any(lo > hi):
            raise LPError(f"malformed LP: {self.label} has a row lower bound above its upper bound")
        return lo, hi

    def solve(
        self, row_lower: np.ndarray | None = None, row_upper: np.ndarray | None = None,
        label: str | None = None,
    ) -> HighsResult:
        """Run HiGHS (after replacing the row bounds, if given) and return the optimum."""
        h = self._highs
        label = label or self.label
        if row_lower is not None or row_upper is not None:
            lo, hi = self._row_bounds(row_lower, row_upper)
            h.changeRowsBounds(self.n_row, np.arange(self.n_row, dtype=np.int32), lo, hi)
        # HiGHS's time limit counts the instance's total run time; allow this run its own
        h.setOptionValue("time_limit", float(h.getRunTime()) + self.time_limit)
        t0 = time.perf_counter()
        h.run()
        seconds = time.perf_counter() - t0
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
) -> HighsResult:
    """Solve one LP by HiGHS (see :class:`HighsModel`); :class:`LPError` unless optimal."""
    return HighsModel(cost, matrix, row_lower, row_upper, col_lower, col_upper, maximise,
                      time_limit, solver, label, tolerance).solve()


# -- assembling the gridded LPs --------------------------------------------------------------


@dataclass
class _GriddedLP:
    """The kernel restricted to the problem's free cells, shared by both LP variants."""

    prob: Problem
    shape: tuple[int, ...]
    n_actions: int
    final: np.ndarray  # flat float, V_N
    ones: np.ndarray  # flat bool
    cont: np.ndarray  # flat bool
    idx: np.ndarray  # flat indices of the cont cells (the variables of one stage)
    rows: sp.csr_matrix  # (m * nc, n): kernel rows of the cont cells, action-major
    weights: np.ndarray  # c on the cont cells

    @property
    def nc(self) -> int:
        return len(self.idx)

    def q_full(self, v_next: np.ndarray) -> np.ndarray:
        """Q_k(a, x) = sum_x' T(x' | x, a) V_{k+1}(x') on the cont cells, shape (m, nc)."""
        return (self.rows @ v_next).reshape(self.n_actions, self.nc)

    def value(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Flat V_k from the stage's variables (clipped to [0, 1]) and the clip amount."""
        clipped = np.clip(x, 0.0, 1.0)
        v = self.ones.astype(float)
        v[self.idx] = clipped
        return v, float(np.max(np.abs(clipped - x), initial=0.0))

    def expand_q(self, qc: np.ndarray) -> np.ndarray:
        """(m, nc) Q on the cont cells to (m, *shape) with zeros elsewhere."""
        q = np.zeros((self.n_actions, int(np.prod(self.shape))))
        q[:, self.idx] = qc
        return q.reshape((self.n_actions, *self.shape))


def _check_kernel(kernel: Kernel) -> sp.csr_matrix:
    n = kernel.grid.n_cells
    mats = kernel.matrices()
    if len(mats) != kernel.n_actions or kernel.n_actions < 1:
        raise LPError(
            f"malformed kernel: {len(mats)} matrices for {kernel.n_actions} actions"
        )
    for a, m in enumerate(mats):
        if m.shape != (n, n):
            raise LPError(f"malformed kernel: matrix {a} has shape {m.shape}, expected {(n, n)}")
    stacked = sp.csr_matrix(kernel.stacked())
    data = stacked.data
    if not np.all(np.isfinite(data)):
        raise LPError("malformed kernel: transition probabilities contain NaN or infinity")
    if data.size and data.min() < -KERNEL_TOL:
        raise LPError(f"malformed kernel: negative transition probability {data.min():g}")
    sums = np.asarray(stacked.sum(axis=1)).reshape(-1)
    if sums.size and sums.max() > 1.0 + KERNEL_TOL:
        worst = int(sums.argmax())
        raise LPError(
            f"malformed kernel: row {worst % n} of action {worst // n} sums to {sums.max():.6g} "
            "> 1 (a stochastic kernel's rows sum to at most one)"
        )
    return stacked


def _weights(weights, kernel: Kernel, cont: np.ndarray) -> np.ndarray:
    grid = kernel.grid
    if isinstance(weights, str):
        if weights == "uniform":
            c = np.ones(grid.n_cells)
        elif weights == "cell_area":
            c = np.full(grid.n_cells, grid.cell_volume)
        else:
            raise LPError(
                f"unknown LP weights {weights!r}; expected 'uniform', 'cell_area' or an array"
            )
    else:
        c = np.asarray(weights, float)
        if c.size != grid.n_cells:
            raise LPError(
                f"LP weights have {c.size} entries ({c.shape}); the grid has {grid.shape}"
            )
        c = c.reshape(-1)
    c_free = c[cont]
    if not np.all(np.isfinite(c_free)) or (c_free.size and c_free.min() <= 0):
        raise LPError(
            "LP weights c must be finite and positive on every cell whose value is free (the "
            "paper's theorem needs c > 0 there)"
        )
    return c_free


def _assemble(problem, kernel, safe_mask, target_mask, weights) -> _GriddedLP:
    prob = problem if isinstance(problem, Problem) else Problem(problem)
    shape = kernel.grid.shape
    try:
        safe = np.asarray(safe_mask, bool).reshape(shape)
        target = np.asarray(target_mask, bool).reshape(shape)
    except ValueError as exc:
        raise LPError(f"masks do not match the kernel's grid {shape}: {exc}") from None
    final, ones, cont = (s.reshape(-1) for s in prob.sets(safe, target))
    stacked = _check_kernel(kernel)
    n = kernel.grid.n_cells
    m = kernel.n_actions
    idx = np.flatnonzero(cont)
    sel = (np.arange(m)[:, None] * n + idx[None, :]).reshape(-1)
    rows = stacked[sel]
    c = _weights(weights, kernel, cont)
    return _GriddedLP(prob, shape, m, final.astype(float), ones, cont, idx, rows, c)


def estimate_joint_size(
    problem, kernel: Kernel, safe_mask: np.ndarray, target_mask: np.ndarray, horizon: int
) -> dict:
    """Rows, columns, nonzeros and planned peak memory (bytes) of the joint LP, unbuilt.

    The nonzeros are counted from the CSR kernel: one identity entry per row plus, for every
    stage but the last, the kernel entries that lead into free (cont) cells.
    """
    prob = problem if isinstance(problem, Problem) else Problem(problem)
    shape = kernel.grid.shape
    _, _, cont = prob.sets(np.asarray(safe_mask, bool).reshape(shape),
                           np.asarray(target_mask, bool).reshape(shape))
    cont = cont.reshape(-1)
    n = kernel.grid.n_cells
    m = kernel.n_actions
    nc = int(cont.sum())
    stacked = sp.csr_matrix(kernel.stacked())
    idx = np.flatnonzero(cont)
    sel = (np.arange(m)[:, None] * n + idx[None, :]).reshape(-1)
    # kernel entries of the cont rows that lead into cont columns (one stage's coupling)
    coupling = int(np.count_nonzero(cont[stacked[sel].indices]))
    rows = horizon * m * nc
    cols = horizon * nc
    nnz = rows + max(0, horizon - 1) * coupling
    return {
        "rows": int(rows),
        "cols": int(cols),
        "nonzeros": int(nnz),
        "bytes": int(nnz * BYTES_PER_NONZERO + (rows + cols) * BYTES_PER_ROW),
    }


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``), or None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _check_joint_size(size: dict, max_nonzeros: int) -> None:
    desc = (
        f"the joint LP would have {size['rows']:,} rows, {size['cols']:,} columns and "
        f"{size['nonzeros']:,} nonzeros (about {size['bytes'] / 2**30:.1f} GiB to build and "
        "solve)"
    )
    if size["nonzeros"] > max_nonzeros:
        raise LPError(
            f"refusing the joint LP: {desc}, over lp.max_nonzeros = {max_nonzeros:,}; use the "
            "stage-wise LP (method 'lp'), a coarser grid or a shorter horizon"
        )
    avail = available_memory()
    if avail is not None and size["bytes"] > MEMORY_FRACTION * avail:
        raise LPError(
            f"refusing the joint LP: {desc}, more than {MEMORY_FRACTION:.0%} of the "
            f"{avail / 2**30:.1f} GiB of memory available; use the stage-wise LP (method "
            "'lp'), a coarser grid or a shorter horizon"
        )


def _stage_matrix(m: int, nc: int) -> sp.csr_matrix:
    """Rows (a, x) -> V_k(x): the identity stacked once per action."""
    return sp.csr_matrix(
        (np.ones(m * nc), np.tile(np.arange(nc, dtype=np.int32), m),
         np.arange(m * nc + 1, dtype=np.int32)),
        shape=(m * nc, nc),
    )


def _bounds(rhs: np.ndarray, maximise: bool) -> tuple[np.ndarray, np.ndarray]:
    """``>= rhs`` for max-problems (the LP minimises), ``<= rhs`` for min-problems."""
    inf = np.full(rhs.shape, highspy.kHighsInf)
    return (rhs, inf) if maximise else (-inf, rhs)


def _solve_stagewise(g: _GriddedLP, horizon: int, time_limit: float,
                     progress: ProgressFn | None):
    n_stage = horizon
    values = np.empty((horizon + 1, g.final.size))
    values[horizon] = g.final
    qs: list[np.ndarray | None] = [None] * horizon
    stats = []
    max_clip = 0.0
    a_stage = _stage_matrix(g.n_actions, g.nc)
    for k in range(horizon - 1, -1, -1):
        qc = g.q_full(values[k + 1])
        lo, hi = _bounds(qc.reshape(-1), g.prob.maximise)
        res = highs_solve(g.weights, a_stage, lo, hi, maximise=not g.prob.maximise,
                          time_limit=time_limit, label=f"the stage-{k} LP")
        values[k], clip = g.value(res.x)
        max_clip = max(max_clip, clip)
        qs[k] = qc
        stats.append((k, res))
        if progress is not None:
            progress(horizon - k, n_stage)
    return values, qs, stats, max_clip


def _solve_joint(g: _GriddedLP, horizon: int, time_limit: float, max_nonzeros: int,
                 kernel: Kernel, safe_mask, target_mask, progress: ProgressFn | None):
    size = estimate_joint_size(g.prob, kernel, safe_mask, target_mask, horizon)
    _check_joint_size(size, max_nonzeros)
    m, nc, n_stage = g.n_actions, g.nc, horizon
    coupling = g.rows[:, g.idx]  # (m * nc, nc): kernel into cont cells
    diag = sp.kron(sp.identity(n_stage, format="csr"), _stage_matrix(m, nc), format="csr")
    upper = sp.kron(sp.eye(n_stage, n_stage, k=1, format="csr"), coupling, format="csr")
    matrix = (diag - upper).tocsr()
    size["built_nonzeros"] = int(matrix.nnz)
    # right-hand sides: the kernel mass into `ones` (target) for k < N-1, E[V_N] for k = N-1
    rhs_ones = g.q_full(g.ones.astype(float)).reshape(-1)
    rhs_last = g.q_full(g.final).reshape(-1)
    rhs = np.concatenate([np.tile(rhs_ones, n_stage - 1), rhs_last])
    lo, hi = _bounds(rhs, g.prob.maximise)
    res = highs_solve(np.tile(g.weights, n_stage), matrix, lo, hi,
                      maximise=not g.prob.maximise, time_limit=time_limit,
                      label=f"the joint LP over {horizon} stages")
    del matrix, diag, upper
    values = np.empty((horizon + 1, g.final.size))
    values[horizon] = g.final
    max_clip = 0.0
    xs = res.x.reshape(n_stage, nc)
    for k in range(horizon):
        values[k], clip = g.value(xs[k])
        max_clip = max(max_clip, clip)
    # Q from the tight constraints: row activity = V_k(x) - (coupling term), so the kernel
    # term is Q_k(a, x) = rhs - activity + V_k(x)
    act = res.row_activity.reshape(n_stage, m, nc)
    qs: list[np.ndarray | None] = []
    for k in range(horizon):
        qs.append(rhs.reshape(n_stage, m, nc)[k] - act[k] + xs[k][None, :])
        if progress is not None:
            progress(k + 1, n_stage)
    return values, qs, [(0, res)], max_clip, size


def solve_lp(
    problem: str | Problem,
    kernel: Kernel,
    safe_mask: np.ndarray,
    target_mask: np.ndarray,
    horizon: int,
    actions: np.ndarray | None = None,
    metadata: dict | None = None,
    joint: bool = False,
    weights: str | np.ndarray = "uniform",
    max_nonzeros: int = 60_000_000,
    time_limit: float = 600.0,
    progress: ProgressFn | None = None,
    tie_tol: float = 1e-9,
) -> ValueTable:
    """V_0..V_N and mu_0..mu_{N-1} as the optimum of the paper's LP (stage-wise or joint).

    ``weights`` is the measure c: ``"uniform"`` (1 per cell), ``"cell_area"`` (the cell
    volume, i.e. the Lebesgue integral of the piecewise-constant V) or an array over the grid
    that is positive on every free cell. ``time_limit`` bounds each HiGHS run (seconds);
    ``tie_tol`` is the slack under which a constraint counts as tight when the policy is read
    (see the module docstring). Raises :class:`LPError` for malformed input, a joint LP too
    big for ``max_nonzeros`` or the machine, and any non-optimal solver status.
    """
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 0:
        raise LPError(f"horizon must be a non-negative integer, got {horizon!r}")
    horizon = int(horizon)
    g = _assemble(problem, kernel, safe_mask, target_mask, weights)
    t0 = time.perf_counter()
    size = None
    if horizon == 0 or g.nc == 0:
        values = np.tile(g.final, (horizon + 1, 1))
        values[:horizon] = g.ones.astype(float)
        qs = [np.zeros((g.n_actions, g.nc)) for _ in range(horizon)]
        stats, max_clip = [], 0.0
        if progress is not None and horizon:
            progress(horizon, horizon)
    elif joint:
        values, qs, stats, max_clip, size = _solve_joint(
            g, horizon, time_limit, max_nonzeros, kernel, safe_mask, target_mask, progress)
    else:
        values, qs, stats, max_clip = _solve_stagewise(g, horizon, time_limit, progress)

    cont = g.cont.reshape(g.shape)
    maximise = g.prob.maximise
    policy = np.full((horizon, *g.shape), -1, np.int16)
    for k in range(horizon):
        q_further = qs[k - 1] if k > 0 else g.q_full(values[0])
        policy[k] = select_policy(g.expand_q(qs[k]), g.expand_q(q_further), cont, maximise,
                                  tie_tol)

    grid = kernel.grid
    if actions is None:
        actions = np.arange(kernel.n_actions, dtype=float)[:, None]
    method = "lp-joint" if joint else "lp"
    meta = base_metadata(grid, g.prob.name, horizon, method=method)
    meta["kernel"] = kernel.to_dict()
    meta.update(metadata or {})
    meta["method"] = method
    solver = {
        "name": "highs",
        "version": highs_version(),
        "algorithm": "dual simplex after presolve",
        "feasibility_tolerance": FEASIBILITY_TOL,
        "weights": weights if isinstance(weights, str) else "array",
        "lps": len(stats),
        "status": "Optimal" if stats else "nothing to solve (no free cells or N = 0)",
        "objective": float(sum(r.objective for _, r in stats)),
        "iterations": int(sum(r.iterations for _, r in stats)),
        "seconds": float(sum(r.seconds for _, r in stats)),
        "wall_seconds": time.perf_counter() - t0,
        "max_primal_infeasibility": float(max((r.max_primal_infeasibility for _, r in stats),
                                              default=0.0)),
        "max_clip": max_clip,
        "variables_per_stage": int(g.nc),
        "rows_per_stage": int(g.nc * g.n_actions),
        "tie_tol": tie_tol,
    }
    if joint and size is not None:
        solver.update(rows=size["rows"], cols=size["cols"], nonzeros=size["nonzeros"],
                      built_nonzeros=size["built_nonzeros"])
    if not joint and stats:
        order = sorted(stats, key=lambda s: s[0])
        solver["stages"] = {
            "k": [k for k, _ in order],
            "objective": [r.objective for _, r in order],
            "iterations": [r.iterations for _, r in order],
            "seconds": [round(r.seconds, 6) for _, r in order],
        }
    meta["solver"] = solver
    shape = g.shape
    return ValueTable(values.reshape((horizon + 1, *shape)), policy, np.asarray(actions, float),
                      np.asarray(safe_mask, bool).reshape(shape),
                      np.asarray(target_mask, bool).reshape(shape), meta)
