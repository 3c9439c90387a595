"""(x, y, yaw) tables: periodic grids, the unicycle, per-yaw-bin stencil kernels, planar
regions, configs and the served values against continuous unicycle rollouts (issue 10)."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.config import ConfigError, load_params_file, validate
from reach_ros.core.grid import Grid, axis_description, heading_grid
from reach_ros.core.kernels import (
    HeadingStencilKernel,
    KernelError,
    build_kernel,
    heading_stencil_kernel,
    monte_carlo_kernel,
    planar_mask,
    validate_kernel,
)
from reach_ros.core.regions import Box, HeadingWindow, Planar
from reach_ros.core.simulate import rollout
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.solvers.instance import ProblemInstance
from reach_ros.core.systems import Unicycle
from reach_ros.core.tables import ValueTable
from reach_ros.model import build_model, solve

SMALL_ROOM = """
/**:
  ros__parameters:
    problems: [reach_avoid_max]
    horizon: 30
    default_horizon: 30
    grid: {origin: [0.0, 0.0], size: [4.0, 3.0], resolution: 0.25, yaw_bins: 16}
    system: {type: unicycle}
    kernel: {samples: 400}
    robot: {radius: 0.2}
    obstacles: {boxes: [2.0, 0.0, 2.25, 2.0]}
    target: {boxes: [3.0, 0.0, 4.0, 1.0]}
"""


@pytest.fixture(scope="module")
def small_room(tmp_path_factory):
    path = tmp_path_factory.mktemp("heading") / "room.yaml"
    path.write_text(SMALL_ROOM)
    return load_params_file(path)


def _small_grid(bins: int = 12) -> Grid:
    return heading_grid(Grid((0.0, 0.0), (0.25, 0.25), (10, 8)), bins)


def test_periodic_yaw_axis_wraps_points_onto_the_grid():
    grid = _small_grid(12)
    assert grid.shape == (12, 8, 10) and grid.periodic == (False, False, True)
    pts = np.array([[0.1, 0.1, np.pi + 0.01], [0.1, 0.1, -np.pi - 0.01],
                    [0.1, 0.1, 2 * np.pi + 0.1], [-0.1, 0.1, 0.0], [0.1, 0.1, np.nan]])
    idx = grid.cell_index(pts)
    assert idx[0] == 0  # just past +pi is bin 0 ([-pi, -pi + d))
    assert idx[1] == 11 * 80  # just below -pi is the last bin
    assert idx[2] == 6 * 80  # 2 pi + 0.1 is 0.1: bin floor((0.1 + pi) / d) = 6
    assert idx[3] == -1 and idx[4] == -1


def test_grid_dicts_without_periodic_load_as_before():
    old = {"origin": [0.0, 0.0], "resolution": [1.0, 1.0], "counts": [3, 2]}
    grid = Grid.from_dict(old)
    assert grid.periodic == (False, False)
    assert Grid.from_dict(grid.to_dict()) == grid
    table = ValueTable(np.zeros((2, 2, 3)), np.full((1, 2, 3), -1), np.zeros((1, 1)),
                       np.ones((2, 3)), np.zeros((2, 3)), {"grid": old})
    assert table.grid == grid
    assert [a["name"] for a in axis_description(grid)] == ["x", "y"]
    assert axis_description(_small_grid())[2] == {"name": "yaw", "unit": "rad",
                                                  "periodic": True}


def test_unicycle_moves_along_the_exact_arc():
    robot = Unicycle(speeds=(0.5,), turn_rates=(0.0, 1.0), dt=0.5)
    x = np.array([[1.0, 2.0, 0.3], [1.0, 2.0, 0.3]])
    zero = np.zeros((2, 2))
    end = robot.next_state(x, robot.actions, zero)
    assert np.allclose(end[0], [1.0 + 0.25 * np.cos(0.3), 2.0 + 0.25 * np.sin(0.3), 0.3])
    # turning at 1 rad/s with 0.5 m/s: a circle of radius 0.5 about the centre left of the robot
    centre = x[1, :2] + 0.5 * np.array([-np.sin(0.3), np.cos(0.3)])
    arc = robot.path(x, robot.actions, zero, substeps=8)[:, 1]
    assert np.allclose(np.linalg.norm(arc[:, :2] - centre, axis=1), 0.5)
    assert np.allclose(arc[:, 2], 0.3 + np.linspace(0, 0.5, 9))
    assert np.allclose(arc[-1], end[1])
    wrapped = robot.next_state(np.array([[0.0, 0.0, 3.0]]), robot.actions[1:], zero[:1])
    assert np.isclose(wrapped[0, 2], 3.5 - 2 * np.pi)


@pytest.mark.slow
@pytest.mark.parametrize("path", ["landing", "swept"])
def test_heading_stencil_matches_per_pair_monte_carlo_within_sampling_error(path):
    grid = heading_grid(Grid((0.0, 0.0), (0.25, 0.25), (5, 4)), 6)
    trav = np.ones(grid.planar().shape, bool)
    trav[1:3, 2] = False
    robot = Unicycle()
    fast = heading_stencil_kernel(robot, grid, 1000, 0, path, trav if path == "swept" else None,
                                  substeps=4)
    slow = monte_carlo_kernel(robot, grid, 1000, 1, path,
                              np.broadcast_to(trav, grid.shape) if path == "swept" else None,
                              4, "cell")
    validate_kernel(fast)
    v = np.random.default_rng(3).uniform(size=grid.shape)
    q_fast, q_slow = fast.expectation(v), slow.expectation(v)
    # each entry is a mean of 1000 draws of values in [0, 1] per kernel: std <= 0.016 each, so
    # the difference of two independent estimates is within 0.1 (4.5 std) everywhere
    assert np.abs(q_fast - q_slow).max() < 0.1
    assert abs((q_fast - q_slow).mean()) < 0.01
    # the per-action CSR matrices (the LP's and the baseline's) are the same operator
    q_csr = np.stack([(m @ v.reshape(-1)).reshape(grid.shape) for m in fast.matrices()])
    assert np.allclose(q_fast, q_csr, atol=1e-12)
    if path == "swept":  # nothing starts, lands or passes in the untraversable cells
        assert np.all(q_fast[:, :, 1:3, 2] == 0)
        assert np.all(q_fast <= fast.__class__(grid, fast.bins, fast.offsets, fast.weights,
                                               fast.info).expectation(v * trav) + 1e-12)


def test_heading_stencil_wraps_around_at_plus_minus_pi():
    grid = _small_grid(12)
    robot = Unicycle(speeds=(0.0,), turn_rates=(1.0, -1.0), dt=0.5, turn_rate_noise_std=0.0,
                     speed_noise_std=0.0, turn_rate_noise_per_turn_rate=0.0)
    kernel = heading_stencil_kernel(robot, grid, 2000, 0, "landing")
    left, right = kernel.matrices()
    n_xy = 80
    cell = 3 * 10 + 4
    # last bin [pi - d, pi), turning +0.5 rad (~ one bin of 0.52 rad): lands in the last bin or
    # wraps into bin 0; the first bin turning -0.5 rad wraps into the last bin
    row = left[11 * n_xy + cell].toarray().reshape(grid.shape)
    assert np.isclose(row.sum(), 1.0)
    assert row[0, 3, 4] > 0.5 and np.isclose(row[0, 3, 4] + row[11, 3, 4], 1.0)
    row = right[0 * n_xy + cell].toarray().reshape(grid.shape)
    assert row[11, 3, 4] > 0.5 and np.isclose(row[11, 3, 4] + row[0, 3, 4], 1.0)


def test_validate_kernel_refuses_a_heading_stencil_above_one():
    grid = _small_grid(4)
    bad = HeadingStencilKernel(grid, [np.array([0, 0])], [np.array([[0, 0, 0], [1, 0, 0]])],
                               [np.array([0.7, 0.6])], {})
    with pytest.raises(KernelError, match="yaw bin 0 sums to 1.3"):
        validate_kernel(bad)
    with pytest.raises(ValueError, match="same in every yaw bin"):
        planar_mask(np.arange(4 * 80).reshape(4, 8, 10) % 3 == 0, grid)


def test_build_kernel_takes_the_heading_stencil_for_the_unicycle():
    grid = _small_grid(8)
    kernel = build_kernel(Unicycle(), grid, "auto", 50, path="landing", start="cell")
    assert isinstance(kernel, HeadingStencilKernel)
    assert kernel.n_actions == 15 and kernel.reach >= 1


def test_planar_regions_broadcast_over_yaw_and_a_target_can_ask_for_a_heading():
    grid = _small_grid(12)
    dock = Planar(Box((0.0, 0.0), (0.5, 0.5)))
    mask = dock.mask(grid)
    assert mask.shape == grid.shape and (mask == mask[:1]).all() and mask[0].sum() == 4
    facing = (dock & HeadingWindow(0.0, np.radians(20))).mask(grid)
    bins = np.flatnonzero(facing.any(axis=(1, 2)))
    centres = grid.axis_centres(2)[bins]
    assert np.all(np.abs(centres) <= np.radians(20)) and len(bins) == 2


def test_unicycle_config_gives_yaw_tables_that_save_their_axes(small_room, tmp_path):
    model = build_model(small_room)
    assert model.grid.shape == (16, 12, 16)
    table = solve(model, "reach_avoid_max")
    assert table.values.shape == (31, 16, 12, 16) and table.policy.shape == (30, 16, 12, 16)
    assert [a["name"] for a in table.metadata["axes"]] == ["x", "y", "yaw"]
    loaded = ValueTable.load(table.save(tmp_path / "u.npz"))
    assert loaded.grid == model.grid and np.array_equal(loaded.values, table.values)
    # the DP agrees with the same DP on the kernel's stacked CSR matrices
    from reach_ros.core.kernels import SparseKernel

    csr = SparseKernel(model.grid, model.kernel.matrices(), "csr", {})
    ref = solve_dp(
        ProblemInstance.of("reach_avoid_max", csr, model.safe_mask, model.target_mask, 30)
    )
    assert np.abs(ref.values - table.values).max() < 1e-12
    # values near the target are high, and the yaw matters somewhere
    assert table.values[0].max() == 1.0
    spread = table.values[0].max(axis=0) - table.values[0].min(axis=0)
    assert spread.max() > 0.1


def test_unicycle_config_errors_name_the_parameter():
    with pytest.raises(ConfigError, match="'method'.*unicycle"):
        validate({"system.type": "unicycle", "method": "rbf"})
    with pytest.raises(ConfigError, match="system.speeds"):
        validate({"system.type": "unicycle", "system.speeds": []})
    with pytest.raises(ConfigError, match="target.yaw_tolerance"):
        validate({"system.type": "unicycle", "target.yaw_tolerance": 4.0})


@pytest.mark.slow
def test_served_values_match_continuous_unicycle_rollouts(small_room):
    """Start uniform in the (x, y, yaw) cell, the served policy, true inflated walls, every arc
    checked every 2 cm: in no cell does the served V exceed the empirical success by more than
    0.12 (400 rollouts: a 95 % interval is +-0.05; the rest is the gridding), and on average V
    is not optimistic. On this coarse grid (16 yaw bins, steps of 0-1 cell) V is conservative:
    the continuous robot does better by about 0.2 on average (a sub-cell step re-randomised
    in its cell each step loses progress), which the test does not bound."""
    model = build_model(small_room)
    table = solve(model, "reach_avoid_max")
    h = 20
    rng = np.random.default_rng(0)
    v0 = table.values_at(h)
    cont = model.safe_mask & ~model.target_mask & (v0 > 0.05)
    cells = rng.choice(np.flatnonzero(cont.reshape(-1)), 25, replace=False)
    per_cell = 400
    centres = np.repeat(model.grid.centres()[cells], per_cell, axis=0)
    starts = centres + rng.uniform(-0.5, 0.5, centres.shape) * np.asarray(model.grid.resolution)
    keep = model.safe_region.contains(starts)
    result = rollout(table, model.system, starts, n_rollouts=1, seed=1,
                     safe_region=model.safe_region, target_region=model.target_region,
                     horizon=h, path="swept", path_spacing=0.02)
    success = np.where(keep, result.success_rate, np.nan).reshape(len(cells), per_cell)
    empirical = np.nanmean(success, axis=1)
    served = v0.reshape(-1)[cells]
    gap = empirical - served
    assert (-gap).max() < 0.12, gap
    assert gap.mean() > 0.0, gap.mean()


def test_stage_wise_and_joint_lps_match_the_dp_on_a_small_heading_grid():
    cfg = validate({"system.type": "unicycle", "grid.size": [1.5, 1.0], "grid.resolution": 0.25,
                    "grid.yaw_bins": 8, "horizon": 4, "default_horizon": 4,
                    "kernel.samples": 200, "target.boxes": [1.0, 0.0, 1.5, 0.5]})
    model = build_model(cfg)
    dp = solve(model, "reach_avoid_max", method="dp")
    for method in ("lp", "lp-joint"):
        lp = solve(model, "reach_avoid_max", method=method)
        assert np.abs(lp.values - dp.values).max() < 1e-7
        assert np.array_equal(lp.policy, dp.policy)


@pytest.mark.parametrize("path", ["landing", "swept"])
def test_heading_expectation_of_a_small_support_is_the_csr_operator_with_exact_zeros(path):
    # the compiled expectation computes only the box within reach of v's support and its live
    # rows: it must still equal the per-action CSR operator, with exact zeros elsewhere
    grid = heading_grid(Grid((0.0, 0.0), (0.25, 0.25), (14, 11)), 8)
    trav = np.ones(grid.planar().shape, bool)
    trav[3:9, 6] = False
    kernel = heading_stencil_kernel(Unicycle(), grid, 300, 2, path,
                                    trav if path == "swept" else None, substeps=4)
    rng = np.random.default_rng(5)
    for corner in ((0, 0), (9, 12), (4, 2)):
        v = np.zeros(grid.shape)
        v[:, corner[0] : corner[0] + 2, corner[1] : corner[1] + 2] = rng.uniform(
            size=(8, 2, 2))[:, : 11 - corner[0], : 14 - corner[1]]
        q = kernel.expectation(v)
        q_csr = np.stack([(m @ v.reshape(-1)).reshape(grid.shape) for m in kernel.matrices()])
        assert np.allclose(q, q_csr, atol=1e-13)
        assert np.all(q[q_csr == 0] == 0)
        far = np.ones(grid.planar().shape, bool)
        far[max(corner[0] - kernel.reach, 0) : corner[0] + 2 + kernel.reach,
            max(corner[1] - kernel.reach, 0) : corner[1] + 2 + kernel.reach] = False
        assert np.all(q[:, :, far] == 0)
    assert np.all(kernel.expectation(np.zeros(grid.shape)) == 0)


def test_heading_tables_are_computed_in_memory_and_the_blocked_engine_is_refused(small_room):
    from reach_ros.limits import configured_engine

    # auto keeps a heading table in memory even when memory looks short (the blocked DP is
    # (x, y) only); asking for blocked names the parameter
    assert configured_engine(small_room, 10**9, memory=10**6) == "memory"
    with pytest.raises(ConfigError, match="compute.engine"):
        configured_engine(small_room.replace(**{"compute.engine": "blocked"}), 10**4)
