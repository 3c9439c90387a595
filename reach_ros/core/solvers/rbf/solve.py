"""The RBF LP approximation evaluated on a grid, as a :class:`ValueTable` (docs/rbf.md)."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from ...motion import path_clear
from ...tables import ValueTable, base_metadata
from ..highs import highs_version
from ..instance import ContinuousInstance, Progress
from ..settings import resolve_settings
from .fit import MotionFn, fit_rbf
from .lp import RBF_TOLERANCE
from .settings import RBFSettings

__all__ = ["solve_rbf"]


def solve_rbf(
    instance: ContinuousInstance,
    settings: RBFSettings | None = None,
    *,
    actions: np.ndarray | None = None,
    metadata: dict | None = None,
    progress: Progress | None = None,
    box: tuple[Sequence[float], Sequence[float]] | None = None,
    **overrides,
) -> ValueTable:
    """The paper's RBF LP approximation, evaluated on the cell centres of ``grid``.

    Parameters
    ----------
    instance : ContinuousInstance
        The problem, the sampled dynamics, A and T as continuous regions, the grid where the
        table is evaluated, and N.
    settings : RBFSettings or None
        Basis, sampling and path semantics (default :class:`RBFSettings`). With ``path =
        'swept'`` a sampled transition counts only if its motion (``system.path`` with
        ``substeps``) crosses gridded safe cells alone, as in the swept kernels.
    actions : numpy.ndarray or None
        The action list stored in the table (default: ``system.actions``).
    metadata : dict or None
        Extra metadata merged into the table's.
    progress : callable or None
        ``progress(done, total)`` after each stage.
    box : tuple or None
        ``(lower, upper)`` of the state box that carries the centres (default: ``grid``'s
        bounding box).
    **overrides
        Fields of :class:`RBFSettings` to replace.

    Returns
    -------
    ValueTable
        Method ``"rbf"``, the settings under ``metadata["rbf"]`` and the HiGHS statistics
        under ``metadata["solver"]``. :class:`reach_ros.core.solvers.highs.LPError` if an LP is not
        solved to optimality, ``ValueError`` for bad settings.
    """
    cfg = resolve_settings(RBFSettings, settings, overrides)
    prob, system, grid, horizon = instance.problem, instance.system, instance.grid, instance.horizon
    safe_region, target_region = instance.safe_region, instance.target_region
    t0 = time.perf_counter()
    safe_mask = safe_region.mask(grid)
    target_mask = target_region.mask(grid)
    motion: MotionFn | None = None
    if cfg.path == "swept":
        def motion(x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
            return path_clear(grid, safe_mask, system.path(x, u, w, cfg.substeps))
    lower, upper = box if box is not None else (grid.origin, grid.upper)
    approx = fit_rbf(prob, system, safe_region, target_region, lower, upper, horizon, cfg,
                     progress=progress, motion=motion)
    if actions is None:
        actions = system.actions
    actions = np.asarray(actions, float).reshape(system.n_actions, -1)
    stages = sorted(approx.info["stages"], key=lambda s: s["k"])
    meta = base_metadata(grid, prob.name, approx.horizon, method="rbf")
    meta.update(metadata or {})
    meta["method"] = "rbf"
    meta["rbf"] = {
        **approx.basis.to_dict(),
        **cfg.to_metadata(),
        "inputs_per_state": approx.info["inputs_per_state"],
        "input_sampling": "distinct actions per state, uniform without replacement",
        "objective": "sample average over the sampled states (uniform c on the continue set)",
        "clip": "V_{k+1} at successors and the table values are clipped to [0, 1]",
    }
    meta["solver"] = {
        "name": "highs",
        "version": highs_version(),
        "algorithm": "dual simplex, warm-started across stages",
        "feasibility_tolerance": RBF_TOLERANCE,
        "status": ", ".join(sorted({s for st in stages for s in st["status"]})) if stages
        else "no stages",
        "lps": int(approx.info["lps_per_stage"] * len(stages)),
        "objective": float(sum(s["objective"] for s in stages)),
        "iterations": int(sum(s["iterations"] for s in stages)),
        "seconds": float(sum(s["seconds"] for s in stages)),
        "fit_seconds": float(approx.info["seconds"]),
        "stages": {
            "k": [s["k"] for s in stages],
            "objective": [float(s["objective"]) for s in stages],
            "iterations": [int(s["iterations"]) for s in stages],
            "seconds": [round(float(s["seconds"]), 6) for s in stages],
        },
    }
    table = approx.table(grid, safe_mask, target_mask, actions, meta, cfg.tie_tol)
    table.metadata["solver"]["wall_seconds"] = time.perf_counter() - t0
    return table
