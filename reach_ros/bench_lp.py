"""Timings of the LP and RBF solvers against DP on the paper room (for ``reach-ros bench``).

Schmid & Lygeros, "Probabilistic Reachability and Invariance Computation of Stochastic Systems
using Linear Programming", section 5, report for 20 steps of the room example on a laptop i7:
Grid100 90 s, Grid25 4 s, RBF5 27 s, RBF20 5355 s. :func:`bench_lp_rbf` measures, in one run
and on one machine,

* ``dp_grid25``, ``lp_grid25``, ``lp_joint_grid25``: DP, the stage-wise LP and the joint LP of
  the reach-avoid problem on Grid25 (25 x 25 cells of 2 m), N = 20;
* ``dp_grid100``: DP on Grid100 (0.5 m cells), the reference of the RBF distances;
* ``rbf5_<form>``, ``rbf20_<form>``: the RBF LP with 5 x 5 and 20 x 20 centres
  (eps = centres / 50 m, the paper's 15/50 scaled with the lattice), the paper's sampling
  sizes (800 states, 30 inputs, 15 noise samples), 20 stages, evaluated on Grid100.

Each row is a dict with at least ``name`` and ``seconds`` (wall time of the solve, kernel
excluded: ``kernel_seconds`` is separate), ``baseline`` (the DP row to divide by, measured in
the same run), ``target_seconds`` (this project's target on a 2-core machine, or None) and
``paper_seconds`` (the paper's number, or None). DP rows are the median of three runs (they
take milliseconds); LP and RBF rows are single runs. LP rows carry the largest difference to the DP
values, RBF rows the two-norm distance to Grid100 at 100 x 100 points (at N and averaged over
the N stages), as in the paper's figure. ``quick=True`` shrinks the horizon to 5 and the RBF
runs to 5 x 5 and 10 x 10 centres with 300 states and 5 noise samples.
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .bench import paper_config
from .config import ReachConfig, load_params_file
from .core.dp import solve_dp
from .core.lp import solve_lp
from .core.rbf import solve_rbf
from .core.tables import ValueTable
from .model import Model, build_model

Log = Callable[[str], None]

PROBLEM = "reach_avoid_max"
#: the paper's reported 20-step times (seconds), section 5
PAPER_SECONDS = {"dp_grid100": 90.0, "dp_grid25": 4.0, "rbf5": 27.0, "rbf20": 5355.0}
#: this project's targets on a 2-core machine (seconds), full sizes
TARGET_SECONDS = {"lp_joint_grid25": 30.0, "rbf5": 2.0, "rbf20": 60.0}


def _room(cfg: ReachConfig, cells: int) -> Model:
    size = float(cfg["grid.size"][0])
    return build_model(cfg.replace(**{"grid.resolution": size / cells}))


def _timed(runs: int, fn: Callable[[], ValueTable]) -> tuple[float, ValueTable]:
    """Median wall time of ``runs`` runs of ``fn`` and its last result."""
    times, table = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        table = fn()
        times.append(time.perf_counter() - t0)
    assert table is not None
    return statistics.median(times), table


def _distances(table: ValueTable, reference: ValueTable, horizon: int) -> np.ndarray:
    """Two-norm distance per stage k = 0..N-1 at the reference grid's cell centres."""
    pts = reference.grid.centres()
    out = []
    for h in range(1, horizon + 1):
        out.append(np.linalg.norm(table.value_at(pts, h) - reference.values_at(h).reshape(-1)))
    return np.asarray(out[::-1])


def bench_lp_rbf(
    quick: bool = False,
    params_file: str | Path | None = None,
    forms: tuple[str, ...] = ("value", "q"),
    log: Log | None = None,
) -> list[dict]:
    """Run the benchmark (see the module docstring) and return its rows."""
    say = log or (lambda _msg: None)
    cfg = (load_params_file(params_file) if params_file else paper_config()).with_paper_semantics()
    horizon = 5 if quick else 20
    rbf_centres = (5, 10) if quick else (5, 20)
    sampling = {"states": 300, "inputs": 30, "noise_samples": 5} if quick else {
        "states": 800, "inputs": 30, "noise_samples": 15}
    rows: list[dict] = []

    def row(name: str, seconds: float, baseline: str | None, **extra) -> dict:
        key = name.rsplit("_", 1)[0] if name.startswith("rbf") else name
        out = {
            "name": name,
            "seconds": float(seconds),
            "baseline": baseline,
            "problem": PROBLEM,
            "horizon": horizon,
            "target_seconds": None if quick else TARGET_SECONDS.get(key),
            "paper_seconds": PAPER_SECONDS.get(key) if horizon == 20 else None,
            **extra,
        }
        rows.append(out)
        say(f"{name}: {seconds:.3f} s")
        return out

    # -- Grid25: DP, stage-wise LP, joint LP ----------------------------------------------
    g25 = _room(cfg, 25)
    args25 = (PROBLEM, g25.kernel, g25.safe_mask, g25.target_mask, horizon)
    secs, dp25 = _timed(3, lambda: solve_dp(*args25))
    row("dp_grid25", secs, None, method="dp", cells=g25.grid.n_cells,
        kernel_seconds=g25.kernel_seconds, kernel=g25.kernel.method)
    for name, joint in (("lp_grid25", False), ("lp_joint_grid25", True)):
        secs, lp = _timed(1, lambda joint=joint: solve_lp(*args25, joint=joint))
        solver = lp.metadata["solver"]
        extra = {k: solver[k] for k in ("rows", "cols", "nonzeros") if k in solver}
        row(name, secs, "dp_grid25", method=lp.metadata["method"], cells=g25.grid.n_cells,
            lps=solver["lps"], iterations=solver["iterations"],
            highs_seconds=solver["seconds"],
            max_abs_diff_to_dp=float(np.abs(lp.values - dp25.values).max()), **extra)

    # -- Grid100 reference and the RBF runs ----------------------------------------------
    g100 = _room(cfg, 100)
    args100 = (PROBLEM, g100.kernel, g100.safe_mask, g100.target_mask, horizon)
    secs, dp100 = _timed(3, lambda: solve_dp(*args100))
    row("dp_grid100", secs, None, method="dp", cells=g100.grid.n_cells,
        kernel_seconds=g100.kernel_seconds, kernel=g100.kernel.method)
    size = float(cfg["grid.size"][0])
    for c in rbf_centres:
        for form in forms:
            def run(c=c, form=form) -> ValueTable:
                return solve_rbf(PROBLEM, g100.system, g100.safe_region, g100.target_region,
                                 g100.grid, horizon, actions=g100.system.interface_actions(),
                                 centres=(c, c), epsilon=c / size, form=form, seed=0,
                                 **sampling)

            secs, table = _timed(1, run)
            solver = table.metadata["solver"]
            dist = _distances(table, dp100, horizon)
            row(f"rbf{c}_{form}", secs, "dp_grid100", method="rbf", form=form, centres=c,
                epsilon=c / size, **sampling, fit_seconds=solver["fit_seconds"],
                highs_seconds=solver["seconds"], lps=solver["lps"],
                iterations=solver["iterations"], distance_at_N=float(dist[0]),
                distance_mean=float(dist.mean()))
    return rows


def format_rows(rows: list[dict]) -> str:
    """A plain-text table: name, seconds, ratio to its DP baseline, target, paper, notes."""
    by_name = {r["name"]: r for r in rows}
    lines = [f"{'name':18s} {'seconds':>9s} {'x DP':>9s} {'target':>7s} {'paper':>7s}  notes"]
    for r in rows:
        base = by_name.get(r["baseline"]) if r["baseline"] else None
        ratio = f"{r['seconds'] / base['seconds']:.1f}" if base and base["seconds"] > 0 else "-"
        target = f"{r['target_seconds']:g}" if r["target_seconds"] else "-"
        paper = f"{r['paper_seconds']:g}" if r["paper_seconds"] else "-"
        notes = []
        if "max_abs_diff_to_dp" in r:
            notes.append(f"max|LP-DP| {r['max_abs_diff_to_dp']:.1e}")
        if "nonzeros" in r:
            notes.append(f"{r['nonzeros']:,} nonzeros")
        if "distance_at_N" in r:
            notes.append(f"dist@N {r['distance_at_N']:.1f}, mean {r['distance_mean']:.1f}")
        lines.append(f"{r['name']:18s} {r['seconds']:9.3f} {ratio:>9s} {target:>7s} "
                     f"{paper:>7s}  {'; '.join(notes)}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - manual use: python -m reach_ros.bench_lp
    print(format_rows(bench_lp_rbf(quick="--quick" in sys.argv,
                                   log=lambda m: print(m, file=sys.stderr))))
