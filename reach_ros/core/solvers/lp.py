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
The policy is then extracted by :func:`.policy.extract_policies`, the same rule
(with the same "sooner" and "further" tie-breaks) as the DP's, so LP and DP policies agree
wherever their values agree to ``tie_tol``. ``tie_tol`` defaults to 1e-9, above the LP's
solution accuracy, so that actions the DP finds exactly tied are also tied here.

HiGHS itself lives in :mod:`reach_ros.core.solvers.highs`; ``LPError`` is re-exported here.

Values are clipped to [0, 1] after each solve only to remove solver round-off (the amount is
recorded as ``metadata["solver"]["max_clip"]``), as the DP clips its FFT round-off.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..kernels import Kernel, validate_kernel
from ..problems import Problem
from ..resources import available_memory
from ..tables import ValueTable, base_metadata
from .highs import FEASIBILITY_TOL, HIGHS_INF, HighsResult, LPError, highs_solve, highs_version
from .instance import ProblemInstance, Progress
from .policy import extract_policies
from .settings import resolve_settings

__all__ = [
    "LPError",
    "LPSettings",
    "estimate_joint_size",
    "solve_lp",
]


#: Peak memory of the joint LP is planned as BYTES_PER_NONZERO per constraint nonzero plus
#: BYTES_PER_ROW per row and column (scipy assembly, HiGHS's row- and column-wise copies,
#: presolve, basis). Fitted to the peak RSS of paper-room joint LPs (0.2 to 12 million
#: nonzeros) and rounded up by about 25 %.
BYTES_PER_NONZERO = 150
BYTES_PER_ROW = 1500
#: Fraction of the currently available memory a joint LP may plan to use.
MEMORY_FRACTION = 0.7
WEIGHTS = ("uniform", "cell_area")


@dataclass(frozen=True)
class LPSettings:
    """How :func:`solve_lp` solves (built once from the parameters in ``reach_ros.model``).

    Parameters
    ----------
    joint : bool
        All stages in one LP (method ``"lp-joint"``) instead of one LP per stage (``"lp"``).
    weights : str or numpy.ndarray
        The measure c: ``"uniform"`` (1 per cell), ``"cell_area"`` (the cell volume, the
        Lebesgue integral of the piecewise-constant V) or an array over the grid that is
        positive on every free cell.
    max_nonzeros : int
        A joint LP with more constraint nonzeros is refused before it is built.
    time_limit : float
        Seconds per HiGHS run.
    tie_tol : float
        Slack under which a constraint counts as tight when the policy is read (above the
        LP's solution accuracy, so that actions the DP finds exactly tied are tied here too).
    """

    joint: bool = False
    weights: str | np.ndarray = "uniform"
    max_nonzeros: int = 60_000_000
    time_limit: float = 600.0
    tie_tol: float = 1e-9

    @property
    def method(self) -> str:
        """``"lp-joint"`` or ``"lp"``."""
        return "lp-joint" if self.joint else "lp"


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


def _weights(weights, kernel: Kernel, cont: np.ndarray) -> np.ndarray:
    grid = kernel.grid
    if isinstance(weights, str):
        if weights == "uniform":
            c = np.ones(grid.n_cells)
        elif weights == "cell_area":
            c = np.full(grid.n_cells, grid.cell_volume)
        else:
            raise ValueError(
                f"unknown LP weights {weights!r}; expected 'uniform', 'cell_area' or an array"
            )
    else:
        c = np.asarray(weights, float)
        if c.size != grid.n_cells:
            raise ValueError(
                f"LP weights have {c.size} entries ({c.shape}); the grid has {grid.shape}"
            )
        c = c.reshape(-1)
    c_free = c[cont]
    if not np.all(np.isfinite(c_free)) or (c_free.size and c_free.min() <= 0):
        raise ValueError(
            "LP weights c must be finite and positive on every cell whose value is free (the "
            "paper's theorem needs c > 0 there)"
        )
    return c_free


def _assemble(instance: ProblemInstance, weights) -> _GriddedLP:
    prob, kernel = instance.problem, instance.kernel
    shape = kernel.grid.shape
    final, ones, cont = (s.reshape(-1) for s in instance.sets())
    stacked = validate_kernel(kernel).stacked()
    n = kernel.grid.n_cells
    m = kernel.n_actions
    idx = np.flatnonzero(cont)
    sel = (np.arange(m)[:, None] * n + idx[None, :]).reshape(-1)
    rows = stacked[sel]
    c = _weights(weights, kernel, cont)
    return _GriddedLP(prob, shape, m, final.astype(float), ones, cont, idx, rows, c)


def estimate_joint_size(instance: ProblemInstance) -> dict:
    """Rows, columns, nonzeros and planned peak memory of the joint LP, before building it.

    The nonzeros are counted from the CSR kernel: one identity entry per row plus, for every
    stage but the last, the kernel entries that lead into free (cont) cells.

    Parameters
    ----------
    instance : ProblemInstance
        The problem, kernel, masks and horizon N.

    Returns
    -------
    dict
        ``rows``, ``cols``, ``nonzeros`` and ``bytes`` (the planned peak memory).
    """
    kernel, horizon = instance.kernel, instance.horizon
    cont = instance.sets()[2].reshape(-1)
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


def _joint_horizon_that_fits(size: dict, horizon: int, max_nonzeros: int,
                             avail: int | None) -> int:
    """The longest horizon whose joint LP stays within ``max_nonzeros`` and the memory check,
    scaling this horizon's estimate by stages (each adds one block of constraints)."""
    stages = max(horizon, 1)
    fits = int(max_nonzeros // max(size["nonzeros"] / stages, 1.0))
    if avail is not None:
        fits = min(fits, int(MEMORY_FRACTION * avail // max(size["bytes"] / stages, 1.0)))
    return fits


def _check_joint_size(size: dict, max_nonzeros: int, horizon: int) -> None:
    """Refuse a joint LP over ``lp.max_nonzeros`` or the memory, saying what would fit: the
    nonzeros grow about linearly with the horizon (one block of stage constraints per step), so
    the message names the longest horizon within the limit and the limit this one needs."""
    desc = (
        f"the joint LP would have {size['rows']:,} rows, {size['cols']:,} columns and "
        f"{size['nonzeros']:,} nonzeros (about {size['bytes'] / 2**30:.1f} GiB to build and "
        "solve)"
    )
    if size["nonzeros"] > max_nonzeros:
        fits = _joint_horizon_that_fits(size, horizon, max_nonzeros, available_memory())
        shorter = (f"a horizon of at most {fits} steps fits (--horizon {fits} on the command "
                   "line, or `horizon` in the parameters file), " if fits >= 1 else "")
        raise LPError(
            f"refusing the joint LP over {horizon} steps: {desc}, over lp.max_nonzeros = "
            f"{max_nonzeros:,}; {shorter}or raise lp.max_nonzeros to at least "
            f"{size['nonzeros']:,} (memory permitting), or use the stage-wise LP (method 'lp')"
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
    inf = np.full(rhs.shape, HIGHS_INF)
    return (rhs, inf) if maximise else (-inf, rhs)


def _solve_stagewise(g: _GriddedLP, horizon: int, time_limit: float,
                     progress: Progress | None):
    values = np.empty((horizon + 1, g.final.size))
    values[horizon] = g.final
    qs: list[np.ndarray] = [np.empty(0)] * horizon
    stats: list[tuple[int, HighsResult]] = []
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
            progress(horizon - k, horizon)
    return values, qs, stats, max_clip


def _solve_joint(
    g: _GriddedLP,
    instance: ProblemInstance,
    time_limit: float,
    max_nonzeros: int,
    progress: Progress | None,
):
    horizon = instance.horizon
    size = estimate_joint_size(instance)
    _check_joint_size(size, max_nonzeros, horizon)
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
    # no stage is done until HiGHS returns; polling progress(0, N) during the run lets a
    # caller cancel it (what progress raises interrupts HiGHS and propagates)
    poll = None if progress is None else (lambda: progress(0, n_stage))
    res = highs_solve(np.tile(g.weights, n_stage), matrix, lo, hi,
                      maximise=not g.prob.maximise, time_limit=time_limit,
                      label=f"the joint LP over {horizon} stages", poll=poll)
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
    qs = []
    for k in range(horizon):
        qs.append(rhs.reshape(n_stage, m, nc)[k] - act[k] + xs[k][None, :])
        if progress is not None:
            progress(k + 1, n_stage)
    return values, qs, [(0, res)], max_clip, size


def solve_lp(
    instance: ProblemInstance,
    settings: LPSettings | None = None,
    *,
    actions: np.ndarray | None = None,
    metadata: dict | None = None,
    progress: Progress | None = None,
    **overrides,
) -> ValueTable:
    """V_0..V_N and mu_0..mu_{N-1} as the optimum of the paper's LP (stage-wise or joint).

    Parameters
    ----------
    instance : ProblemInstance
        The problem, the kernel (validated first, as for every solver), the masks of A and T
        over the kernel's grid and the horizon N.
    settings : LPSettings or None
        How to solve (default :class:`LPSettings`).
    actions : numpy.ndarray or None
        The action list stored in the table (default: the action indices).
    metadata : dict or None
        Extra metadata merged into the table's.
    progress : callable or None
        ``progress(done, total)`` after each stage, and with ``done = 0`` while the joint LP
        runs; what it raises stops the solve (HiGHS is interrupted) and propagates.
    **overrides
        Fields of :class:`LPSettings` to replace, e.g. ``joint=True``.

    Returns
    -------
    ValueTable
        Values, policies (the rule of :mod:`reach_ros.core.solvers.policy`) and HiGHS statistics
        under ``metadata["solver"]``; method ``"lp"`` or ``"lp-joint"``.

    Raises
    ------
    ValueError
        Malformed input (problem, horizon, masks, weights; ``KernelError`` for the kernel).
    LPError
        A joint LP too big for ``max_nonzeros`` or the machine, or a non-optimal status.
    """
    cfg = resolve_settings(LPSettings, settings, overrides)
    prob, kernel, horizon = instance.problem, instance.kernel, instance.horizon
    g = _assemble(instance, cfg.weights)
    t0 = time.perf_counter()
    size = None
    if horizon == 0 or g.nc == 0:
        values = np.tile(g.final, (horizon + 1, 1))
        values[:horizon] = g.ones.astype(float)
        qs = [np.zeros((g.n_actions, g.nc)) for _ in range(horizon)]
        stats, max_clip = [], 0.0
        if progress is not None and horizon:
            progress(horizon, horizon)
    elif cfg.joint:
        values, qs, stats, max_clip, size = _solve_joint(
            g, instance, cfg.time_limit, cfg.max_nonzeros, progress)
    else:
        values, qs, stats, max_clip = _solve_stagewise(g, horizon, cfg.time_limit, progress)

    cont = g.cont.reshape(g.shape)
    q_before = g.expand_q(g.q_full(values[0])) if horizon else None
    policy = extract_policies([g.expand_q(q) for q in qs], q_before, cont, prob.maximise,
                              cfg.tie_tol)

    grid = kernel.grid
    if actions is None:
        actions = np.arange(kernel.n_actions, dtype=float)[:, None]
    meta = base_metadata(grid, prob.name, horizon, method=cfg.method)
    meta["kernel"] = kernel.to_dict()
    meta.update(metadata or {})
    meta["method"] = cfg.method
    meta["solver"] = _solver_metadata(cfg, g, stats, max_clip, size, time.perf_counter() - t0)
    shape = g.shape
    return ValueTable(values.reshape((horizon + 1, *shape)), policy, np.asarray(actions, float),
                      instance.safe_mask, instance.target_mask, meta)


def _solver_metadata(cfg: LPSettings, g: _GriddedLP, stats: list[tuple[int, HighsResult]],
                     max_clip: float, size: dict | None, wall: float) -> dict:
    """HiGHS's statistics of a gridded LP solve, as stored in ``metadata["solver"]``."""
    statuses = sorted({r.status for _, r in stats})
    solver = {
        "name": "highs",
        "version": highs_version(),
        "algorithm": "dual simplex after presolve",
        "feasibility_tolerance": FEASIBILITY_TOL,
        "weights": cfg.weights if isinstance(cfg.weights, str) else "array",
        "lps": len(stats),
        "status": ", ".join(statuses) if statuses else
        "nothing to solve (no free cells or N = 0)",
        "objective": float(sum(r.objective for _, r in stats)),
        "iterations": int(sum(r.iterations for _, r in stats)),
        "seconds": float(sum(r.seconds for _, r in stats)),
        "wall_seconds": wall,
        "max_primal_infeasibility": float(max((r.max_primal_infeasibility for _, r in stats),
                                              default=0.0)),
        "max_clip": max_clip,
        "variables_per_stage": int(g.nc),
        "rows_per_stage": int(g.nc * g.n_actions),
        "tie_tol": cfg.tie_tol,
    }
    if cfg.joint and size is not None:
        solver.update(rows=size["rows"], cols=size["cols"], nonzeros=size["nonzeros"],
                      built_nonzeros=size["built_nonzeros"])
    if not cfg.joint and stats:
        order = sorted(stats, key=lambda s: s[0])
        solver["stages"] = {
            "k": [k for k, _ in order],
            "objective": [r.objective for _, r in order],
            "iterations": [r.iterations for _, r in order],
            "seconds": [round(r.seconds, 6) for _, r in order],
        }
    return solver
