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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .config import ReachConfig, load_params_file
from .core.dp import solve_dp
from .core.kernel import SparseKernel, build_kernel
from .model import build_model

#: the paper's reported 20-step times on a laptop i7 (section 5), seconds
PAPER_SECONDS_20 = {"Grid100": 90.0, "Grid25": 4.0, "RBF5": 27.0, "RBF20": 5355.0}
GRIDS = {"Grid25": 2.0, "Grid50": 1.0, "Grid100": 0.5}
#: timed repetitions of the fast cases (the median is reported)
REPEAT = 3


@dataclass
class Row:
    name: str
    seconds: float
    peak_mb: float = 0.0
    notes: dict = field(default_factory=dict)


def measure(fn: Callable[[], object], repeat: int = 1) -> tuple[object, float, float]:
    """Run ``fn``: median wall time of ``repeat`` untraced runs, then the peak traced memory
    (MB) of one more run under tracemalloc (tracing slows allocations, so it is not timed)."""
    times = []
    out = None
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    gc.collect()
    tracemalloc.start()
    try:
        out = fn()
        peak = tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()
    return out, statistics.median(times), peak


def paper_config(repo_config: Path | None = None) -> ReachConfig:
    path = repo_config or Path(__file__).resolve().parents[1] / "config" / "paper_room.yaml"
    if not path.exists():  # installed: share/reach_ros/config
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory("reach_ros")) / "config" / "paper_room.yaml"
    return load_params_file(path)


def bench_grids(quick: bool = False, problem: str = "reach_avoid_max") -> list[Row]:
    """Kernel build and DP for Grid25/50/100 at horizons 20 and 100 (paper robot, 18 actions)."""
    base = paper_config()
    rows: list[Row] = []
    grids = {"Grid25": 2.0, "Grid50": 1.0} if quick else GRIDS
    for name, res in grids.items():
        cfg = base.replace(**{"grid.resolution": res})
        model, t_kernel, peak_k = measure(lambda cfg=cfg: build_model(cfg), REPEAT)
        samples = cfg["kernel.samples"]
        rows.append(Row(f"{name} kernel (stencil, {samples} samples/action)", t_kernel, peak_k))
        for horizon in (20, 100):
            table, t_dp, peak = measure(lambda m=model, h=horizon: solve_dp(
                problem, m.kernel, m.safe_mask, m.target_mask, h), REPEAT)
            notes = {"dp_s": t_dp}
            if horizon == 20 and name in PAPER_SECONDS_20:
                notes["paper_20_step_s"] = PAPER_SECONDS_20[name]
                notes["speedup_vs_paper"] = PAPER_SECONDS_20[name] / (t_kernel + t_dp)
            rows.append(Row(f"{name} N={horizon} kernel+DP {problem}", t_kernel + t_dp,
                            max(peak, peak_k), notes))
        # the same DP on the same kernel expanded to stacked CSR (the straightforward way)
        csr = SparseKernel(model.grid, model.kernel.matrices(), "csr", {})
        csr.stacked()
        _, t_csr, peak_csr = measure(lambda m=model, k=csr: solve_dp(
            problem, k, m.safe_mask, m.target_mask, 100), REPEAT)
        _, t_fft, _ = measure(lambda m=model: solve_dp(
            problem, m.kernel, m.safe_mask, m.target_mask, 100), REPEAT)
        rows.append(Row(f"{name} N=100 DP on stacked CSR (baseline)", t_csr, peak_csr,
                        {"stencil_dp_s": t_fft, "stencil_speedup": t_csr / t_fft}))
        if name != "Grid100" or not quick:
            mc_samples = 100 if quick else samples
            mc_cfg = cfg.replace(**{"kernel.method": "monte_carlo", "kernel.samples": mc_samples})
            _, t_mc, peak_mc = measure(lambda c=mc_cfg, m=model: build_kernel(
                m.system, m.grid, "monte_carlo", c["kernel.samples"], c["kernel.seed"]))
            rows.append(Row(f"{name} kernel (per-pair Monte Carlo, {mc_samples} samples/pair)",
                            t_mc, peak_mc, {"stencil_speedup": t_mc / max(t_kernel, 1e-9)}))
    return rows


def bench_large_site(quick: bool = False) -> list[Row]:
    """A 500 m square site at 0.5 m cells (1000 x 1000), same robot, N = 100 (or 20 quick)."""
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
    model, t_kernel, peak_k = measure(lambda: build_model(cfg))
    _, t_dp, peak = measure(lambda: solve_dp("reach_avoid_max", model.kernel, model.safe_mask,
                                             model.target_mask, horizon))
    n = model.grid.counts
    return [Row(f"site {n[0]}x{n[1]} (0.5 m) N={horizon} kernel+DP reach_avoid_max",
                t_kernel + t_dp, max(peak, peak_k), {"kernel_s": t_kernel, "dp_s": t_dp})]


def format_rows(rows: list[Row]) -> str:
    lines = [f"{'case':<62} {'seconds':>9} {'peak MB':>9}  notes"]
    for r in rows:
        notes = ", ".join(
            f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.notes.items()
        )
        lines.append(f"{r.name:<62} {r.seconds:>9.3f} {r.peak_mb:>9.1f}  {notes}")
    return "\n".join(lines)
