"""reach_ros: probabilistic reachability tables for ROS 2.

The public API, from a parameters file to a served table::

    from reach_ros import load_params_file, build_model, solve, ValueTable

    cfg = load_params_file("config/paper_room.yaml")
    model = build_model(cfg)                   # grid, system, regions, masks, kernel
    table = solve(model, "reach_avoid_max")    # a ValueTable (values, policy, metadata)
    table.save("ra.npz"); ValueTable.load("ra.npz").value_at([[25.5, 10.5]], 100)

Names are imported on first use (PEP 562), so ``import reach_ros`` loads neither numpy nor
rclpy, Dask or numba; each name's home module is in :data:`PUBLIC`.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: public name -> the module that defines it
PUBLIC: dict[str, str] = {
    "ConfigError": "reach_ros.config",
    "ReachConfig": "reach_ros.config",
    "load_params_file": "reach_ros.config",
    "validate": "reach_ros.config",
    "Model": "reach_ros.model",
    "build_model": "reach_ros.model",
    "solve": "reach_ros.model",
    "solve_chunked": "reach_ros.large",
    "ValueTable": "reach_ros.core.tables",
    "ChunkedTable": "reach_ros.core.chunked",
    "Grid": "reach_ros.core.grid",
    "PROBLEMS": "reach_ros.core.problems",
    "SYSTEMS": "reach_ros.core.systems",
    "rollout": "reach_ros.core.simulate",
    "ProblemInstance": "reach_ros.core.solvers.instance",
    "ContinuousInstance": "reach_ros.core.solvers.instance",
}

__all__ = ["__version__", *PUBLIC]


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use (and keep it here)."""
    module = PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'reach_ros' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(PUBLIC))
