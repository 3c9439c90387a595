"""``reach-ros compute PARAMS_FILE --problem NAME [--horizon N] [--method M] [--out FILE]``.

An ``--out`` ending in ``.zarr`` runs the blocked DP into a chunked table (issue 13;
``compute.*`` and ``table.*`` from the parameters file), any other the in-memory DP into
``.npz``.
"""

from __future__ import annotations

import argparse
import sys
import time

from ..config import METHODS, ConfigError, load_params_file
from ..core.chunked import TableStoreError
from ..core.problems import PROBLEMS
from ..core.solvers.blocked import SchedulerError
from ..core.solvers.lp import LPError
from ..large import solve_chunked
from ..limits import check_grid
from ..mapio import MapFormatError
from ..model import build_model, solve
from .progress import StderrProgress


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compute", help="compute a value table from a parameters file")
    p.add_argument("params_file", help="ROS 2 parameters file (reach_node: ros__parameters:)")
    p.add_argument("--problem", choices=PROBLEMS, help="problem (default: the file's first)")
    p.add_argument("--horizon", type=int, help="N (default: the file's horizon)")
    p.add_argument("--method", choices=METHODS, help="solver (default: the file's method)")
    p.add_argument("--out", help="write the table to this .npz file (a .zarr directory: the "
                                 "blocked DP into a chunked table)")
    p.set_defaults(func=run)


def format_summary(table, model, seconds: float) -> str:
    s = table.summary()
    g = model.grid
    k = table.metadata.get("kernel", {})
    lines = [
        f"problem      {s['problem']} (horizon N = {s['horizon']}, method "
        f"{table.metadata.get('method')})",
        f"grid         {' x '.join(map(str, g.counts))} cells of {g.resolution[0]:g} m"
        f"{' x ' + format(g.resolution[2], '.4g') + ' rad (yaw)' if g.ndim == 3 else ''}, origin "
        f"({g.origin[0]:g}, {g.origin[1]:g}); safe {s['safe_cells']} cells, target "
        f"{s['target_cells']} cells",
        f"system       {model.system.to_dict()}",
        "kernel       {} ({})".format(
            k.get("method"), ", ".join(f"{a}={b}" for a, b in k.items() if a != "method")
        ),
        f"time         kernel {model.kernel_seconds:.3f} s, solve "
        f"{table.metadata.get('compute_seconds', 0.0):.3f} s, total {seconds:.3f} s",
        "safe set     fraction with V_0 >= 0.5: {:.3f}   >= 0.9: {:.3f}   >= 0.99: {:.3f}".format(
            s["frac_safe_V0_ge_0.5"], s["frac_safe_V0_ge_0.9"], s["frac_safe_V0_ge_0.99"]
        ),
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    try:
        cfg = load_params_file(args.params_file)
        if args.horizon is not None and args.horizon < 1:
            raise ConfigError("--horizon", "horizon", "a positive integer", args.horizon)
        problem = args.problem or cfg["problems"][0]
        check_grid(cfg if args.horizon is None else cfg.replace(horizon=args.horizon,
                                                                default_horizon=0))
        model = build_model(cfg)
        progress = StderrProgress(f"{problem} ({args.method or cfg['method']})")
        chunked = bool(args.out) and args.out.rstrip("/").endswith(".zarr")
        if chunked:
            if (args.method or cfg["method"]) != "dp":
                raise ConfigError("--out", "method", "dp for a chunked (.zarr) table",
                                  args.method or cfg["method"])
            table = solve_chunked(
                model, problem, args.out, args.horizon, scheduler=cfg["compute.scheduler"],
                block=cfg["compute.block"], chunk=cfg["table.chunk"],
                value_dtype=cfg["table.values_dtype"],
                keep_horizons=cfg["table.keep_horizons"] or None, progress=progress)
        else:
            table = solve(model, problem, args.horizon, args.method, progress)
    except (ConfigError, MapFormatError, LPError, SchedulerError, TableStoreError) as exc:
        print(f"reach-ros: error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(table, model, time.perf_counter() - t0))
    if chunked:
        print(f"wrote        {table.path} ({table.nbytes_on_disk() / 2**20:.1f} MiB)")
    elif args.out:
        path = table.save(args.out)
        print(f"wrote        {path}")
    return 0
