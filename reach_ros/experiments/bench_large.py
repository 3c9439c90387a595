"""``reach-ros bench --suite large``: the blocked DP into a chunked table against the in-memory
DP into ``.npz``, on square sites at 0.5 m cells (issue 13); numbers, never assertions.

Each case runs in a fresh process (``python -m reach_ros.experiments.bench_large --case``), so
that its peak RSS (``ru_maxrss``) is its own; both engines solve the same model (the paper's
robot, swept semantics, 0.5 m robot, N = 100, ``reach_avoid_max`` to a 20 m x 20 m target in a
corner, two walls) and write their table to disk, and the time is kernel build + DP + write.
Every ratio is against the in-memory case measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .common import Row, paper_config

#: cells of the sites measured (side = sqrt(cells)); the in-memory DP only up to MEMORY_MAX
QUICK_CELLS = (250_000, 1_000_000)
FULL_CELLS = (1_000_000, 10_000_000, 40_000_000)
MEMORY_MAX_CELLS = 10_000_000
PROBLEM = "reach_avoid_max"


def site_config(cells: int, horizon: int, engine: str = "auto"):
    """The benchmark site with about ``cells`` cells of 0.5 m.

    Parameters
    ----------
    cells : int
        Target cell count.
    horizon : int
        N.
    engine : str
        ``compute.engine``.

    Returns
    -------
    reach_ros.config.ReachConfig
        The configuration (``max_cells`` raised to the site).
    """
    side = math.isqrt(cells)
    size = side * 0.5
    return paper_config().replace(**{
        "grid.size": [size, size], "grid.resolution": 0.5, "horizon": horizon,
        "default_horizon": min(horizon, 20), "max_cells": side * side,
        "compute.engine": engine, "problems": [PROBLEM],
        "safe_set.boxes": [0.0, 0.0, size, size],
        "obstacles.boxes": [0.0, 0.6 * size, 0.6 * size, 0.6 * size + 1.0,
                            0.4 * size, 0.3 * size, size, 0.3 * size + 1.0],
        "target.boxes": [0.0, size - 20.0, 20.0, size],
    })


def _report(done: int, total: int) -> None:
    if done % 10 == 0 or done == total:
        print(f"step {done}/{total} at {time.strftime('%H:%M:%S')}", file=sys.stderr,
              flush=True)


def run_case(engine: str, cells: int, horizon: int, out: Path, scheduler: str | None) -> dict:
    """Build, solve and write one table in this process; time, peak RSS and table bytes.

    Parameters
    ----------
    engine : str
        ``memory`` (``reach_ros.model.solve`` then ``ValueTable.save``) or ``blocked``
        (:func:`reach_ros.large.solve_chunked`, float32 values).
    cells : int
        Site size.
    horizon : int
        N.
    out : pathlib.Path
        Directory for the table.
    scheduler : str or None
        ``compute.scheduler`` of the blocked engine.

    Returns
    -------
    dict
        ``seconds``, ``cpu_s`` (this process's CPU time: on a shared machine the fairer
        comparison), ``kernel_s``, ``peak_rss_mb``, ``table_mb``, ``cells`` (progress every
        ten stages on stderr).
    """
    from ..model import build_model, solve

    t0 = time.perf_counter()
    model = build_model(site_config(cells, horizon, engine))
    t1 = time.perf_counter()
    if engine == "memory":
        path = solve(model, PROBLEM, horizon, progress=_report).save(out / "table.npz")
        size = path.stat().st_size
    else:
        from ..large import solve_chunked

        table = solve_chunked(model, PROBLEM, out / "table.zarr", horizon, scheduler=scheduler,
                              progress=_report)
        size = table.nbytes_on_disk()
    t2 = time.perf_counter()
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {"engine": engine, "cells": model.grid.n_cells, "seconds": t2 - t0,
            "cpu_s": usage.ru_utime + usage.ru_stime,
            "kernel_s": t1 - t0, "dp_and_write_s": t2 - t1,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "table_mb": size / 2**20, "scheduler": scheduler or "threads"}


def _fresh(engine: str, cells: int, horizon: int, scheduler: str | None,
           timeout: float | None) -> dict:
    out = Path(tempfile.mkdtemp(prefix="reach_bench_large_"))
    cmd = [sys.executable, "-m", "reach_ros.experiments.bench_large", "--case", engine,
           "--cells", str(cells), "--horizon", str(horizon), "--out", str(out)]
    if scheduler:
        cmd += ["--scheduler", scheduler]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0:
            return {"engine": engine, "cells": cells, "error": proc.stderr[-500:]}
        return json.loads(proc.stdout.strip().splitlines()[-1])
    except subprocess.TimeoutExpired:
        return {"engine": engine, "cells": cells, "error": f"did not finish in {timeout} s"}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def bench_large(quick: bool = False, timeout: float | None = None) -> list[Row]:
    """Both engines per site size (the in-memory one up to :data:`MEMORY_MAX_CELLS`).

    Parameters
    ----------
    quick : bool
        Smaller sites and N = 20.
    timeout : float or None
        Seconds per case.

    Returns
    -------
    list of Row
        One row per case; blocked rows carry ``over_memory`` (time ratio) where both ran.
    """
    horizon = 20 if quick else 100
    rows: list[Row] = []
    for cells in (QUICK_CELLS if quick else FULL_CELLS):
        base = None
        if cells <= MEMORY_MAX_CELLS:
            base = _fresh("memory", cells, horizon, None, timeout)
            rows.append(_row(base, horizon))
        for scheduler in ((None, "local") if cells == (QUICK_CELLS if quick else FULL_CELLS)[0]
                          else (None,)):
            res = _fresh("blocked", cells, horizon, scheduler, timeout)
            row = _row(res, horizon)
            if base is not None and "seconds" in base and "seconds" in res:
                row.notes["over_memory"] = res["seconds"] / base["seconds"]
                row.notes["rss_over_memory"] = res["peak_rss_mb"] / base["peak_rss_mb"]
            rows.append(row)
    return rows


def _row(res: dict, horizon: int) -> Row:
    name = f"site {res['cells']:.2g} cells N={horizon} {res['engine']}"
    if res["engine"] == "blocked":
        name += f" ({res.get('scheduler', '')})"
    if "error" in res:
        return Row(name, float("nan"), 0.0, {"error": res["error"]})
    notes = {k: res[k] for k in ("kernel_s", "dp_and_write_s", "cpu_s", "table_mb")}
    return Row(name, res["seconds"], res["peak_rss_mb"], notes)


def main(argv: list[str] | None = None) -> int:
    """One case in this process (JSON on stdout), or the whole suite.

    Parameters
    ----------
    argv : list of str or None
        Command-line arguments.

    Returns
    -------
    int
        Exit status.
    """
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--case", choices=("memory", "blocked"))
    p.add_argument("--cells", type=int, default=1_000_000)
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--out", type=Path)
    p.add_argument("--scheduler")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case, args.cells, args.horizon, args.out,
                                  args.scheduler)))
        return 0
    from .bench import format_rows

    print(format_rows(bench_large(args.quick)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
