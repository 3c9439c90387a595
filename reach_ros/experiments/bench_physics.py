"""Physical truth of the served values (``reach-ros bench --suite physics``), measured.

For the paper's room, the served model (swept paths, 0.5 m robot, start anywhere in the cell)
and the paper's model (landing only, point robot, cell centres) are each compared with an
independent continuous simulation: the robot starts uniformly in the free part of a random
cell, drives the served time-indexed policy, and every straight 3 m motion is checked against
the true inflated walls every 5 cm (:func:`reach_ros.core.simulate.rollout`). Per horizon it
reports the share of sampled cells where the served V exceeds the empirical success by more
than 0.02, the mean and the worst (empirical - V), and the mean's standard error.

For the differential drive (``config/unicycle_room.yaml``) the served table is measured
against the independent simulator of :mod:`reach_ros.experiments.unicycle_truth` on a
chosen grid (default the README's coarse example's 0.25 m x 24 yaw bins; ``--full`` the shipped
0.25 m x 36), each before (the 0.5 s decision period it shipped with until issue 19) and
after (the shipped 3 s).
"""

from __future__ import annotations

import time

import numpy as np

from ..config import ReachConfig
from ..core.simulate import rollout
from ..model import Model, build_model, solve
from .common import Row, paper_config

#: a cell counts as optimistic when V exceeds the empirical success by more than this
OPTIMISM_MARGIN = 0.02


def free_starts(model: Model, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` start points, uniform in the free part of distinct random continue cells."""
    cells = np.flatnonzero(model.safe_mask.ravel() & ~model.target_mask.ravel())
    centres = model.grid.centres()[rng.choice(cells, min(n, len(cells)), replace=False)]
    res = np.asarray(model.grid.resolution)
    starts = centres + rng.uniform(-0.5, 0.5, centres.shape) * res
    for _ in range(1000):
        bad = ~model.safe_region.contains(starts)
        if not bad.any():
            break
        starts[bad] = centres[bad] + rng.uniform(-0.5, 0.5, (int(bad.sum()), 2)) * res
    return starts[model.safe_region.contains(starts)]


def physical_gap(served: ReachConfig, truth: Model, horizon: int, starts: np.ndarray,
                 rollouts: int, seed: int) -> dict:
    """Served V against the continuous robot from ``starts`` under ``served``'s policy."""
    model = build_model(served)
    table = solve(model, "reach_avoid_max", horizon=horizon)
    result = rollout(table, model.system, starts, n_rollouts=rollouts, seed=seed,
                     safe_region=truth.safe_region, target_region=truth.target_region,
                     path="swept", path_spacing=0.05)
    v = table.value_at(starts, horizon)
    gap = result.success_rate - v
    emp = result.success_rate
    se = np.sqrt((np.maximum(emp * (1 - emp), 0.25 / rollouts) / rollouts).sum()) / len(emp)
    return {"optimistic_share": float(np.mean(-gap > OPTIMISM_MARGIN)),
            "mean_gap": float(gap.mean()), "worst_gap": float(gap.min()),
            "mean_gap_se": float(se), "starts": int(len(starts))}


#: the unicycle grid (resolution m, yaw bins) of the README's coarse example and as shipped
UNICYCLE_COARSE = (0.25, 24)
UNICYCLE_SHIPPED = (0.25, 36)


def bench_physics(quick: bool = False, unicycle_grid: tuple[float, int] = UNICYCLE_COARSE
                  ) -> list[Row]:
    """The paper room's table for both models, horizons 10, 17, 25, 40 (quick: 10, 25), then
    the unicycle's table on ``unicycle_grid`` (150 pairs x 300 rollouts; quick: 40 x 100)."""
    return bench_paper_room(quick) + bench_unicycle_room(quick, unicycle_grid)


#: the decision period the unicycle room shipped with before issue 19 (the "before" row)
UNICYCLE_DT_BEFORE = 0.5


def bench_unicycle_room(quick: bool = False,
                        unicycle_grid: tuple[float, int] = UNICYCLE_COARSE) -> list[Row]:
    """The differential drive's served table against its continuous simulator, before (the
    0.5 s decision period) and after (the shipped one), on the same grid and starts, h <= 100
    (quick: h <= 40)."""
    from .unicycle_truth import bench_unicycle

    pairs, rollouts, max_h = (40, 100, 40) if quick else (150, 300, 100)
    resolution, yaw_bins = unicycle_grid
    rows = bench_unicycle(resolution, yaw_bins, pairs=pairs, rollouts=rollouts, max_h=max_h,
                          label="(before)", **{"system.dt": UNICYCLE_DT_BEFORE,
                                               "plan.step_period": UNICYCLE_DT_BEFORE})
    return rows + bench_unicycle(resolution, yaw_bins, pairs=pairs, rollouts=rollouts,
                                 max_h=max_h, label="(shipped)")


def bench_paper_room(quick: bool = False) -> list[Row]:
    """The paper room's served and paper models against the continuous heading robot."""
    served = paper_config()
    truth = build_model(served)
    paper = served.with_paper_semantics()
    horizons = (10, 25) if quick else (10, 17, 25, 40)
    n_starts, rollouts = (60, 200) if quick else (150, 400)
    rows = []
    for h in horizons:
        starts = free_starts(truth, n_starts, np.random.default_rng(h))
        for name, cfg in (("served: swept, 0.5 m robot, cell start", served),
                          ("paper: landing, point robot, centre", paper)):
            t0 = time.perf_counter()
            stats = physical_gap(cfg, truth, h, starts, rollouts, seed=h)
            rows.append(Row(f"physics h={h} {name}", time.perf_counter() - t0, 0.0, stats))
    return rows
