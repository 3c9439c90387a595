"""Cross-check of the gridded DP against the Storm probabilistic model checker (``bench`` extra).

The gridded system of Schmid & Lygeros (section 4.1: cells represented by their centres, the
kernel as one matrix per action) is a finite MDP. This module exports exactly that MDP, built
from *our* kernel matrices, to Storm (Hensel, Junges, Katoen, Quatmann, Volk: "The
probabilistic model checker Storm", STTT 2022) through stormpy, and checks the bounded
properties that correspond to the problems of docs/design.md, section 1:

================== ==========================================  ===========================
problem            Storm property (b = N - k steps remaining)  our value
================== ==========================================  ===========================
reach_avoid_max    ``Pmax=? [ "safe" U<=b "target" ]``          the result
reach_avoid_min    ``Pmin=? [ "safe" U<=b "target" ]``          the result
reach_max          ``Pmax=? [ F<=b "target" ]``                 the result
reach_min          ``Pmin=? [ F<=b "target" ]``                 the result
invariance_max     ``Pmin=? [ F<=b "unsafe" ]``                 1 - the result
invariance_min     ``Pmax=? [ F<=b "unsafe" ]``                 1 - the result
================== ==========================================  ===========================

Storm's step bounds count transitions, so a table of horizon N (V_0 = N steps to go) is Storm's
bound b = N, and in general V at horizon h is the property with b = h. stormpy 2.0's property
parser rejects a bounded globally (``G<=b``), hence invariance is checked through its dual,
P(stay in A for b steps) = 1 - P(reach the complement of A within b steps), with the opposite
optimisation direction (the paper's duality theorem on the same MDP).

The MDP: one state per cell (flat C-order over ``grid.shape``, the OccupancyGrid layout) plus
one absorbing **sink** state that receives the mass our kernels drop at the grid edge (a row of
``kernel.matrices()`` sums to less than one when samples leave the grid; leaving the grid is
leaving the safe set, docs/design.md, section 7). Every cell offers every action (one row per
action in its row
group, Storm's nondeterministic-choice layout); the sink has a single self-loop. Labels:
``safe`` = cells of A, ``target`` = cells of T, ``unsafe`` = cells outside A and the sink,
``init`` = every state (so that Storm reports a value for each).

stormpy is imported lazily; without it the functions raise :class:`StormUnavailable` naming the
install command. stormpy 2.0 moved the sparse builders from ``stormpy.storage`` to
``stormpy.datastructures`` (matrices, bit vectors) and ``stormpy.models`` (labelling,
components, models); this module uses the 2.x names.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np
import scipy.sparse as sp

from ..core.kernels import Kernel, SparseKernel
from ..core.problems import PROBLEMS, Problem
from ..core.solvers.dp import solve_dp
from ..core.solvers.instance import ProblemInstance

STORM_INSTALL_HINT = (
    "stormpy is not installed; install the optional 'bench' extra with "
    "pip install 'reach_ros[bench]' (or pip install stormpy==2.0.0)"
)

#: problems whose Storm property is the complement (1 - P[F<=b "unsafe"])
_COMPLEMENTED = frozenset({"invariance_max", "invariance_min"})


class StormUnavailable(ImportError):
    """stormpy (the Storm model checker's Python bindings) cannot be imported."""


def import_stormpy() -> ModuleType:
    """Import stormpy 2.x or raise :class:`StormUnavailable` with the install command."""
    try:
        import stormpy
        import stormpy.datastructures  # noqa: F401  (2.x layout)
        import stormpy.models  # noqa: F401
    except ImportError as exc:
        raise StormUnavailable(f"{STORM_INSTALL_HINT} ({exc})") from exc
    return stormpy


def stormpy_version() -> str:
    """The installed stormpy version, or raise :class:`StormUnavailable`."""
    return str(getattr(import_stormpy(), "__version__", "unknown"))


def property_for(problem: str | Problem, bound: int) -> tuple[str, bool]:
    """Storm property for ``problem`` with step bound ``bound``, and whether it is complemented.

    See the module docstring's table; for a complemented property our value is ``1 - result``.
    """
    prob = problem if isinstance(problem, Problem) else Problem(problem)
    b = int(bound)
    if b < 0:
        raise ValueError(f"a step bound must be non-negative, got {bound}")
    sense = "max" if prob.maximise else "min"
    if prob.kind == "reach_avoid":
        return f'P{sense}=? [ "safe" U<={b} "target" ]', False
    if prob.kind == "reach":
        return f'P{sense}=? [ F<={b} "target" ]', False
    dual = "min" if prob.maximise else "max"
    return f'P{dual}=? [ F<={b} "unsafe" ]', True


def mdp_matrix(kernel: Kernel) -> tuple[sp.csr_matrix, np.ndarray]:
    """The gridded MDP's transition matrix in Storm's row-grouped layout, as scipy CSR.

    Returns ``(P, row_group_starts)``: ``P`` has ``n * m + 1`` rows and ``n + 1`` columns (n
    cells, m actions, column/state ``n`` the sink). Row ``c * m + a`` is cell c under action a,
    the kernel row plus the lost mass ``1 - sum`` in the sink column; row ``n * m`` is the sink's
    self-loop. ``row_group_starts[s]`` is the first row of state s (``s * m`` for cells). Column
    indices are sorted within each row, as Storm's builder requires. Vectorised (one row
    permutation of the stacked per-action matrices); no loop over cells or entries.
    """
    mats = kernel.matrices()
    n = kernel.grid.n_cells
    m = len(mats)
    stacked = sp.vstack(mats, format="csr")  # row a * n + c
    order = (np.arange(m, dtype=np.int64)[None, :] * n + np.arange(n, dtype=np.int64)[:, None])
    interleaved = stacked[order.ravel()]  # row c * m + a
    lost = 1.0 - np.asarray(interleaved.sum(axis=1)).ravel()
    lost = np.where(lost > 0.0, lost, 0.0)
    sink_col = sp.csr_matrix(lost[:, None])
    body = sp.hstack([interleaved, sink_col], format="csr")
    sink_row = sp.csr_matrix(([1.0], ([0], [n])), shape=(1, n + 1))
    matrix = sp.vstack([body, sink_row], format="csr")
    matrix.eliminate_zeros()
    matrix.sort_indices()
    starts = np.append(np.arange(n, dtype=np.int64) * m, n * m)
    return matrix, starts


def state_labels(safe_mask: np.ndarray, target_mask: np.ndarray) -> dict[str, np.ndarray]:
    """Boolean label vectors over the ``n + 1`` MDP states (cells, then the sink)."""
    safe = np.asarray(safe_mask, bool).ravel()
    target = np.asarray(target_mask, bool).ravel()
    if safe.shape != target.shape:
        raise ValueError(f"safe mask {safe.shape} and target mask {target.shape} differ")
    return {
        "safe": np.append(safe, False),
        "target": np.append(target, False),
        "unsafe": np.append(~safe, True),
        "init": np.ones(len(safe) + 1, bool),
    }


@dataclass
class StormModel:
    """A gridded MDP built in Storm, with the time each export phase took (seconds)."""

    mdp: object
    n_cells: int
    n_actions: int
    n_transitions: int
    shape: tuple[int, ...]
    #: phase -> seconds: ``expand`` (our kernel to CSR matrices), ``arrays`` (row grouping,
    #: sink, conversion to Python sequences), ``matrix`` (Storm's builder), ``model`` (labels
    #: and the SparseMdp)
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def build_seconds(self) -> float:
        """Total export + build time: everything from our kernel to a checkable Storm model."""
        return float(sum(self.seconds.values()))


def build_storm_mdp(kernel: Kernel, safe_mask: np.ndarray, target_mask: np.ndarray) -> StormModel:
    """Export our gridded MDP (``kernel`` plus masks) to a ``stormpy`` sparse MDP.

    Uses the fastest builder stormpy 2.0 offers from Python: one
    ``SparseMatrixBuilder.add_next_values(rows, cols, values, row_group_starts)`` call with the
    whole matrix (a per-entry Python loop would cost seconds per million entries).
    """
    stormpy = import_stormpy()
    sd, sm = stormpy.datastructures, stormpy.models
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    kernel.matrices()
    seconds["expand"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    matrix, starts = mdp_matrix(kernel)
    coo = matrix.tocoo()
    rows, cols, vals = coo.row.tolist(), coo.col.tolist(), coo.data.tolist()
    groups = starts.tolist()
    seconds["arrays"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_states = matrix.shape[1]
    builder = sd.SparseMatrixBuilder[float](
        rows=matrix.shape[0], columns=n_states, entries=matrix.nnz, force_dimensions=True,
        has_custom_row_grouping=True, row_groups=len(groups),
    )
    builder.add_next_values(rows, cols, vals, groups)
    transitions = builder.build()
    seconds["matrix"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    labelling = sm.StateLabeling(n_states)
    for name, mask in state_labels(safe_mask, target_mask).items():
        labelling.add_label(name)
        labelling.set_states(name, sd.BitVector(n_states, np.flatnonzero(mask).tolist()))
    components = sm.SparseModelComponents[float](
        transition_matrix=transitions, state_labeling=labelling
    )
    mdp = sm.SparseMdp[float](components)
    seconds["model"] = time.perf_counter() - t0
    return StormModel(mdp, kernel.grid.n_cells, kernel.n_actions, int(matrix.nnz),
                      kernel.grid.shape, seconds)


def storm_values(model: StormModel, problem: str | Problem, bound: int) -> tuple[np.ndarray, float]:
    """Storm's value of ``problem`` with ``bound`` steps to go on every cell, and check seconds.

    The result is shaped like the grid (the sink is dropped) and is directly comparable with
    ``ValueTable.values_at(bound)``.
    """
    stormpy = import_stormpy()
    text, complemented = property_for(problem, bound)
    t0 = time.perf_counter()
    prop = stormpy.parse_properties(text)[0]
    result = stormpy.model_checking(model.mdp, prop, only_initial_states=False)
    vals = np.asarray(result.get_value_vector(), float)
    seconds = time.perf_counter() - t0
    if vals.shape != (model.n_cells + 1,):
        raise RuntimeError(f"Storm returned {vals.shape} values for {model.n_cells + 1} states")
    if abs(vals[-1] - (1.0 if complemented else 0.0)) > 1e-12:
        raise RuntimeError(f"Storm's sink value {vals[-1]} breaks the export ({text})")
    cells = vals[:-1]
    if complemented:
        cells = 1.0 - cells
    return cells.reshape(model.shape), seconds


@dataclass(frozen=True)
class StormCheck:
    """One problem checked by Storm against our DP, over several horizons."""

    problem: str
    property: str
    horizons: tuple[int, ...]
    #: max over cells of |ours - Storm| per horizon, for the FFT/stencil DP and the CSR DP
    max_abs_diff: tuple[float, ...]
    max_abs_diff_csr: tuple[float, ...]
    dp_seconds: float  # our DP to the largest horizon, the model's own kernel
    dp_csr_seconds: float  # our DP to the largest horizon on the exported CSR matrices
    storm_seconds: float  # Storm's check at the largest horizon (parse + check)

    @property
    def worst(self) -> float:
        return float(max(max(self.max_abs_diff), max(self.max_abs_diff_csr)))


@dataclass
class StormComparison:
    """The whole side-by-side on one grid."""

    grid_counts: tuple[int, ...]
    n_actions: int
    n_transitions: int
    horizon: int
    export_seconds: dict[str, float]
    checks: list[StormCheck]
    stormpy_version: str

    @property
    def build_seconds(self) -> float:
        return float(sum(self.export_seconds.values()))

    @property
    def worst(self) -> float:
        return float(max(c.worst for c in self.checks)) if self.checks else 0.0


def compare_with_storm(
    kernel: Kernel,
    safe_mask: np.ndarray,
    target_mask: np.ndarray,
    horizon: int,
    problems: tuple[str, ...] = PROBLEMS,
    check_horizons: tuple[int, ...] | None = None,
) -> StormComparison:
    """Solve each problem by our DP (``horizon`` steps) and by Storm, and compare every cell.

    ``check_horizons`` (default: just ``horizon``) are the steps-to-go h at which V is compared
    (Storm's bound b = h against ``values[N - h]``). Our side is solved twice: on ``kernel``
    itself (for the heading robot that is the FFT stencil path) and on the exported CSR matrices
    (``SparseKernel``, the operator Storm receives), so a difference would show which side
    drifts. Timings are single runs of each phase, measured with ``time.perf_counter``.
    """
    horizon = int(horizon)
    hs = tuple(int(h) for h in (check_horizons or (horizon,)))
    if any(not 0 <= h <= horizon for h in hs):
        raise ValueError(f"check horizons must lie in [0, {horizon}], got {hs}")
    model = build_storm_mdp(kernel, safe_mask, target_mask)
    csr = SparseKernel(kernel.grid, kernel.matrices(), "csr", {"from": kernel.method})
    checks = []
    for name in problems:
        t0 = time.perf_counter()
        ours = solve_dp(ProblemInstance.of(name, kernel, safe_mask, target_mask, horizon))
        dp_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        ours_csr = solve_dp(ProblemInstance.of(name, csr, safe_mask, target_mask, horizon))
        dp_csr_s = time.perf_counter() - t0
        diffs, diffs_csr, storm_s = [], [], 0.0
        for h in hs:
            theirs, seconds = storm_values(model, name, h)
            if h == max(hs):
                storm_s = seconds
            diffs.append(float(np.max(np.abs(ours.values_at(h) - theirs))))
            diffs_csr.append(float(np.max(np.abs(ours_csr.values_at(h) - theirs))))
        checks.append(StormCheck(name, property_for(name, horizon)[0], hs, tuple(diffs),
                                 tuple(diffs_csr), dp_s, dp_csr_s, storm_s))
    return StormComparison(tuple(kernel.grid.counts), kernel.n_actions, model.n_transitions,
                           horizon, dict(model.seconds), checks, stormpy_version())
