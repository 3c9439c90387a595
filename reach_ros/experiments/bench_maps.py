"""A map_server-like map that is mostly unknown, and the cropped solve on it (``--suite map``).

Real maps (the TurtleBot3 world map: 384 x 384 cells of 0.05 m, 7,939 free) are mostly unknown
or occupied around a small free region. :func:`bordered_map` makes such a map synthetically: a
free room with walls and a target in the middle of a large unknown border. :func:`bench_map`
times the reach-avoid DP on it cold (fresh model, kernel build plus first solve) and warm
(second solve), with and without the crop to the continue set's box
(:mod:`reach_ros.core.solvers.crop`), and checks that both give the same table.
"""

from __future__ import annotations

import time

import numpy as np

from ..config import ReachConfig, validate
from ..core.grid import Grid
from ..mapio import OccupancyMap
from ..model import build_model, problem_crop, solve
from .common import Row

__all__ = ["bench_map", "bordered_map", "map_config"]


def bordered_map(cells: int = 384, free: int = 90, resolution: float = 0.05) -> OccupancyMap:
    """A ``cells`` x ``cells`` map whose free ``free`` x ``free`` room sits in unknown cells.

    The room has a wall with a gap across its middle and an occupied rim; everything else is
    unknown (-1), as in a map_server map of a small explored area.
    """
    data = np.full((cells, cells), -1, np.int8)
    lo = (cells - free) // 2
    room = data[lo : lo + free, lo : lo + free]
    room[...] = 0
    room[[0, -1], :] = 100
    room[:, [0, -1]] = 100
    room[free // 2, : free * 2 // 3] = 100  # an interior wall with a gap on the right
    return OccupancyMap(data, Grid((0.0, 0.0), (resolution, resolution), (cells, cells)))


def map_config(occupancy: OccupancyMap, path: str = "swept", **changes) -> ReachConfig:
    """The heading robot (0.3 m steps) on ``occupancy`` with a target in the room's corner."""
    grid = occupancy.grid
    size = grid.counts[0] * grid.resolution[0]
    centre = size / 2
    params = {
        "grid.origin": list(grid.origin),
        "grid.size": [size, size],
        "grid.resolution": grid.resolution[0],
        "system.step_length": 0.3,
        "system.heading_noise_std": 0.3,
        "kernel.samples": 400,
        "safety.path": path,
        "target.boxes": [centre - 1.5, centre + 1.0, centre - 1.0, centre + 1.5],
        "problems": ["reach_avoid_max"],
        "horizon": 60,
        **changes,
    }
    params.setdefault("default_horizon", params["horizon"])
    return validate(params, "<bench map>")


def bench_map(quick: bool = False) -> list[Row]:
    """Cold and warm DP on :func:`bordered_map`, cropped and on the whole grid.

    Returns
    -------
    list of Row
        One row per (semantics, crop): ``seconds`` is the warm solve; notes hold ``cold_s``
        (model build + first solve), the ``cells`` solved, and on the cropped row
        ``max_abs_diff`` / ``policy_equal`` against the whole-grid table.
    """
    occupancy = bordered_map(192 if quick else 384, 45 if quick else 90)
    horizon = 20 if quick else 100
    rows: list[Row] = []
    for path in ("landing", "swept"):
        cfg = map_config(occupancy, path, horizon=horizon)
        tables = {}
        for crop in (False, True):
            t0 = time.perf_counter()
            model = build_model(cfg, occupancy)
            table = solve(model, "reach_avoid_max", crop=crop)
            cold = time.perf_counter() - t0
            t0 = time.perf_counter()
            solve(model, "reach_avoid_max", crop=crop)
            warm = time.perf_counter() - t0
            box = problem_crop(model, "reach_avoid_max") if crop else None
            tables[crop] = table
            rows.append(Row(
                f"map {occupancy.grid.counts[0]}^2 {path} N={horizon} DP "
                f"{'cropped' if crop else 'whole grid'}", warm, 0.0,
                {"cold_s": cold, "cells": box.grid.n_cells if box else model.grid.n_cells,
                 "free_cells": int(model.safe_mask.sum())}))
        notes = rows[-1].notes
        notes["max_abs_diff"] = float(np.abs(tables[True].values - tables[False].values).max())
        notes["policy_equal"] = bool(np.array_equal(tables[True].policy, tables[False].policy))
    return rows
