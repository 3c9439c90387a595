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

Each row is a :class:`reach_ros.experiments.common.Row`: ``seconds`` is the warm wall time of
the solve (the kernel built and prepared by an earlier solve; DP rows are the median of three
runs, LP and RBF rows single runs); ``notes`` hold ``cold_s`` (model build + first solve in a
fresh process, every lazy kernel preparation included: the number to put next to the paper's),
``warm_s`` (a second solve there), ``baseline`` (the DP row to divide by, measured in the same
run), ``target_seconds`` (this project's target on a 2-core machine, or None) and
``paper_seconds`` (the paper's number, or None). LP rows carry the largest difference to the DP
values, RBF rows the two-norm distance to Grid100 at 100 x 100 points (at N and averaged over
the N stages), as in the paper's figure. ``quick=True`` shrinks the horizon to 5 and the RBF
runs to 5 x 5 and 10 x 10 centres with 300 states and 5 noise samples.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..config import ReachConfig, load_params_file
from ..core.solvers.dp import solve_dp
from ..core.solvers.lp import solve_lp
from ..core.solvers.rbf import solve_rbf
from ..core.tables import ValueTable
from ..frames import interface_actions
from ..model import Model, build_model
from .common import (
    PAPER_SECONDS,
    Row,
    cold_and_warm,
    measure,
    paper_params_file,
    two_norm_errors,
)

Log = Callable[[str], None]

PROBLEM = "reach_avoid_max"
#: this project's targets on a 2-core machine (seconds), full sizes
TARGET_SECONDS = {"lp_joint_grid25": 30.0, "rbf5": 2.0, "rbf20": 60.0}
#: the paper's name of each row's method (its key in PAPER_SECONDS)
PAPER_NAMES = {"dp_grid100": "Grid100", "dp_grid25": "Grid25", "rbf5": "RBF5", "rbf20": "RBF20"}


def _room(cfg: ReachConfig, cells: int) -> Model:
    size = float(cfg["grid.size"][0])
    return build_model(cfg.replace(**{"grid.resolution": size / cells}))


def bench_lp_rbf(
    quick: bool = False,
    params_file: str | Path | None = None,
    forms: tuple[str, ...] = ("value", "q"),
    log: Log | None = None,
) -> list[dict]:
    """Run the benchmark (see the module docstring) and return its rows."""
    say = log or (lambda _msg: None)
    params_file = params_file or paper_params_file()
    cfg = load_params_file(params_file).with_paper_semantics()
    horizon = 5 if quick else 20
    rbf_centres = (5, 10) if quick else (5, 20)
    sampling = {"states": 300, "inputs": 30, "noise_samples": 5} if quick else {
        "states": 800, "inputs": 30, "noise_samples": 15}
    rows: list[Row] = []
    size = float(cfg["grid.size"][0])

    def row(name: str, seconds: float, baseline: str | None, cold: dict, **extra) -> Row:
        key = name.rsplit("_", 1)[0] if name.startswith("rbf") else name
        paper = PAPER_SECONDS.get(PAPER_NAMES.get(key, ""))
        out = Row(name, float(seconds), 0.0, {
            "cold_s": cold["cold_s"],
            "warm_s": cold["warm_s"],
            "baseline": baseline,
            "problem": PROBLEM,
            "horizon": horizon,
            "target_seconds": None if quick else TARGET_SECONDS.get(key),
            "paper_seconds": paper if horizon == 20 else None,
            **extra,
        })
        rows.append(out)
        say(f"{name}: {seconds:.3f} s warm, {cold['cold_s']:.3f} s cold")
        return out

    def fresh(cells: int, method: str, **changes) -> dict:
        """Cold (build + first solve) and warm seconds of one method in a fresh process."""
        out = cold_and_warm(params_file, {"grid.resolution": size / cells, **changes}, PROBLEM,
                            horizon, method)
        if method == "rbf":  # the RBF LP samples the dynamics itself: no kernel in its time
            out["cold_s"] = out["first_solve_s"]
        return out

    # -- Grid25: DP, stage-wise LP, joint LP ----------------------------------------------
    g25 = _room(cfg, 25)
    inst25 = g25.instance(PROBLEM, horizon)
    dp25, secs, _ = measure(lambda: solve_dp(inst25), 3, trace=False)
    row("dp_grid25", secs, None, fresh(25, "dp"), method="dp", cells=g25.grid.n_cells,
        kernel_seconds=g25.kernel_seconds, kernel=g25.kernel.method)
    for name, joint in (("lp_grid25", False), ("lp_joint_grid25", True)):
        lp, secs, _ = measure(lambda joint=joint: solve_lp(inst25, joint=joint), trace=False)
        solver = lp.metadata["solver"]
        extra = {k: solver[k] for k in ("rows", "cols", "nonzeros") if k in solver}
        row(name, secs, "dp_grid25", fresh(25, lp.metadata["method"]),
            method=lp.metadata["method"], cells=g25.grid.n_cells,
            lps=solver["lps"], iterations=solver["iterations"],
            highs_seconds=solver["seconds"],
            max_abs_diff_to_dp=float(np.abs(lp.values - dp25.values).max()), **extra)

    # -- Grid100 reference and the RBF runs ----------------------------------------------
    g100 = _room(cfg, 100)
    inst100 = g100.instance(PROBLEM, horizon)
    dp100, secs, _ = measure(lambda: solve_dp(inst100), 3, trace=False)
    row("dp_grid100", secs, None, fresh(100, "dp"), method="dp", cells=g100.grid.n_cells,
        kernel_seconds=g100.kernel_seconds, kernel=g100.kernel.method)
    for c in rbf_centres:
        for form in forms:
            def run(c=c, form=form) -> ValueTable:
                return solve_rbf(
                    g100.continuous_instance(PROBLEM, horizon),
                    actions=interface_actions(g100.system)[0],
                    centres=(c, c),
                    epsilon=c / size,
                    form=form,
                    seed=0,
                    **sampling,
                )

            table, secs, _ = measure(run, trace=False)
            solver = table.metadata["solver"]
            dist = two_norm_errors(table, dp100, horizon)[1:]  # h = 1..N
            rbf_params = {"rbf.centres": [c, c], "rbf.epsilon": c / size, "rbf.form": form,
                          "rbf.seed": 0, **{f"rbf.{k}": v for k, v in sampling.items()}}
            row(f"rbf{c}_{form}", secs, "dp_grid100", fresh(100, "rbf", **rbf_params),
                method="rbf", form=form, centres=c,
                epsilon=c / size, **sampling, fit_seconds=solver["fit_seconds"],
                highs_seconds=solver["seconds"], lps=solver["lps"],
                iterations=solver["iterations"], distance_at_N=float(dist[-1]),
                distance_mean=float(dist.mean()))
    return rows


def format_rows(rows: list[Row]) -> str:
    """A plain-text table: name, warm and cold seconds, ratio to its DP baseline (warm),
    target, paper, notes."""
    by_name = {r.name: r for r in rows}
    lines = [f"{'name':18s} {'warm s':>9s} {'cold s':>9s} {'x DP':>7s} {'target':>7s} "
             f"{'paper':>7s}  notes"]
    for r in rows:
        n = r.notes
        base = by_name.get(n["baseline"]) if n["baseline"] else None
        ratio = f"{r.seconds / base.seconds:.1f}" if base and base.seconds > 0 else "-"
        target = f"{n['target_seconds']:g}" if n["target_seconds"] else "-"
        paper = f"{n['paper_seconds']:g}" if n["paper_seconds"] else "-"
        notes = []
        if "max_abs_diff_to_dp" in n:
            notes.append(f"max|LP-DP| {n['max_abs_diff_to_dp']:.1e}")
        if "nonzeros" in n:
            notes.append(f"{n['nonzeros']:,} nonzeros")
        if "distance_at_N" in n:
            notes.append(f"dist@N {n['distance_at_N']:.1f}, mean {n['distance_mean']:.1f}")
        lines.append(f"{r.name:18s} {r.seconds:9.3f} {n['cold_s']:9.3f} {ratio:>7s} "
                     f"{target:>7s} {paper:>7s}  {'; '.join(notes)}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - python -m reach_ros.experiments.bench_lp
    print(format_rows(bench_lp_rbf(quick="--quick" in sys.argv,
                                   log=lambda m: print(m, file=sys.stderr))))
