"""Tables of large sites: the blocked DP of a model straight into a chunked table (issue 13).

:func:`solve_chunked` is :func:`reach_ros.model.solve` for tables that outgrow memory: the
same crop to the continue set, the blocked DP (:mod:`reach_ros.core.solvers.blocked`) on Dask, and
each stage written into a chunked table (:mod:`reach_ros.core.chunked`) that is published
only when complete. :func:`reach_ros.limits.choose_engine` decides between it and the
in-memory DP by size.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from .core.chunked import ChunkedTable, ChunkedTableWriter
from .core.problems import Problem, check_horizon
from .core.solvers.blocked import connect, solve_blocked
from .core.solvers.instance import Progress
from .core.tables import base_metadata
from .frames import interface_actions
from .model import Model, problem_instance, table_metadata

__all__ = ["solve_chunked"]


def solve_chunked(
    model: Model,
    problem: str,
    path: str | os.PathLike,
    horizon: int | None = None,
    scheduler: str | None = None,
    block: int = 0,
    chunk: int = 512,
    value_dtype: str = "float32",
    keep_horizons: list[int] | None = None,
    progress: Progress | None = None,
    workers: int | None = None,
) -> ChunkedTable:
    """Solve ``problem`` by the blocked DP into the chunked table ``path``.

    Parameters
    ----------
    model : Model
        The model (a stencil kernel on a 2-D grid).
    problem : str
        The problem name.
    path : str or os.PathLike
        The ``.zarr`` table to publish (an older table there stays until then).
    horizon : int or None
        N (default: the configured one).
    scheduler : str or None
        ``compute.scheduler`` (:func:`reach_ros.core.solvers.blocked.connect`).
    block : int
        DP block side in cells (0: :func:`reach_ros.core.solvers.blocked.auto_block`).
    chunk : int
        Table chunk side in cells.
    value_dtype : str
        ``float32`` (rounded down) or ``float64``.
    keep_horizons : list of int or None
        Horizons whose V is stored (plus N); None: all.
    progress : callable or None
        ``progress(done, total)`` per stage.
    workers : int or None
        Threads or local workers.

    Returns
    -------
    ChunkedTable
        The published table, opened.

    Raises
    ------
    ValueError
        ``bounds.mode`` asks for sound bounds (not computed blockwise), or the kernel has no
        finite reach; :class:`reach_ros.core.solvers.blocked.SchedulerError`,
        :class:`reach_ros.core.chunked.TableStoreError` as their names say.
    """
    if model.config["bounds.mode"] != "none":
        raise ValueError("bounds.mode: the blocked DP (compute.engine) computes no sound bounds;"
                         " set bounds.mode none, or compute.engine memory for a table that fits")
    n = check_horizon(model.config["horizon"] if horizon is None else horizon)
    prob = Problem(problem)
    actions, _ = interface_actions(model.system)
    inst, box = problem_instance(model, problem, n)
    meta = base_metadata(model.grid, problem, n, method="dp-blocked")
    meta["kernel"] = model.kernel.to_dict()
    meta.update(table_metadata(model, problem))
    meta["engine"] = "blocked"
    if box is not None:
        meta["crop"] = {"start": list(box.start), "counts": list(box.grid.counts)}
    writer = ChunkedTableWriter(Path(path), model.grid, n, actions, model.safe_mask,
                                model.target_mask, meta, keep_horizons, chunk, value_dtype)
    final, ones, _ = prob.sets(model.safe_mask, model.target_mask)

    def write(kind: str, k: int, array: np.ndarray) -> None:
        if kind == "values" and not writer.wants_values(k):
            return
        if box is not None:
            if kind == "values":
                full = (final if k == n else ones).astype(float)
            else:
                full = np.full(model.grid.shape, -1, np.int16)
            box.cut(full)[...] = array
            array = full
        (writer.write_values if kind == "values" else writer.write_policy)(k, array)

    t0 = time.perf_counter()
    try:
        with connect(scheduler, workers) as runner:
            info = solve_blocked(inst, write, runner, block=block, progress=progress)
        writer.metadata["blocked"] = info
        writer.metadata["compute_seconds"] = time.perf_counter() - t0
        writer.metadata["kernel_seconds"] = model.kernel_seconds
    except BaseException:
        writer.abort()
        raise
    return ChunkedTable(writer.publish())
