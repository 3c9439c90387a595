"""``reach-ros compute PARAMS_FILE --problem NAME [--horizon N] [--method M] [--out FILE]``.

An ``--out`` ending in ``.zarr`` runs the blocked DP into a chunked table (issue 13;
``compute.*`` and ``table.*`` from the parameters file), any other the in-memory DP into
``.npz``; without ``--out`` the engine is ``compute.engine``'s (a blocked table then lives in a
scratch directory for the summary). The engine and why are said on stderr.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from ..config import METHODS, ConfigError, load_params_file
from ..core.chunked import TableStoreError
from ..core.problems import PROBLEMS
from ..core.solvers.blocked import SchedulerError
from ..core.solvers.crop import crop_summary
from ..core.solvers.lp import LPError
from ..large import solve_chunked
from ..limits import check_grid, configured_decision
from ..mapio import MapFormatError
from ..model import build_model, environment_config, load_environment_map, solve
from .info import engine_line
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
        f"solved on    {crop_summary(table.metadata)}",
        f"engine       {engine_line(table.metadata)}",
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


def _effective(cfg, args: argparse.Namespace):
    """The configuration with the command line's horizon and method."""
    changes = {}
    if args.horizon is not None:
        changes.update(horizon=args.horizon, default_horizon=0)
    if args.method is not None:
        changes["method"] = args.method
    return cfg.replace(**changes) if changes else cfg


def _engine_note(engine: str, why: str, args: argparse.Namespace) -> None:
    """Say on stderr which engine runs: the one ``--out``'s suffix asks for, or the rule's."""
    asked = None if not args.out else "blocked" if _zarr(args.out) else "memory"
    if asked is None or asked == engine:
        print(f"reach-ros: engine {engine}: {why}", file=sys.stderr)
    elif asked == "memory":
        print(f"reach-ros: note: compute.engine chooses the blocked DP here ({why}); computing "
              "in memory for the .npz asked for (--out X.zarr writes its chunked table)",
              file=sys.stderr)
    else:
        print(f"reach-ros: engine blocked, for the chunked table --out asks for (compute.engine "
              f"alone would choose memory: {why})", file=sys.stderr)


def _zarr(path: str) -> bool:
    return path.rstrip("/").endswith(".zarr")


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="reach_ros_compute_") as scratch:
        return _run(args, t0, Path(scratch))


def _run(args: argparse.Namespace, t0: float, scratch: Path) -> int:
    """``run`` with a scratch directory: the blocked DP without ``--out`` writes its chunked
    table there (removed after the summary)."""
    try:
        cfg = load_params_file(args.params_file)
        if args.horizon is not None and args.horizon < 1:
            raise ConfigError("--horizon", "horizon", "a positive integer", args.horizon)
        problem = args.problem or cfg["problems"][0]
        occupancy = load_environment_map(cfg)
        # the map's grid where it defines it, with the command line's horizon and method
        effective = _effective(environment_config(cfg, occupancy), args)
        cells = check_grid(effective)
        engine, why = configured_decision(effective, cells)
        _engine_note(engine, why, args)
        model = build_model(cfg, occupancy)
        for warning in model.warnings:
            print(f"reach-ros: warning: {warning}", file=sys.stderr)
        progress = StderrProgress(f"{problem} ({args.method or cfg['method']})")
        chunked = _zarr(args.out) if args.out else engine == "blocked"
        if chunked:
            if (args.method or cfg["method"]) != "dp":
                raise ConfigError("--out", "method", "dp for a chunked (.zarr) table",
                                  args.method or cfg["method"])
            table = solve_chunked(
                model, problem, args.out or scratch / f"{problem}.zarr", args.horizon,
                scheduler=cfg["compute.scheduler"], block=cfg["compute.block"],
                chunk=cfg["table.chunk"], value_dtype=cfg["table.values_dtype"],
                keep_horizons=cfg["table.keep_horizons"] or None, progress=progress)
        else:
            table = solve(model, problem, args.horizon, args.method, progress)
    except (ConfigError, MapFormatError, LPError, SchedulerError, TableStoreError) as exc:
        print(f"reach-ros: error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(table, model, time.perf_counter() - t0))
    if chunked and args.out:
        print(f"wrote        {table.path} ({table.nbytes_on_disk() / 2**20:.1f} MiB)")
    elif args.out:
        path = table.save(args.out)
        print(f"wrote        {path}")
    return 0
