"""Sound bounds (issue 9): V_low <= W <= V_up for the continuous heading robot.

(a) the one-step bound against a brute-force min over a fine grid of start points, (b)
continuous rollouts under the robust policy against V_low, (c) the gap shrinks with the cells,
plus V_low <= V_nominal <= V_up for the six problems, the cell classification and bad input.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr, ndtri

from reach_ros.core.bounds import (
    BoundError,
    BoundSettings,
    HeadingBoundOperator,
    block_reduce,
    interval_masses,
    solve_bounds,
)
from reach_ros.core.grid import Grid
from reach_ros.core.kernels import StencilKernel, quadrature_kernel
from reach_ros.core.kernels.quadrature import _heading_arcs
from reach_ros.core.problems import PROBLEMS
from reach_ros.core.regions import Box, Polygon, Union, cell_classes, erode, inflate
from reach_ros.core.simulate import rollout
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.solvers.instance import ContinuousInstance, ProblemInstance
from reach_ros.core.systems import (
    CallableSystem,
    HeadingRobot,
    LinearGaussian,
    double_integrator,
)
from reach_ros.core.tables import ValueTable, base_metadata

ROBOT = HeadingRobot(3.0, np.pi / 5, 18)


def room(size: float = 16.0, radius: float = 0.5):
    """A square room with one wall and a corner target, the robot's footprint applied."""
    safe = erode(Box((0, 0), (size, size)), radius) - inflate(
        Union((Box((0.4 * size, 0), (0.4 * size + 1, 0.55 * size)),)), radius)
    target = Box((0, 0.75 * size), (0.25 * size, size)) & safe
    return safe, target


def point_stencil(grid: Grid, start: np.ndarray, u: float) -> StencilKernel:
    """The exact landing stencil from one start point (cell-index coordinates in cell 0)."""
    lo, hi, end = _heading_arcs(ROBOT, grid, start, False)
    sigma = ROBOT.heading_noise_std
    shift = 2 * np.pi * np.arange(-2, 3)[:, None]
    p = (ndtr((hi - u + shift) / sigma) - ndtr((lo - u + shift) / sigma)).sum(axis=0)
    off, inv = np.unique(np.floor(end).astype(np.int64), axis=0, return_inverse=True)
    w = np.bincount(inv.reshape(-1), weights=p, minlength=len(off))
    return StencilKernel(grid, [off], [w], "point", {})


def cell_q(grid: Grid, settings: BoundSettings, v: np.ndarray, lower: bool) -> np.ndarray:
    """One step of the bound per cell: Q of every sub-box of the lattice against a V that is
    constant on each cell, then the worst (lower) or best (upper) sub-box of the cell."""
    op = HeadingBoundOperator.build(ROBOT, grid, settings)
    f = settings.subboxes
    q = op.q_values(np.repeat(np.repeat(v, f, axis=0), f, axis=1), lower)
    return block_reduce(q, f, np.min if lower else np.max)


@pytest.mark.slow
def test_one_step_bound_lies_below_a_fine_brute_force_min_and_within_the_stated_loss():
    grid = Grid((0, 0), (1.0, 1.0), (12, 12))
    rng = np.random.default_rng(3)
    v = np.clip(rng.uniform(-0.3, 1.2, grid.shape), 0, 1)
    q_low = cell_q(grid, BoundSettings(4, 720), v, True)
    q_up = cell_q(grid, BoundSettings(4, 720), v, False)
    q_fine = cell_q(grid, BoundSettings(8, 720), v, True)
    ticks = (np.arange(10) + 0.5) / 10  # 100 start points per cell
    starts = [np.array([a, b]) for a in ticks for b in ticks]
    for a in (0, 4, 9):
        u = float(ROBOT.actions[a, 0])
        vals = np.stack([point_stencil(grid, p, u).expectation(v)[0] for p in starts])
        brute_min, brute_max = vals.min(axis=0), vals.max(axis=0)
        assert np.all(q_low[a] <= brute_min + 1e-12)
        assert np.all(q_up[a] >= brute_max - 1e-12)
        # stated loss of s = 4, 720 intervals at 1 m cells on a rough random field (the
        # share of the mass whose landing box straddles cells, times the jumps of V):
        # measured 0.27 worst, 0.05 mean; finer sub-boxes lose less
        loss = brute_min - q_low[a]
        assert loss.max() <= 0.35 and loss.mean() <= 0.1
        assert np.all(q_fine[a] <= brute_min + 1e-12)
        assert (brute_min - q_fine[a]).mean() < loss.mean()


def test_interval_masses_bracket_the_normal_and_sum_to_about_one():
    low, up = interval_masses(ROBOT, 720)
    assert np.all(low <= up) and np.all(low >= 0)
    assert np.all(low.sum(axis=0) <= 1.0) and np.all(up.sum(axis=0) >= 1.0)
    assert np.allclose(low.sum(axis=0), 1.0, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("path", ["landing", "swept"])
@pytest.mark.parametrize("start", ["centre", "cell"])
@pytest.mark.parametrize("settings", [BoundSettings(3, 360), BoundSettings(4, 360, 1)],
                         ids=["one-lattice", "screened"])
def test_lower_bound_below_nominal_below_upper_bound_for_all_six_problems(path, start,
                                                                          settings):
    # walls and target on cell edges, so that the nominal's centre rule classifies them
    # exactly: with an edge inside a cell the lattice certifies sub-boxes the nominal's cells
    # cannot see, and a sound V_low exceeds the nominal estimate (0.02 at 4 sub-boxes next to
    # a target edge at half a cell); 1e-4: the nominal's own error (its cell-start rule is a
    # 3 x 3 midpoint rule)
    grid = Grid((0, 0), (1.0, 1.0), (16, 16))
    safe = Box((0, 0), (16, 16)) - Box((6, 0), (7, 9))
    target = Box((0, 12), (4, 16))
    trav = safe.mask(grid) if path == "swept" else None
    kernel = quadrature_kernel(ROBOT, grid, path, trav, start=start, start_points=3)
    for problem in PROBLEMS:
        bt = solve_bounds(
            ContinuousInstance.of(problem, ROBOT, safe, target, grid, 6),
            path=path,
            settings=settings,
        )
        nom = solve_dp(
            ProblemInstance.of(problem, kernel, safe.mask(grid), target.mask(grid), 6)
        ).values
        assert np.all(bt.values_lower <= nom + 1e-4), problem
        assert np.all(nom <= bt.values_upper + 1e-4), problem
        assert bt.policy.shape == (6, *grid.shape)


@pytest.mark.slow
def test_rollouts_under_the_robust_policy_never_fall_below_the_lower_bound():
    grid = Grid((0, 0), (1.0, 1.0), (16, 16))
    safe, target = room(16.0)
    n = 8
    bt = solve_bounds(
        ContinuousInstance.of("reach_avoid_max", ROBOT, safe, target, grid, n),
        path="swept",
        settings=BoundSettings(4, 360),
        mode="lower",
    )
    meta = base_metadata(grid, "reach_avoid_max", n, "bounds")
    meta["safety"] = {"path": "swept", "substeps": 1}
    table = ValueTable(bt.values_lower, bt.policy, ROBOT.actions, safe.mask(grid),
                       target.mask(grid), meta)
    rng = np.random.default_rng(7)
    v0 = bt.values_lower[0].reshape(-1)
    cells = np.flatnonzero(v0 > 0.05)
    cells = rng.choice(cells, size=min(24, cells.size), replace=False)
    centres = grid.centres()[cells]
    starts = centres + rng.uniform(-0.5, 0.5, centres.shape) * np.asarray(grid.resolution)
    runs = 400
    res = rollout(table, ROBOT, starts, n_rollouts=runs, seed=11, safe_region=safe,
                  target_region=target, path="swept", path_spacing=0.02)
    v = v0[cells]
    sigma = np.sqrt(np.maximum(v * (1 - v), 1e-4) / runs)
    assert np.all(res.success_rate >= v - 3 * sigma), (res.success_rate - v).min()


def test_gap_between_the_bounds_shrinks_as_cells_shrink():
    safe, target = room(8.0, radius=0.0)
    robot = HeadingRobot(1.5, np.pi / 5, 12)
    gaps = []
    for res in (1.0, 0.5, 0.25):
        n_cells = int(round(8.0 / res))
        grid = Grid((0, 0), (res, res), (n_cells, n_cells))
        bt = solve_bounds(ContinuousInstance.of("invariance_max", robot, safe, target, grid, 4),
                          settings=BoundSettings(3, 360))
        inside = cell_classes(safe, grid)[0]
        gaps.append(float((bt.values_upper[0] - bt.values_lower[0])[inside].mean()))
    assert gaps[0] > gaps[1] > gaps[2], gaps


def test_cell_classes_are_exact_for_boxes_and_conservative_for_polygons():
    grid = Grid((0, 0), (1.0, 1.0), (6, 6))
    inner, outer = cell_classes(Box((1, 1), (3.5, 3)), grid)
    assert inner.sum() == 4 and outer.sum() == 6
    # an inflated box: the cells whose interior comes closer than r are possibly inside
    inner, outer = cell_classes(inflate(Box((2, 2), (3, 3)), 0.5), grid)
    assert inner.sum() == 1 and outer.sum() == 9
    tri = Polygon(((0, 0), (6, 0), (0, 6)))
    inner, outer = cell_classes(tri, grid)
    centres_in = tri.mask(grid)
    assert np.all(inner <= centres_in) and np.all(centres_in <= outer)
    inner_c, outer_c = cell_classes(~Box((1, 1), (3.5, 3)), grid)
    assert inner_c.sum() == 36 - 6 and outer_c.sum() == 36 - 4


def test_bounds_refuse_systems_without_a_certificate_and_grids_that_would_not_fit():
    grid = Grid((0, 0), (1.0, 1.0), (8, 8))
    safe, target = room(8.0)
    user = CallableSystem(lambda x, u, w: x, lambda rng, n: np.zeros((n, 1)), [[0.0]])
    with pytest.raises(BoundError, match="callable"):
        solve_bounds(ContinuousInstance.of("reach_max", user, safe, target, grid, 3))
    generic = LinearGaussian(np.eye(2), np.eye(2), [[0.5, 0.0]], 0.04 * np.eye(2))
    with pytest.raises(BoundError, match="motion within a step"):
        solve_bounds(
            ContinuousInstance.of("reach_max", generic, safe, target, grid, 3), path="swept"
        )
    bt = solve_bounds(
        ContinuousInstance.of("reach_max", generic, safe, target, grid, 3),
        path="landing",
        settings=BoundSettings(1, 16),
    )
    assert np.all(bt.values_lower <= bt.values_upper)
    with pytest.raises(BoundError, match="MiB"):
        solve_bounds(ContinuousInstance.of("reach_max", ROBOT, safe, target, grid, 3), memory=1000)
    with pytest.raises(ValueError, match="subboxes"):
        BoundSettings(0, 10)


def test_solve_keeps_the_bounds_and_the_robust_policy_through_save_load_and_the_cache(tmp_path):
    from pathlib import Path

    from reach_ros.cache import check_members
    from reach_ros.config import ConfigError, load_params_file
    from reach_ros.model import build_model, solve

    repo = Path(__file__).resolve().parents[1]
    cfg = load_params_file(repo / "config" / "paper_room.yaml").replace(**{
        "grid.resolution": 2.0, "horizon": 4, "default_horizon": 4, "bounds.mode": "both",
        "bounds.subboxes": 2, "bounds.intervals": 180})
    model = build_model(cfg)
    table = solve(model, "reach_avoid_max")
    assert table.values_lower.shape == table.values.shape == table.values_upper.shape
    # served: the sandwich holds on every cell (the certified bound is cut to the estimate
    # where the estimate is the more pessimistic one, and the count of such cells is kept)
    assert np.all(table.values_lower <= table.values) and np.all(table.values <= table.values_upper)
    assert table.policy_robust.shape == table.policy.shape
    info = table.metadata["bounds"]
    assert info["subboxes"] == 2
    assert info["lower_above_nominal_cells"] >= 0 and info["upper_below_nominal_cells"] >= 0
    path = table.save(tmp_path / "t.npz")
    check_members(path, table.values.shape[1:], 4, len(table.actions))
    back = ValueTable.load(path)
    assert np.array_equal(back.values_lower, table.values_lower)
    assert np.array_equal(back.policy_robust, table.policy_robust)
    plain = ValueTable(table.values, table.policy, table.actions, table.safe_mask,
                       table.target_mask, dict(table.metadata))
    old = ValueTable.load(plain.save(tmp_path / "old.npz"))
    assert old.values_lower is None and old.policy_robust is None
    check_members(tmp_path / "old.npz", table.values.shape[1:], 4, len(table.actions))
    di = cfg.replace(**{"system.type": "double_integrator"})  # certified too (landing, swept)
    assert di["bounds.mode"] == "both"
    with pytest.raises(ConfigError, match="plan.policy"):
        cfg.replace(**{"bounds.mode": "none", "plan.policy": "robust"})


# -- linear-Gaussian systems (the double integrator) -----------------------------------------
DI = double_integrator(dt=0.5, noise_std=0.3)


def di_problem():
    grid = Grid((-2.0, -2.0), (0.25, 0.25), (16, 16))
    return grid, Box((-1.75, -1.75), (1.75, 1.75)), Box((-0.5, -0.5), (0.5, 0.5))


@pytest.mark.slow
def test_linear_gaussian_one_step_bound_brackets_the_expectation_at_every_start_point():
    from reach_ros.core.bounds.linear import LinearBoundOperator

    grid, _, _ = di_problem()
    settings = BoundSettings(2, 64)
    op = LinearBoundOperator.build(DI, grid, settings)
    rng = np.random.default_rng(5)
    v = np.clip(rng.uniform(-0.3, 1.2, grid.shape), 0, 1)
    lattice_v = np.repeat(np.repeat(v, 2, axis=0), 2, axis=1)
    q_low = block_reduce(op.q_values(lattice_v, True), 2, np.min)
    q_up = block_reduce(op.q_values(lattice_v, False), 2, np.max)
    # the double integrator's noise is rank one (plus a 1e-12 jitter): 2000 equal-mass
    # quantiles along it give each expectation to about (cell crossings) / 2000 < 0.005
    direction = np.linalg.cholesky(DI.noise_cov)[:, 0]
    noise = np.outer(ndtri((np.arange(2000) + 0.5) / 2000), direction)
    ticks = (np.arange(4) + 0.5) / 4
    flat = v.reshape(-1)
    for a in range(DI.n_actions):
        lo = np.full(grid.n_cells, np.inf)
        hi = np.full(grid.n_cells, -np.inf)
        for tx in ticks:
            for ty in ticks:
                x = grid.centres() + (np.array([tx, ty]) - 0.5) * np.asarray(grid.resolution)
                nxt = (x @ DI.A.T + DI.actions[a] @ DI.B.T)[:, None] + noise[None]
                idx = grid.cell_index(nxt.reshape(-1, 2)).reshape(len(x), -1)
                e = np.where(idx >= 0, flat[np.maximum(idx, 0)], 0.0).mean(axis=1)
                lo, hi = np.minimum(lo, e), np.maximum(hi, e)
        assert np.all(q_low[a].reshape(-1) <= lo + 0.01)
        assert np.all(q_up[a].reshape(-1) >= hi - 0.01)
        assert (lo - q_low[a].reshape(-1)).mean() < 0.5  # and not vacuous


@pytest.mark.slow
@pytest.mark.parametrize("path", ["landing", "swept"])
def test_double_integrator_rollouts_never_fall_below_the_lower_bound(path):
    grid, safe, target = di_problem()
    n = 6
    bt = solve_bounds(
        ContinuousInstance.of("reach_avoid_max", DI, safe, target, grid, n),
        path=path,
        settings=BoundSettings(2, 64),
        mode="both",
    )
    assert np.all(bt.values_lower <= bt.values_upper)
    meta = base_metadata(grid, "reach_avoid_max", n, "bounds")
    meta["safety"] = {"path": path, "substeps": 8}
    table = ValueTable(bt.values_lower, bt.policy, DI.actions, safe.mask(grid),
                       target.mask(grid), meta)
    rng = np.random.default_rng(3)
    v0 = bt.values_lower[0].reshape(-1)
    cells = np.flatnonzero(v0 > 0.05)
    assert cells.size > 10
    cells = rng.choice(cells, size=min(24, cells.size), replace=False)
    centres = grid.centres()[cells]
    starts = centres + rng.uniform(-0.5, 0.5, centres.shape) * np.asarray(grid.resolution)
    runs = 400
    res = rollout(table, DI, starts, n_rollouts=runs, seed=13, safe_region=safe,
                  target_region=target, path=path, substeps=8)
    v = v0[cells]
    sigma = np.sqrt(np.maximum(v * (1 - v), 1e-4) / runs)
    assert np.all(res.success_rate >= v - 3 * sigma), (res.success_rate - v).min()
    assert np.all(res.success_rate <= bt.values_upper[0].reshape(-1)[cells] + 3 * sigma)


def test_screen_treats_a_box_as_dead_only_where_its_lattice_cells_include_a_dead_one(
        monkeypatch):
    # the screen's input is the minimum of the lattice's V over each half-lattice box, and
    # its blocked mass skips the pairs whose landing window holds a dead box (V = 0 there, so
    # the window's minimum is 0 already): sound only if every dead box holds a dead lattice
    # cell. A target that reaches into a wall makes a box that is neither wholly in the
    # target nor wholly safe (dead on its own) whose lattice cells are all live: the upper
    # half in the target (V = 1), the lower half safe (continuing).
    grid = Grid((0, 0), (1.0, 1.0), (16, 16))
    safe = Box((0, 0), (16, 16)) - Box((6, 0), (7, 8.75))
    target = Box((6.5, 8), (7.5, 8.75))
    calls = []
    original = HeadingBoundOperator.blocked_mass

    def record(self, safe_low, live):
        calls.append((self.settings.subboxes, np.asarray(live, bool).copy()))
        return original(self, safe_low, live)

    monkeypatch.setattr(HeadingBoundOperator, "blocked_mass", record)
    solve_bounds(ContinuousInstance.of("reach_avoid_max", ROBOT, safe, target, grid, 1),
                 path="swept", settings=BoundSettings(4, 90, 1), mode="lower")
    live = dict(calls)
    assert set(live) == {4, 2}
    fine_dead_in_box = block_reduce(~live[4].reshape(64, 64), 2, np.any)
    assert (fine_dead_in_box | live[2].reshape(32, 32)).all()
