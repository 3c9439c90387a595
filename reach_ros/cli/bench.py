"""``reach-ros bench [--suite grid,site,lp,map,physics,bounds,large,node,heading,shield,
campaign] [--quick]``.

Measured numbers.

Every suite lives in :mod:`reach_ros.experiments` and returns
:class:`reach_ros.experiments.common.Row` objects; the node, shield and campaign suites run
:mod:`reach_ros.experiments.node_latency`, :mod:`reach_ros.experiments.bench_shield` and
:mod:`reach_ros.experiments.campaign` (issue 22's hardening campaign: every answer of the
node checked against offline tables) in their own processes (they start nodes and DDS).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

SUITES = ("grid", "site", "lp", "map", "node", "physics", "bounds", "large", "heading", "shield",
          "campaign")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmark kernels, DP, LP/RBF, real maps and the node")
    p.add_argument("--suite", default="grid,site,lp",
                   help=f"comma-separated suites from {','.join(SUITES)} (default grid,site,lp)")
    p.add_argument("--quick", action="store_true", help="smaller cases, for a smoke run")
    p.add_argument("--full", action="store_true",
                   help="physics and bounds: the unicycle on its shipped grid (0.25 m x 36 "
                        "yaw bins; physics: minutes and about 3 GB; bounds: see "
                        "docs/benchmarks.md) instead of the coarse 0.25 m x 24 (physics) or "
                        "1 m x 16 (bounds)")
    p.add_argument("--unicycle-grid", metavar="RES,YAW_BINS", type=_unicycle_grid,
                   help="physics and bounds: the unicycle on this grid, e.g. 0.5,16 "
                        "(overrides --full)")
    p.add_argument("--json", help="also write the rows as JSON to this file")
    p.set_defaults(func=run)


def _unicycle_grid(text: str) -> tuple[float, int]:
    """``RES,YAW_BINS`` as (metres, bins)."""
    try:
        res, bins = text.split(",")
        out = (float(res), int(bins))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected RES,YAW_BINS (a cell side in metres and a bin count), got {text!r}"
        ) from None
    if not (out[0] > 0 and out[1] >= 1):
        raise argparse.ArgumentTypeError(f"expected a positive resolution and at least one yaw "
                                         f"bin, got {text!r}")
    return out


def run_node_bench(quick: bool) -> int:
    """The node's latency/start-up benchmark, shipped in the package."""
    cmd = [sys.executable, "-m", "reach_ros.experiments.node_latency"]
    return subprocess.call(cmd + (["--calls", "300"] if quick else []))


def run_shield_bench(quick: bool) -> int:
    """The shield's latency against a relay, closed loop and Q of the command, shipped in the
    package (docs/benchmarks.md, "Shield")."""
    cmd = [sys.executable, "-m", "reach_ros.experiments.bench_shield"]
    return subprocess.call(cmd + (["--quick"] if quick else []))


def run_campaign_bench(quick: bool) -> int:
    """The hardening campaign against the node (its JSON summary and table on stdout)."""
    cmd = [sys.executable, "-m", "reach_ros.experiments.campaign"]
    return subprocess.call(cmd + (["--quick"] if quick else []))


def run(args: argparse.Namespace) -> int:
    from ..experiments import bench
    from ..experiments.common import Row

    suites = [s.strip() for s in args.suite.split(",") if s.strip()]
    unknown = sorted(set(suites) - set(SUITES))
    if unknown:
        print(f"reach-ros: error: unknown suite {unknown[0]!r}; expected {SUITES}",
              file=sys.stderr)
        return 2
    from ..core.compiled import warm_up

    warm_up()  # compiled loops load once here, not inside the first timed solve
    rows: list[Row] = []
    for suite in suites:
        print(f"== {suite} ==", file=sys.stderr, flush=True)
        if suite == "grid":
            new = bench.bench_grids(args.quick)
        elif suite == "site":
            new = bench.bench_large_site(args.quick)
        elif suite == "large":
            from ..experiments.bench_large import bench_large

            new = bench_large(args.quick)
        elif suite == "bounds":
            from ..experiments.bench_bounds import UNICYCLE_BOUNDS_COARSE, bench_bounds
            from ..experiments.bench_physics import UNICYCLE_SHIPPED

            grid = args.unicycle_grid or (UNICYCLE_SHIPPED if args.full
                                          else UNICYCLE_BOUNDS_COARSE)
            new = bench_bounds(args.quick, unicycle_grid=grid)
        elif suite == "heading":
            from ..experiments.bench_heading import bench_heading

            new = bench_heading(args.quick)
        elif suite == "physics":
            from ..experiments.bench_physics import (
                UNICYCLE_COARSE,
                UNICYCLE_SHIPPED,
                bench_physics,
            )

            grid = args.unicycle_grid or (UNICYCLE_SHIPPED if args.full else UNICYCLE_COARSE)
            new = bench_physics(args.quick, grid)
        elif suite == "lp":
            from ..experiments.bench_lp import bench_lp_rbf

            new = bench_lp_rbf(quick=args.quick)
        elif suite == "map":
            from ..experiments.bench_maps import bench_map

            new = bench_map(args.quick)
        elif suite in ("shield", "campaign"):
            rc = (run_shield_bench if suite == "shield" else run_campaign_bench)(args.quick)
            if rc:
                return rc
            continue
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
