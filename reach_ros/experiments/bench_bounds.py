"""Bench of the sound bounds (issue 9, items 2 and 5): robust DP time against the nominal DP
on Grid100 (0.5 m cells, the paper room), N = 100, in alternating pairs of the same run, and
the tightness target:
the share of the nominal Omega(0.9) that the certified Omega_low(0.9) keeps at 20, 40 and 100
steps to go; and the differential-drive robot's certified bounds (issue 19, item 2:
:func:`bench_unicycle_bounds`, config/unicycle_room.yaml at ``system.dt`` 3 s on the coarse
1 m x 16 grid, or the grid of ``--unicycle-grid`` / ``--full``). It measures; it never
asserts. ``reach-ros bench --suite bounds [--quick] [--full | --unicycle-grid RES,BINS]``
(or ``python -m reach_ros.experiments.bench_bounds``).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ..config import ReachConfig
from ..core.bounds import BoundSettings, HeadingBoundOperator, solve_bounds
from ..core.regions import cell_classes
from ..model import build_model, solve
from .common import Row, paper_config

#: the unicycle grid the bounds suite certifies by default (seconds to minutes; --full: shipped)
UNICYCLE_BOUNDS_COARSE = (1.0, 16)


def kept_shares(table, bt, horizon: int) -> dict:
    """At 20 / 40 / 100 steps to go (those within ``horizon``): the share of the nominal
    Omega(0.9) of ``table`` that the certified Omega_low(0.9) of ``bt`` keeps, and both sizes."""
    out = {}
    for h in (20, 40, 100):
        if h > horizon:
            continue
        nom = table.values_at(h) >= 0.9
        low = bt.values_lower[horizon - h] >= 0.9
        out[f"keep_h{h}"] = float((low & nom).sum() / max(1, nom.sum()))
        out[f"omega_nominal_h{h}"] = int(nom.sum())
        out[f"omega_low_h{h}"] = int(low.sum())
    return out


def bench_bounds(quick: bool = False, settings: BoundSettings | None = None,
                 config: ReachConfig | None = None, repeats: int | None = None,
                 unicycle_grid: tuple[float, int] | None = UNICYCLE_BOUNDS_COARSE) -> list[Row]:
    """Rows: nominal DP, bound operator build, robust DP (lower and both) with the ratios to
    the nominal DP (wall and CPU seconds, the median of ``repeats`` alternating pairs, so that
    the two share the machine's load), the kept shares of Omega(0.9) (``keep_h20`` etc.), the
    previous default construction (2 sub-boxes, 720 intervals, every action on the lattice) in
    the same run, and the gap by cell size."""
    from ..core.compiled import warm_up

    warm_up()  # the nominal DP is timed first: its compiled loops must not load inside it
    horizon = 20 if quick else 100
    repeats = repeats or (1 if quick else 3)
    settings = settings or BoundSettings()
    cfg = (config or paper_config()).replace(**{"grid.resolution": 0.5, "horizon": horizon,
                                                "default_horizon": horizon})
    problem = "reach_avoid_max"
    model = build_model(cfg)
    nominal_runs: list[tuple[float, float]] = []

    def nominal():
        c0, t0 = time.process_time(), time.perf_counter()
        table = solve(model, problem, horizon, crop=False)
        nominal_runs.append((time.perf_counter() - t0, time.process_time() - c0))
        return table

    table = nominal()
    t0 = time.perf_counter()
    op = HeadingBoundOperator.build(model.system, model.grid, settings)
    build = time.perf_counter() - t0
    label = f"s={settings.subboxes} n_I={settings.intervals} k={settings.candidates}"
    rows = [{"name": f"nominal DP Grid100 N={horizon}", "seconds": nominal_runs[0][0],
             "cpu_seconds": nominal_runs[0][1], "kernel_seconds": model.kernel_seconds},
            {"name": f"bound operator {label}", "seconds": build,
             "columns": int(len(op.columns))}]
    cases = [(settings, "lower", op), (settings, "both", op),
             (BoundSettings(2, 720, 0), "both", None)]
    for case_settings, mode, case_op in cases:
        pairs, bt = [], None
        for _ in range(repeats):
            nominal()
            c0, t0 = time.process_time(), time.perf_counter()
            bt = solve_bounds(model.continuous_instance(problem, horizon), path=cfg["safety.path"],
                              settings=case_settings, mode=mode, operator=case_op)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            pairs.append((wall, cpu, *nominal_runs[-1]))
        walls = np.array(pairs)
        case_label = (f"s={case_settings.subboxes} n_I={case_settings.intervals} "
                      f"k={case_settings.candidates}")
        row = {"name": f"robust DP ({mode}, {case_label}) Grid100 N={horizon}",
               "seconds": float(np.median(walls[:, 0])),
               "cpu_seconds": float(np.median(walls[:, 1])),
               "ratio_to_nominal": float(np.median(walls[:, 0] / walls[:, 2])),
               "cpu_ratio_to_nominal": float(np.median(walls[:, 1] / walls[:, 3])),
               "pair_ratios": [round(float(r), 2) for r in walls[:, 0] / walls[:, 2]]}
        row.update(kept_shares(table, bt, horizon))
        if bt.values_upper is not None:
            gap = (bt.values_upper[0] - bt.values_lower[0])[model.safe_mask]
            row["gap_mean"] = float(gap.mean())
            row["gap_p90"] = float(np.quantile(gap, 0.9))
        rows.append(row)
    rows.extend(gap_by_cell_size(cfg, settings, (1.0, 0.5) if quick else (1.0, 0.5, 0.25)))
    out = [Row(r.pop("name"), r.pop("seconds"), 0.0, r) for r in rows]
    if unicycle_grid is not None:
        out.extend(bench_unicycle_bounds(*unicycle_grid, horizon=40 if quick else 100))
    return out


#: the unicycle's bound settings of the bench: 2 x 2 sub-boxes, 2 in yaw, at most 64
#: intervals per noise axis, 1 screened candidate (and the previous step's choice)
UNICYCLE_SETTINGS = BoundSettings(2, 64, 1, 2)


def bench_unicycle_bounds(resolution: float = 1.0, yaw_bins: int = 16, horizon: int = 100,
                          settings: BoundSettings = UNICYCLE_SETTINGS, dt: float = 3.0,
                          unscreened: bool = True) -> list[Row]:
    """The unicycle's certified bounds (issue 19, item 2) on config/unicycle_room.yaml at
    ``system.dt`` ``dt`` on a (resolution, yaw_bins) grid, reach_avoid_max, swept, lower
    bound: the nominal DP and the robust DP in the same process (their ratio), the shares of
    the nominal Omega(0.9) that Omega_low(0.9) keeps at 20 / 40 / 100 steps to go, the
    memory estimate and the process's peak resident memory; with ``unscreened`` the same
    with every action on the lattice (``candidates`` 0) beside it."""
    import resource

    from ..core.compiled import warm_up
    from .unicycle_truth import unicycle_config

    warm_up()
    cfg = unicycle_config(resolution, yaw_bins, horizon, **{"system.dt": dt})
    model = build_model(cfg)
    problem = "reach_avoid_max"
    c0, t0 = time.process_time(), time.perf_counter()
    table = solve(model, problem, horizon, crop=False)
    nominal_s, nominal_cpu = time.perf_counter() - t0, time.process_time() - c0
    grid_label = f"unicycle {resolution:g} m x {yaw_bins} yaw, dt {dt:g} s, N={horizon}"
    rows = [Row(f"nominal DP {grid_label}", nominal_s, 0.0,
                {"cpu_seconds": nominal_cpu, "cells": model.grid.n_cells})]
    cases = [settings] + ([BoundSettings(settings.subboxes, settings.intervals, 0,
                                         settings.yaw_subboxes)]
                          if unscreened and settings.candidates else [])
    for case in cases:
        c0, t0 = time.process_time(), time.perf_counter()
        bt = solve_bounds(model.continuous_instance(problem, horizon), cfg["safety.path"],
                          case, "lower")
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        extra = {"cpu_seconds": cpu, "ratio_to_nominal": wall / nominal_s,
                 "cpu_ratio_to_nominal": cpu / nominal_cpu,
                 "memory_estimate_mb": bt.info["memory_estimate_bytes"] / 2 ** 20,
                 "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                 "columns": bt.info["columns"], "shapes": len(bt.info["shapes"])}
        extra.update(kept_shares(table, bt, horizon))
        label = (f"s={case.subboxes}x{case.subboxes}x{case.yaw_subboxes} "
                 f"n_I<={case.intervals} k={case.candidates}")
        rows.append(Row(f"robust DP (lower, {label}) {grid_label}", wall, 0.0, extra))
    return rows


def gap_by_cell_size(cfg: ReachConfig, settings: BoundSettings, sizes: tuple[float, ...],
                     horizon: int = 20) -> list[dict]:
    """Issue 9, item 4 (c): the distribution of V_up - V_low over the certainly safe cells,
    ``horizon`` steps to go, as the cells shrink (reach-avoid max, the same room)."""
    rows = []
    for h in sizes:
        model = build_model(cfg.replace(**{"grid.resolution": h, "horizon": horizon,
                                           "default_horizon": horizon}))
        t0 = time.perf_counter()
        bt = solve_bounds(
            model.continuous_instance("reach_avoid_max", horizon),
            path=cfg["safety.path"],
            settings=settings,
            mode="both",
        )
        inside = cell_classes(model.safe_region, model.grid)[0]
        gap = (bt.values_upper[0] - bt.values_lower[0])[inside]
        rows.append({"name": f"gap V_up - V_low at {h:g} m cells, N={horizon}",
                     "seconds": time.perf_counter() - t0, "cells": model.grid.n_cells,
                     "gap_mean": float(gap.mean()),
                     **{f"gap_p{q}": float(np.quantile(gap, q / 100)) for q in (50, 90, 99)}})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true")
    default = BoundSettings()
    p.add_argument("--subboxes", type=int, default=default.subboxes)
    p.add_argument("--intervals", type=int, default=default.intervals)
    p.add_argument("--candidates", type=int, default=default.candidates)
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--unicycle-grid", default="1.0,16",
                   help="RES,YAW_BINS of the unicycle case, or 'none'")
    args = p.parse_args(argv)
    settings = BoundSettings(args.subboxes, args.intervals, args.candidates)
    grid = (None if args.unicycle_grid == "none" else
            (float(args.unicycle_grid.split(",")[0]), int(args.unicycle_grid.split(",")[1])))
    for row in bench_bounds(args.quick, settings, repeats=args.repeats, unicycle_grid=grid):
        print(json.dumps(row.__dict__, default=str))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
