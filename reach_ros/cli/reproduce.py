"""``reach-ros reproduce [--out DIR] [--quick]``: the paper's room example, figures and tables.

Recomputes Schmid & Lygeros's section 5 (value maps, the error figure, the timing table) and
cross-checks the gridded MDP with Storm (see :mod:`reach_ros.experiments.reproduce`), then
writes into the output folder:

* ``value_maps.png`` (+ ``value_maps.npz``) - rows: discretisation, RBFs; columns: k = N-3 ..
* ``errors.csv``, ``errors.png`` - two-norm distance to Grid100 at its 100 x 100 centres
* ``timings.csv`` - 20-step seconds per method next to the paper's
* ``storm.csv``, ``storm_phases.csv`` - Storm's values and times against ours
* ``summary.json`` (everything, machine included) and ``report.md`` (the tables as markdown)

Figures need matplotlib (the ``plot`` extra); without it the data files are still written and
the command says how to install it. Storm needs stormpy (the ``bench`` extra), likewise.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..experiments.reproduce import (
    ErrorCurves,
    ReproResult,
    ReproSettings,
    run_reproduction,
    with_overrides,
)

PLOT_INSTALL_HINT = (
    "matplotlib is not installed, so no PNG figures are written; install the optional 'plot' "
    "extra with pip install 'reach_ros[plot]' (or pip install matplotlib==3.11.2)"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's room example (figures, timing table, Storm cross-check)",
        description="Recompute Schmid & Lygeros's room example: value maps, the error figure, "
        "the 20-step timing table, and a side-by-side with the Storm model checker.",
    )
    p.add_argument("--out", default="out/reproduce", help="output folder (default: %(default)s)")
    p.add_argument("--quick", action="store_true",
                   help="reduced run (smaller RBF samples and horizons), well under a minute")
    p.add_argument("--params", help="parameters file (default: config/paper_room.yaml)")
    p.add_argument("--no-storm", action="store_true", help="skip the Storm cross-check")
    p.set_defaults(func=run)


def have_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _log(msg: str) -> None:
    print(f"reproduce: {msg}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    settings = (ReproSettings.quick_settings if args.quick else ReproSettings.full)(args.params)
    if args.no_storm:
        settings = with_overrides(settings, storm=False)
    plots = have_matplotlib()
    if not plots:
        print(f"reach-ros reproduce: warning: {PLOT_INSTALL_HINT}", file=sys.stderr)
    try:
        result = run_reproduction(settings, _log)
    except (ConfigError, FileNotFoundError) as exc:
        print(f"reach-ros reproduce: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    written = write_outputs(result, out, plots)
    print(format_console(result))
    for path in written:
        print(f"wrote        {path}")
    if not plots:
        print(f"reach-ros reproduce: warning: {PLOT_INSTALL_HINT}", file=sys.stderr)
    if result.storm_skipped:
        print(f"reach-ros reproduce: note: Storm comparison skipped: {result.storm_skipped}",
              file=sys.stderr)
    return 0


# -- tables -------------------------------------------------------------------------------


def _fmt(x: float | None, spec: str = ".3g") -> str:
    return "" if x is None else format(x, spec)


def timing_rows(result: ReproResult) -> list[dict]:
    rows = []
    for t in result.timings:
        rows.append({
            "method": t.name,
            "steps": t.steps,
            "kernel_s": _fmt(t.kernel_seconds, ".4f"),
            "solve_s": _fmt(t.solve_seconds, ".4f"),
            "total_s": _fmt(t.total_seconds, ".4f"),
            "paper_path_kernel_s": _fmt(t.paper_path_kernel_seconds, ".3f"),
            "paper_path_solve_s": _fmt(t.paper_path_solve_seconds, ".4f"),
            "paper_path_total_s": _fmt(t.paper_path_seconds, ".3f"),
            "paper_reported_s": _fmt(t.paper_seconds, "g"),
            "paper_over_ours": _fmt(t.ratio, ".3g"),
            "paper_over_ours_configured": _fmt(t.ratio_configured, ".3g"),
            "cold_s": _fmt(t.cold_seconds, ".4f"),
            "warm_s": _fmt(t.warm_seconds, ".4f"),
            "paper_over_cold": _fmt(t.ratio_cold, ".3g"),
        })
    return rows


def storm_rows(result: ReproResult) -> list[dict]:
    rows = []
    for comp in result.storm:
        grid = f"Grid{comp.grid_counts[0]}"
        for c in comp.checks:
            rows.append({
                "grid": grid,
                "horizon": comp.horizon,
                "problem": c.problem,
                "storm_property": c.property,
                "checked_horizons": " ".join(map(str, c.horizons)),
                "max_abs_diff": f"{max(c.max_abs_diff):.3e}",
                "max_abs_diff_csr": f"{max(c.max_abs_diff_csr):.3e}",
                "our_dp_s": f"{c.dp_seconds:.4f}",
                "our_dp_csr_s": f"{c.dp_csr_seconds:.4f}",
                "storm_check_s": f"{c.storm_seconds:.4f}",
            })
    return rows


def storm_phase_rows(result: ReproResult) -> list[dict]:
    rows = []
    for comp in result.storm:
        grid = f"Grid{comp.grid_counts[0]}"
        ours_dp = sum(c.dp_seconds for c in comp.checks)
        storm_check = sum(c.storm_seconds for c in comp.checks)
        rows.append({
            "grid": grid,
            "horizon": comp.horizon,
            "states": int(np.prod(comp.grid_counts)) + 1,
            "choices": int(np.prod(comp.grid_counts)) * comp.n_actions + 1,
            "transitions": comp.n_transitions,
            "problems": len(comp.checks),
            "our_kernel_s": f"{result.storm_kernel_seconds.get(grid, 0.0):.4f}",
            "our_dp_total_s": f"{ours_dp:.4f}",
            "storm_expand_s": f"{comp.export_seconds.get('expand', 0.0):.4f}",
            "storm_arrays_s": f"{comp.export_seconds.get('arrays', 0.0):.4f}",
            "storm_matrix_s": f"{comp.export_seconds.get('matrix', 0.0):.4f}",
            "storm_model_s": f"{comp.export_seconds.get('model', 0.0):.4f}",
            "storm_build_total_s": f"{comp.build_seconds:.4f}",
            "storm_check_total_s": f"{storm_check:.4f}",
            "max_abs_diff": f"{comp.worst:.3e}",
        })
    return rows


def error_rows(e: ErrorCurves) -> list[dict]:
    rows = []
    for i, h in enumerate(e.horizons):
        row = {"steps_to_go": int(h)}
        row.update({name: f"{vals[i]:.6g}" for name, vals in e.errors.items()})
        rows.append(row)
    return rows


def _write_csv(path: Path, rows: list[dict]) -> Path:
    with path.open("w", newline="") as fh:
        if rows:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return path


def markdown_table(rows: list[dict]) -> str:
    if not rows:
        return "(none)\n"
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def render_report(result: ReproResult) -> str:
    s = result.settings
    f = result.findings
    m = result.machine
    parts = [
        f"# reach-ros reproduce{' --quick' if s.quick else ''}\n",
        f"Machine: {m.get('processor')} ({m.get('cpu_count')} cores), Python {m.get('python')}, "
        f"numpy {m.get('numpy')}, scipy {m.get('scipy')}, highspy {m.get('highspy')}, "
        f"stormpy {m.get('stormpy', 'not installed')}. Load average (1/5/15 min) during the "
        f"run: {m.get('load_average_1_5_15_min')}. Total {result.seconds:.1f} s.\n",
        f"Problem {s.problem}; parameters {s.params_file}.\n",
        f"## Error to {result.errors.reference} (two-norm over {result.errors.n_points} points)\n",
        markdown_table(error_rows(result.errors)),
        "\n## Findings\n",
        "```\n" + json.dumps(f.to_dict(), indent=2) + "\n```\n",
        *_aligned_report(result),
        f"\n## {s.error_horizon}-step timings (seconds)\n",
        markdown_table(timing_rows(result)),
        "\n## Storm\n",
    ]
    if result.storm_skipped:
        parts.append(f"Skipped: {result.storm_skipped}\n")
    else:
        parts += [markdown_table(storm_phase_rows(result)), "\n",
                  markdown_table(storm_rows(result))]
    return "\n".join(parts)


def _grid_only(findings: dict) -> dict:
    """The grid entries of a findings dict (the aligned-walls run has no RBFs)."""
    keep = ("mean_errors", "peak_step", "errors_grow", "errors_monotone", "finer_grids_closer",
            "grid_spread", "grid_ratio", "grid_spread_last", "best_grid")
    return {k: findings[k] for k in keep}


def _aligned_report(result: ReproResult) -> list[str]:
    if result.aligned_errors is None or result.aligned_findings is None:
        return []
    return [
        f"\n## Grids with the walls snapped outwards ({result.aligned_walls})\n",
        markdown_table(error_rows(result.aligned_errors)),
        "\n```\n" + json.dumps(_grid_only(result.aligned_findings.to_dict()), indent=2)
        + "\n```\n",
    ]


def finer_grids_finding(errors: ErrorCurves, holds: bool) -> str:
    """The console line of the paper's claim "finer grids are closer to the reference": what is
    compared, whether it holds, and where it fails first.

    Parameters
    ----------
    errors : ErrorCurves
        The two-norm distances to the reference per steps-to-go.
    holds : bool
        :attr:`Findings.finer_grids_closer`.

    Returns
    -------
    str
        One line naming the reference, the comparison, yes / no and the first failing pair.
    """
    grids = sorted((n for n in errors.errors if n.startswith("Grid")), key=lambda n: int(n[4:]))
    claim = (f"finding: finer grids closer to {errors.reference} (the paper's claim: at every "
             f"step N - k >= 1 each grid's two-norm distance to {errors.reference} is below the "
             "next coarser grid's): ")
    if holds:
        return claim + "yes (" + " < ".join(reversed(grids)) + " at every step)"
    for coarse, fine in zip(grids, grids[1:]):
        e_coarse, e_fine = errors.errors[coarse], errors.errors[fine]
        for k in range(1, len(e_fine)):
            if not e_fine[k] < e_coarse[k]:
                return claim + (f"no: {fine} is {e_fine[k]:.3g} from {errors.reference} at "
                                f"N - k = {int(errors.horizons[k])}, {coarse} {e_coarse[k]:.3g}"
                                " (why: docs/paper_reproduction.md, section 3)")
    return claim + "no"


def format_console(result: ReproResult) -> str:
    f = result.findings
    lines = [f"reproduction {'(quick) ' if result.settings.quick else ''}done in "
             f"{result.seconds:.1f} s"]
    last = {n: v[-1] for n, v in result.errors.errors.items()}
    lines.append(f"error at N-k = {result.errors.horizons[-1]}: " + ", ".join(
        f"{n} {v:.3g}" for n, v in last.items()))
    lines.append(finer_grids_finding(result.errors, f.finer_grids_closer))
    lines.append(f"finding: gridding less sensitive to the density than RBFs (the paper's claim): "
                 f"{'yes' if f.grid_less_sensitive else 'no'}: the mean errors of the grids "
                 f"spread over {f.grid_spread:.3g}, those of the RBFs over {f.rbf_spread:.3g}")
    for t in result.timings:
        if t.paper_seconds is not None:
            lines.append(f"timing: {t.name} {t.like_for_like_seconds:.3g} s here vs "
                         f"{t.paper_seconds:g} s in the paper (paper/ours {t.ratio:.3g})")
    for comp in result.storm:
        lines.append(f"storm: Grid{comp.grid_counts[0]} N = {comp.horizon}: max |ours - Storm| "
                     f"{comp.worst:.2e} over {len(comp.checks)} problems")
    return "\n".join(lines)


# -- figures ------------------------------------------------------------------------------


def plot_value_maps(result: ReproResult, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    vm = result.value_maps
    titles = list(vm.rows)
    ncol = len(vm.steps)
    fig, axes = plt.subplots(len(titles), ncol, figsize=(2.3 * ncol + 0.8, 2.3 * len(titles) + 0.4),
                             squeeze=False, constrained_layout=True)
    x0, y0, x1, y1 = vm.room
    image = None
    for r, title in enumerate(titles):
        for c, h in enumerate(vm.steps):
            ax = axes[r][c]
            image = ax.imshow(vm.rows[title][c], origin="lower", extent=(x0, x1, y0, y1),
                              vmin=0.0, vmax=1.0, cmap="viridis", interpolation="nearest")
            for wx0, wy0, wx1, wy1 in vm.walls:
                ax.add_patch(Rectangle((wx0, wy0), wx1 - wx0, wy1 - wy0, facecolor="white",
                                       edgecolor="black", linewidth=0.6))
            for tx0, ty0, tx1, ty1 in vm.target:
                ax.add_patch(Rectangle((tx0, ty0), tx1 - tx0, ty1 - ty0, fill=False,
                                       edgecolor="red", linewidth=1.0))
            ax.set_xticks([x0, (x0 + x1) / 2, x1])
            ax.set_yticks([y0, (y0 + y1) / 2, y1])
            ax.tick_params(labelsize=7)
            if r == 0:
                ax.set_title(f"k = N-{h}", fontsize=9)
            if c == 0:
                ax.set_ylabel(title, fontsize=8)
    fig.colorbar(image, ax=axes, shrink=0.8, label=f"{result.settings.problem} value")
    fig.suptitle(f"Room example, N = {vm.horizon} (walls white, target red)", fontsize=10)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def plot_errors(result: ReproResult, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(result.errors, f"{result.settings.problem}, room as configured")]
    if result.aligned_errors is not None:
        panels.append((result.aligned_errors, "grids, walls snapped to the coarsest cells"))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 3.8),
                             constrained_layout=True, squeeze=False)
    for ax, (e, title) in zip(axes[0], panels):
        for name, vals in e.errors.items():
            style = "-" if name.startswith("Grid") else "--"
            ax.plot(e.horizons, vals, style, marker=".", label=name)
        ax.set_xlabel("N - k (steps to go)")
        ax.set_ylabel(f"two-norm distance to {e.reference} ({e.n_points} points)")
        ax.set_title(title, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def write_outputs(result: ReproResult, out: Path, plots: bool = True) -> list[Path]:
    """Write every output file of the reproduction into ``out``; returns the paths."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    vm = result.value_maps
    np.savez_compressed(out / "value_maps.npz", steps=np.asarray(vm.steps), horizon=vm.horizon,
                        **{f"row{i}": v for i, v in enumerate(vm.rows.values())},
                        titles=np.asarray(list(vm.rows)))
    written.append(out / "value_maps.npz")
    written.append(_write_csv(out / "errors.csv", error_rows(result.errors)))
    if result.aligned_errors is not None:
        written.append(_write_csv(out / "errors_aligned_walls.csv",
                                  error_rows(result.aligned_errors)))
    written.append(_write_csv(out / "timings.csv", timing_rows(result)))
    if result.storm:
        written.append(_write_csv(out / "storm.csv", storm_rows(result)))
        written.append(_write_csv(out / "storm_phases.csv", storm_phase_rows(result)))
    if plots:
        written.append(plot_value_maps(result, out / "value_maps.png"))
        written.append(plot_errors(result, out / "errors.png"))
    summary = {
        "settings": result.settings.to_dict(),
        "machine": result.machine,
        "seconds": result.seconds,
        "findings": result.findings.to_dict(),
        "errors": {"reference": result.errors.reference, "n_points": result.errors.n_points,
                   "steps_to_go": result.errors.horizons.tolist(),
                   **{n: v.tolist() for n, v in result.errors.errors.items()}},
        "aligned_walls": result.aligned_walls,
        "aligned_errors": None if result.aligned_errors is None else {
            n: v.tolist() for n, v in result.aligned_errors.errors.items()},
        "aligned_findings": None if result.aligned_findings is None
        else _grid_only(result.aligned_findings.to_dict()),
        "timings": [t.to_dict() for t in result.timings],
        "value_map_seconds": vm.seconds,
        "storm": storm_rows(result),
        "storm_phases": storm_phase_rows(result),
        "storm_skipped": result.storm_skipped,
        "figures": plots,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    written.append(out / "summary.json")
    (out / "report.md").write_text(render_report(result))
    written.append(out / "report.md")
    return written
