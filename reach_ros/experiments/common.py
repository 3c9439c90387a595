"""What every experiment shares: the paper's numbers, one timer, one row type, one distance.

* :data:`PAPER_SECONDS` - the paper's reported 20-step times (section 5, laptop i7);
* :func:`paper_params_file` / :func:`paper_config` - ``config/paper_room.yaml`` from the source
  tree or an install;
* :func:`measure` - median wall time of repeated runs, and optionally the traced peak memory;
* :class:`Row` - one benchmark result;
* :func:`two_norm_errors` - the paper's figure's distance, at the reference's cell centres;
* :func:`cold_and_warm` - build + first solve in a fresh process (cold) and a second solve
  there (warm), so that no kernel preparation (CSR expansion, FFT plan) of an earlier run
  hides in a "kernel + DP" time.
"""

from __future__ import annotations

import gc
import json
import statistics
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ReachConfig, load_params_file
from ..core.tables import ValueTable

__all__ = [
    "PAPER_SECONDS",
    "Row",
    "cold_and_warm",
    "measure",
    "paper_config",
    "paper_params_file",
    "two_norm_errors",
]

#: the paper's reported 20-step computation times (seconds, laptop i7), section 5
PAPER_SECONDS: dict[str, float] = {"Grid100": 90.0, "Grid25": 4.0, "RBF5": 27.0, "RBF20": 5355.0}


def paper_params_file(file: str = "paper_room.yaml") -> Path:
    """``config/<file>`` (default the paper's room): from the source tree, else the installed
    share directory."""
    name = Path("config") / file
    candidates = [Path(__file__).resolve().parents[2] / name,
                  Path(sys.prefix) / "share" / "reach_ros" / name]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("reach_ros")) / name)
    except Exception:  # noqa: BLE001 - ament_index is optional here; any failure = not found
        pass
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"config/{file} not found (looked in " + ", ".join(map(str, candidates)) + ")"
    )


def paper_config() -> ReachConfig:
    """The paper room's parameters (:func:`paper_params_file`), as shipped."""
    return load_params_file(paper_params_file())


@dataclass
class Row:
    """One benchmark result: ``seconds`` (warm, the median of repeated runs), the traced peak
    memory, and notes (``cold_s`` where measured, ratios, the paper's number)."""

    name: str
    seconds: float
    peak_mb: float = 0.0
    notes: dict = field(default_factory=dict)


def measure(fn: Callable[[], Any], repeat: int = 1, trace: bool = True
            ) -> tuple[Any, float, float]:
    """Run ``fn``: median wall time of ``repeat`` untraced runs, then (with ``trace``) the
    peak traced memory (MB) of one more run under tracemalloc (tracing slows allocations, so
    it is not timed). Returns ``(last result, seconds, peak MB)``."""
    times = []
    out = None
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    peak = 0.0
    if trace:
        gc.collect()
        tracemalloc.start()
        try:
            out = fn()
            peak = tracemalloc.get_traced_memory()[1] / 2**20
        finally:
            tracemalloc.stop()
    return out, statistics.median(times), peak


def two_norm_errors(table: ValueTable, reference: ValueTable, horizon: int) -> np.ndarray:
    """``||V_h(points) - V^ref_h(points)||_2`` for h = 0..horizon, points = reference centres.

    A gridded table is looked up at the points (value of the containing cell); the paper's
    figure evaluates every approximation at 100 x 100 points this way.
    """
    points = reference.grid.centres()
    out = np.empty(horizon + 1)
    for h in range(horizon + 1):
        out[h] = float(np.linalg.norm(table.value_at(points, h) - reference.values_at(h)
                                      .reshape(-1)))
    return out


_COLD = """
import json, sys, time
t_import = time.perf_counter()
from reach_ros.config import load_params_file
from reach_ros.model import build_model, solve
job = json.loads(sys.argv[1])
cfg = load_params_file(job["params_file"])
if job["paper_semantics"]:
    cfg = cfg.with_paper_semantics()
cfg = cfg.replace(**job["changes"])
t0 = time.perf_counter()
model = build_model(cfg)
t1 = time.perf_counter()
solve(model, job["problem"], job["horizon"], job["method"])
t2 = time.perf_counter()
solve(model, job["problem"], job["horizon"], job["method"])
t3 = time.perf_counter()
print(json.dumps({"kernel_s": t1 - t0, "first_solve_s": t2 - t1, "cold_s": t2 - t0,
                  "warm_s": t3 - t2}))
"""


def cold_and_warm(params_file: str | Path, changes: dict, problem: str, horizon: int,
                  method: str, paper_semantics: bool = True) -> dict[str, float]:
    """Build + first solve in a fresh Python process (cold), then a second solve there (warm).

    Imports are excluded; ``cold_s`` = model build (kernel) + the first solve, which includes
    every lazy preparation of the kernel; ``warm_s`` = the second solve on the same model.
    """
    job = {"params_file": str(params_file), "changes": changes, "problem": problem,
           "horizon": int(horizon), "method": method, "paper_semantics": paper_semantics}
    out = subprocess.run([sys.executable, "-c", _COLD, json.dumps(job)], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])
