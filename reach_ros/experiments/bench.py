"""Benchmarks of the gridding engine (``reach-ros bench``); numbers, never assertions.

Times are medians of repeated runs (:func:`measure`); peak memory is traced in a separate run.
Every ratio is against a baseline measured in the same run (or against the paper's reported
times, which are quoted, not measured): the stencil DP against the same DP on a stacked CSR
kernel, and the Monte Carlo stencil kernel against the paper's per-pair Monte Carlo kernel.
"""

from __future__ import annotations

import gc
import statistics
import time
import tracemalloc
from functools import partial

from ..config import ReachConfig
from ..core.kernels import SparseKernel, build_kernel
from ..core.solvers.dp import solve_dp
from ..core.solvers.instance import ProblemInstance
from ..model import build_model
from .common import PAPER_SECONDS, Row, cold_and_warm, measure, paper_config, paper_params_file

GRIDS = {"Grid25": 2.0, "Grid50": 1.0, "Grid100": 0.5}
#: timed repetitions of the fast cases (the median is reported)
REPEAT = 3


def build_then_solve(cfg: ReachConfig, problem: str, horizon: int, repeat: int = REPEAT
                     ) -> tuple[float, float, float, float]:
    """In this process: kernel build, first solve and a warm repeat of ``cfg``, and the peak MB.

    The first solve runs on a freshly built kernel, so it pays the kernel's lazy preparation
    (FFT plans, CSR expansion); the warm repeat reuses it. Medians of ``repeat`` rounds, each
    building anew. The cold time of a fresh process is :func:`.common.cold_and_warm`.
    """
    builds, colds, warms = [], [], []
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        model = build_model(cfg)
        t1 = time.perf_counter()
        solve_dp(model.instance(problem, horizon))
        t2 = time.perf_counter()
        solve_dp(model.instance(problem, horizon))
        warms.append(time.perf_counter() - t2)
        builds.append(t1 - t0)
        colds.append(t2 - t1)
    gc.collect()
    tracemalloc.start()
    try:
        model = build_model(cfg)
        solve_dp(model.instance(problem, horizon))
        peak = tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()
    med = statistics.median
    return med(builds), med(colds), med(warms), peak


def bench_grids(quick: bool = False, problem: str = "reach_avoid_max") -> list[Row]:
    """Kernel build and DP for Grid25/50/100 (paper robot, 18 actions).

    The paper's model (landing, point robot, centre start; compared with the paper's times)
    and the served model (swept, 0.5 m robot, cell start; compared with the same model under
    landing semantics, measured in the same run), each as kernel build, cold first solve and
    warm repeats.
    """
    base = paper_config()
    rows: list[Row] = []
    grids = {"Grid25": 2.0, "Grid50": 1.0} if quick else GRIDS
    for name, res in grids.items():
        served = base.replace(**{"grid.resolution": res})
        paper = served.with_paper_semantics()
        for horizon in (20, 100):
            t_k, t_cold, t_warm, peak = build_then_solve(paper, problem, horizon)
            notes = {"kernel_s": t_k, "first_dp_s": t_cold, "warm_dp_s": t_warm}
            if horizon == 20 and name in PAPER_SECONDS:
                notes["paper_20_step_s"] = PAPER_SECONDS[name]
                notes["speedup_vs_paper"] = PAPER_SECONDS[name] / (t_k + t_cold)
            rows.append(Row(f"{name} N={horizon} kernel+DP {problem} (paper: landing)",
                            t_k + t_cold, peak, notes))
        t_k, t_cold, t_warm, peak = build_then_solve(served, problem, 100)
        l_k, l_cold, l_warm, _ = build_then_solve(served.replace(**{"safety.path": "landing"}),
                                                  problem, 100)
        changes = {"grid.resolution": res}
        fresh = cold_and_warm(paper_params_file(), changes, problem, 100, "dp", False)
        fresh_l = cold_and_warm(paper_params_file(), {**changes, "safety.path": "landing"},
                                problem, 100, "dp", False)
        rows.append(Row(f"{name} N=100 kernel+DP {problem} (served: swept)", t_k + t_cold, peak,
                        {"kernel_s": t_k, "first_dp_s": t_cold, "warm_dp_s": t_warm,
                         "fresh_process_cold_s": fresh["cold_s"],
                         "landing_s": l_k + l_cold, "landing_kernel_s": l_k,
                         "landing_warm_dp_s": l_warm,
                         "landing_fresh_process_cold_s": fresh_l["cold_s"],
                         "swept_over_landing": (t_k + t_cold) / (l_k + l_cold)}))
        # the same DP on the same kernel expanded to stacked CSR (the straightforward way)
        model = build_model(paper)
        csr = SparseKernel(model.grid, model.kernel.matrices(), "csr", {})
        csr.stacked()
        _, t_csr, peak_csr = measure(
            lambda m=model, k=csr: solve_dp(
                ProblemInstance.of(problem, k, m.safe_mask, m.target_mask, 100)
            ),
            REPEAT,
        )
        _, t_fft, _ = measure(lambda m=model: solve_dp(m.instance(problem, 100)), REPEAT)
        rows.append(Row(f"{name} N=100 warm DP on stacked CSR (baseline)", t_csr, peak_csr,
                        {"stencil_warm_dp_s": t_fft, "stencil_speedup": t_csr / t_fft}))
        if name != "Grid100" or not quick:
            samples = paper["kernel.samples"]
            mc_samples = 100 if quick else samples
            seed = paper["kernel.seed"]
            _, t_mc, peak_mc = measure(partial(build_kernel, model.system, model.grid,
                                               "monte_carlo", mc_samples, seed))
            _, t_st, _ = measure(partial(build_kernel, model.system, model.grid, "stencil",
                                         samples, seed), REPEAT)
            rows.append(Row(f"{name} kernel (per-pair Monte Carlo, {mc_samples} samples/pair)",
                            t_mc, peak_mc, {"stencil_speedup": t_mc / max(t_st, 1e-9)}))
        if name != "Grid100":
            swept = build_model(served)
            mc_samples = 100 if quick else served["kernel.samples"]
            _, t_mc, peak_mc = measure(partial(
                build_kernel, swept.system, swept.grid, "monte_carlo", mc_samples,
                served["kernel.seed"], "swept", swept.safe_mask, start=served["kernel.start"]))
            rows.append(Row(f"{name} kernel (per-pair Monte Carlo, swept, {mc_samples}/pair)",
                            t_mc, peak_mc, {"swept_stencil_s": t_k}))
    return rows


def bench_large_site(quick: bool = False) -> list[Row]:
    """A 500 m square site at 0.5 m cells (1000 x 1000), same robot, N = 100 (or 20 quick):
    the served model (swept, 0.5 m robot) against the same site under landing semantics."""
    base = paper_config()
    size = 200.0 if quick else 500.0
    cfg = base.replace(**{
        "grid.size": [size, size],
        "grid.resolution": 0.5,
        "safe_set.boxes": [0.0, 0.0, size, size],
        "obstacles.boxes": [0.0, 0.6 * size, 0.6 * size, 0.6 * size + 1.0,
                            0.4 * size, 0.3 * size, size, 0.3 * size + 1.0],
        "target.boxes": [0.0, size - 20.0, 20.0, size],
    })
    horizon = 20 if quick else 100
    rows = []
    for path in ("swept", "landing"):
        c = cfg.replace(**{"safety.path": path})
        model, t_kernel, peak_k = measure(lambda c=c: build_model(c))
        _, t_dp, peak = measure(lambda m=model: solve_dp(m.instance("reach_avoid_max", horizon)))
        n = model.grid.counts
        rows.append(Row(f"site {n[0]}x{n[1]} (0.5 m) N={horizon} kernel+DP ({path})",
                        t_kernel + t_dp, max(peak, peak_k),
                        {"kernel_s": t_kernel, "first_dp_s": t_dp}))
        del model
    rows[0].notes["swept_over_landing"] = rows[0].seconds / rows[1].seconds
    return rows


def format_rows(rows: list[Row]) -> str:
    lines = [f"{'case':<62} {'seconds':>9} {'peak MB':>9}  notes"]
    for r in rows:
        notes = ", ".join(
            f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.notes.items()
        )
        lines.append(f"{r.name:<62} {r.seconds:>9.3f} {r.peak_mb:>9.1f}  {notes}")
    return "\n".join(lines)
