"""``reach-ros bench [--suite grid,site,lp,node] [--quick]``: measured numbers and ratios."""

from __future__ import annotations

import argparse
import json
import sys

SUITES = ("grid", "site", "lp", "node", "physics")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmark kernels, DP, LP/RBF and the node")
    p.add_argument("--suite", default="grid,site,lp",
                   help=f"comma-separated suites from {','.join(SUITES)} (default grid,site,lp)")
    p.add_argument("--quick", action="store_true", help="smaller cases, for a smoke run")
    p.add_argument("--json", help="also write the rows as JSON to this file")
    p.set_defaults(func=run)


def run_node_bench(quick: bool) -> int:
    """The node's latency/start-up benchmark lives in the repository's bench/ folder."""
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "bench" / "node_latency.py"
    if not script.exists():
        print(f"reach-ros: error: {script} not found; run the node suite from a source checkout",
              file=sys.stderr)
        return 2
    cmd = [sys.executable, str(script)] + (["--calls", "300"] if quick else [])
    return subprocess.call(cmd)


def run(args: argparse.Namespace) -> int:
    from .. import bench

    suites = [s.strip() for s in args.suite.split(",") if s.strip()]
    unknown = sorted(set(suites) - set(SUITES))
    if unknown:
        print(f"reach-ros: error: unknown suite {unknown[0]!r}; expected {SUITES}",
              file=sys.stderr)
        return 2
    rows: list[bench.Row] = []
    for suite in suites:
        print(f"== {suite} ==", file=sys.stderr, flush=True)
        if suite == "grid":
            new = bench.bench_grids(args.quick)
        elif suite == "site":
            new = bench.bench_large_site(args.quick)
        elif suite == "physics":
            from ..bench_physics import bench_physics

            new = bench_physics(args.quick)
        elif suite == "lp":
            from ..bench_lp import bench_lp_rbf

            new = [bench.Row(r["name"], r["seconds"], r.get("peak_mb", 0.0),
                             {k: v for k, v in r.items()
                              if k not in ("name", "seconds", "peak_mb")})
                   for r in bench_lp_rbf(quick=args.quick)]
        else:
            rc = run_node_bench(args.quick)
            if rc:
                return rc
            continue
        print(bench.format_rows(new), flush=True)
        rows += new
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([r.__dict__ for r in rows], fh, indent=2, default=str)
    return 0
