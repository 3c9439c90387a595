"""(x, y, yaw) tables at scale (``reach-ros bench --suite heading``), measured.

The default unicycle room (config/unicycle_room.yaml: the paper's 50 m room, 15 actions,
swept arcs, N = 100) at 0.5 m and 0.25 m cells with 36 and 72 yaw bins. Each case runs in a
fresh process (so that its peak resident memory, ``ru_maxrss``, is its own): the heading
stencil kernel's build, the DP of ``reach_avoid_max`` with policies (the compiled stencil
planes and policy rule on ``threads`` CPUs, :mod:`reach_ros.core.compiled`), and, where its matrices
fit in memory (:data:`BASELINE_MAX_STATES`), the same DP on a plain stacked CSR kernel (one
scipy sparse matrix per action, ``P @ v``: the kernel's own :meth:`matrices`), timed in the same
process, with the largest difference between the two value tables. Ratios are taken within a
case, so that a machine shared with other jobs still compares like with like.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import sys
import time

import numpy as np

from ..config import load_params_file
from .common import Row, paper_params_file

#: the stacked-CSR baseline runs only up to this many states (its matrices take ~12 bytes per
#: nonzero, about 15 actions x 14 nonzeros per state, plus the build's temporaries)
BASELINE_MAX_STATES = 800_000
#: the target case first (the machine is shared: a long run may be cut short)
CASES = ((0.25, 36), (0.25, 72), (0.5, 36), (0.5, 72))
QUICK_CASES = ((0.5, 36), (0.5, 72))


def _case(resolution: float, yaw_bins: int, horizon: int, baseline: bool) -> dict:
    """One case in this process: seconds of kernel build, DP and baseline DP, peak RSS."""
    from ..core.compiled import warm_up
    from ..core.kernels import SparseKernel
    from ..core.solvers.dp import solve_dp
    from ..core.solvers.instance import ProblemInstance
    from ..model import build_model

    warm_up()  # the compiled loops' first-call load is not part of either DP's time

    cfg = load_params_file(paper_params_file("unicycle_room.yaml")).replace(
        **{"grid.resolution": resolution, "grid.yaw_bins": yaw_bins, "horizon": horizon,
           "default_horizon": horizon})
    t0 = time.perf_counter()
    model = build_model(cfg)
    t_kernel = time.perf_counter() - t0
    t0 = time.perf_counter()
    table = solve_dp(model.instance("reach_avoid_max", horizon))
    t_dp = time.perf_counter() - t0
    from ..core.compiled import threads

    out = {"states": model.grid.n_cells, "kernel_s": t_kernel, "dp_s": t_dp,
           "threads": threads(),
           "stencil_nonzeros": model.kernel.to_dict()["stencil_nonzeros"],
           "v0_max": float(table.values[0].max())}
    if baseline:
        t0 = time.perf_counter()
        csr = SparseKernel(model.grid, model.kernel.matrices(), "stacked_csr", {})
        csr.stacked()
        out["csr_build_s"] = time.perf_counter() - t0
        out["csr_nonzeros"] = int(csr.stacked().nnz)
        t0 = time.perf_counter()
        ref = solve_dp(
            ProblemInstance.of("reach_avoid_max", csr, model.safe_mask, model.target_mask, horizon)
        )
        out["csr_dp_s"] = time.perf_counter() - t0
        out["max_abs_diff"] = float(np.abs(ref.values - table.values).max())
    usage = resource.getrusage(resource.RUSAGE_SELF)
    out["peak_rss_mb"] = usage.ru_maxrss / 1024
    # CPU seconds of the whole case: on a shared machine the wall time includes waiting
    out["cpu_s"] = usage.ru_utime + usage.ru_stime
    return out


def _child(queue, args) -> None:
    queue.put(_case(*args))


def run_case(resolution: float, yaw_bins: int, horizon: int, baseline: bool) -> dict:
    """:func:`_case` in a fresh (spawned) process, so that its peak memory is its own."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(queue, (resolution, yaw_bins, horizon, baseline)))
    proc.start()
    result = queue.get()
    proc.join()
    return result


def bench_heading(quick: bool = False) -> list[Row]:
    """The cases of :data:`CASES` (quick: :data:`QUICK_CASES` with N = 20), one row each."""
    horizon = 20 if quick else 100
    rows = []
    for res, bins in QUICK_CASES if quick else CASES:
        baseline = (50.0 / res) ** 2 * bins <= BASELINE_MAX_STATES
        stats = run_case(res, bins, horizon, baseline)
        if baseline:
            stats["dp_speedup_vs_csr"] = stats["csr_dp_s"] / max(stats["dp_s"], 1e-9)
        total = stats["kernel_s"] + stats["dp_s"]
        rows.append(Row(f"unicycle room {res:g} m x {bins} yaw bins N={horizon} kernel+DP",
                        total, stats["peak_rss_mb"], stats))
        print(f"{rows[-1].name}: {total:.1f} s, {stats}", file=sys.stderr, flush=True)
    return rows
