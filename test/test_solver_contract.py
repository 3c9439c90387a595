"""What every solver shares: input checks, kernel validation and one policy rule (issue 12)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from reach_ros.core.grid import Grid
from reach_ros.core.kernels import (
    KernelError,
    SparseKernel,
    StencilKernel,
    quadrature_kernel,
    stencil_kernel,
)
from reach_ros.core.problems import PROBLEMS, Problem
from reach_ros.core.solvers.dp import dp_step, solve_dp
from reach_ros.core.solvers.instance import ProblemInstance
from reach_ros.core.solvers.lp import solve_lp
from reach_ros.core.solvers.policy import extract_policies
from reach_ros.core.systems import HeadingRobot


def line_kernel(n: int, moves: list[dict[int, float]]) -> SparseKernel:
    """A 1-D chain of ``n`` cells; each action maps offset -> probability (off the end: lost)."""
    grid = Grid((0.0,), (1.0,), (n,))
    mats = []
    for move in moves:
        dense = np.zeros((n, n))
        for off, p in move.items():
            src = np.arange(n)
            ok = (src + off >= 0) & (src + off < n)
            dense[src[ok], src[ok] + off] += p
        mats.append(sp.csr_matrix(dense))
    return SparseKernel(grid, mats, "line", {})


# -- bug 1: a stencil that does not straddle offset 0 ----------------------------------------


def test_fft_kernel_of_a_single_heading_robot_on_80_by_80_cells_matches_its_matrices():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (80, 80))  # 6400 cells: the FFT path under 'auto'
    kernel = stencil_kernel(HeadingRobot(num_actions=1, heading_noise_std=0.1), grid, 200)
    assert all(np.all(off[:, 1] > 0) for off in kernel.offsets)  # a pure drift up
    v = np.random.default_rng(0).random(grid.shape)
    dense = SparseKernel(grid, kernel.matrices(), "csr", {})
    np.testing.assert_allclose(kernel.expectation(v), dense.expectation(v), atol=1e-13)


@pytest.mark.parametrize("drift", [(2, 3), (-4, -1), (3, 0)])
def test_fft_kernel_of_a_drift_only_stencil_matches_its_matrices(drift):
    grid = Grid((0.0, 0.0), (1.0, 1.0), (30, 20))
    off = np.array([drift, (drift[0] + 1, drift[1])])
    kernel = StencilKernel(grid, [off], [np.array([0.7, 0.3])], "drift", {}, backend="fft",
                           tile_size=8)
    v = np.random.default_rng(1).random(grid.shape)
    dense = SparseKernel(grid, kernel.matrices(), "csr", {})
    np.testing.assert_allclose(kernel.expectation(v), dense.expectation(v), atol=1e-13)


# -- bug 2: one policy rule for every solver ---------------------------------------------------


@pytest.mark.parametrize("joint", [False, True])
def test_lp_policy_steps_into_the_target_like_the_dp_where_actions_tie(joint):
    # left, wait, right; next to the target waiting also attains V = 1, stepping in is sooner
    kernel = line_kernel(20, [{-1: 1.0}, {0: 1.0}, {+1: 1.0}])
    safe = np.ones(20, bool)
    target = np.zeros(20, bool)
    target[19] = True
    dp = solve_dp(ProblemInstance.of("reach_avoid_max", kernel, safe, target, 6))
    lp = solve_lp(ProblemInstance.of("reach_avoid_max", kernel, safe, target, 6), joint=joint)
    np.testing.assert_allclose(lp.values, dp.values, atol=1e-9)
    np.testing.assert_array_equal(lp.policy, dp.policy)
    assert np.all(lp.policy_at(6)[13:19] == 2)


@pytest.mark.parametrize("problem", PROBLEMS)
def test_lp_and_dp_policies_are_equal_everywhere_on_a_noisy_line(problem):
    moves = [{-1: 0.8, 0: 0.2}, {0: 0.5, 1: 0.3, -1: 0.2}, {1: 0.8, 0: 0.1}]
    kernel = line_kernel(25, moves)
    safe = np.ones(25, bool)
    safe[[0, 24]] = False
    target = np.zeros(25, bool)
    target[[5, 18]] = True
    dp = solve_dp(ProblemInstance.of(problem, kernel, safe, target, 8))
    for joint in (False, True):
        lp = solve_lp(ProblemInstance.of(problem, kernel, safe, target, 8), joint=joint)
        np.testing.assert_allclose(lp.values, dp.values, atol=1e-9)
        np.testing.assert_array_equal(lp.policy, dp.policy)


# -- bug 3: solve_dp is a loop over the pure step plus a policy pass ---------------------------


def test_solve_dp_is_the_pure_step_iterated_and_one_policy_pass():
    kernel = line_kernel(15, [{-1: 0.7, 0: 0.3}, {1: 0.6, 0: 0.3}])
    safe = np.ones(15, bool)
    target = np.zeros(15, bool)
    target[12] = True
    prob = Problem("reach_avoid_max")
    final, ones, cont = prob.sets(safe, target)
    values, qs = [final.astype(float)], []
    for _ in range(5):
        v, q = dp_step(values[0], ones, cont, kernel, prob.maximise)
        values.insert(0, v)
        qs.insert(0, q)
    table = solve_dp(ProblemInstance.of(prob, kernel, safe, target, 5))
    np.testing.assert_array_equal(table.values, np.stack(values))
    policy = extract_policies(qs, kernel.expectation(values[0]), cont, True, 1e-12)
    np.testing.assert_array_equal(table.policy, policy)


# -- bug 4: the same checks and the same exception types everywhere ----------------------------


def test_every_solver_rejects_a_kernel_whose_rows_sum_above_one():
    kernel = line_kernel(6, [{0: 0.9, 1: 0.6}])
    safe, target = np.ones(6, bool), np.zeros(6, bool)
    for solve in (solve_dp, solve_lp):
        with pytest.raises(KernelError, match="sums to 1.5"):
            solve(ProblemInstance.of("invariance_max", kernel, safe, target, 3))


def test_every_solver_rejects_a_stencil_that_creates_mass():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (6, 6))
    kernel = StencilKernel(grid, [np.array([[0, 0], [1, 0]])], [np.array([0.8, 0.4])], "bad", {})
    safe, target = np.ones(grid.shape, bool), np.zeros(grid.shape, bool)
    for solve in (solve_dp, solve_lp):
        with pytest.raises(KernelError, match="stencil of action 0 sums to 1.2"):
            solve(ProblemInstance.of("invariance_max", kernel, safe, target, 2))


def test_every_solver_rejects_negative_or_nan_probabilities():
    for bad in (-0.5, np.nan):
        mats = [sp.csr_matrix(np.array([[0.5, 0.5], [bad, 0.5]]))]
        kernel = SparseKernel(Grid((0.0,), (1.0,), (2,)), mats, "bad", {})
        for solve in (solve_dp, solve_lp):
            with pytest.raises(KernelError):
                solve(
                    ProblemInstance.of(
                        "invariance_max", kernel, np.ones(2, bool), np.zeros(2, bool), 2
                    )
                )


@pytest.mark.parametrize("horizon", [-1, 2.5, True, "3"])
def test_the_problem_instance_every_solver_takes_refuses_a_bad_horizon(horizon):
    kernel = line_kernel(5, [{0: 1.0}])
    with pytest.raises(ValueError, match="horizon"):
        ProblemInstance.of("reach_max", kernel, np.ones(5, bool), np.zeros(5, bool), horizon)


def test_the_problem_instance_every_solver_takes_refuses_masks_of_another_grid():
    kernel = line_kernel(5, [{0: 1.0}])
    with pytest.raises(ValueError, match="masks"):
        ProblemInstance.of("reach_max", kernel, np.ones(4, bool), np.zeros(4, bool), 2)
    with pytest.raises(ValueError, match="problem"):
        ProblemInstance.of("reach_somewhere", kernel, np.ones(5, bool), np.zeros(5, bool), 2)


# -- bug 5: smaller ones -----------------------------------------------------------------------


def test_changing_the_tile_size_rebuilds_the_fft_plan():
    grid = Grid((0.0, 0.0), (0.5, 0.5), (70, 45))
    kernel = quadrature_kernel(HeadingRobot(), grid)
    kernel.backend = "fft"
    v = np.random.default_rng(2).random(grid.shape)
    first = kernel.expectation(v)
    assert tuple(kernel.fft_plan().tile) == (45, 70)
    kernel.tile_size = 16
    assert tuple(kernel.fft_plan().tile) == (16, 16)
    np.testing.assert_allclose(kernel.expectation(v), first, atol=1e-14)
    with pytest.raises(ValueError, match="backend"):
        kernel.backend = "gpu"


def test_quadrature_kernel_depends_on_the_heading_only_modulo_two_pi():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (14, 12))
    robot = HeadingRobot()
    shifted = HeadingRobot()
    shifted.actions = robot.actions + 2 * np.pi * np.array([[50.0], [-7.0]] * 9)
    a = quadrature_kernel(robot, grid)
    b = quadrature_kernel(shifted, grid)
    for ma, mb in zip(a.matrices(), b.matrices()):
        assert abs(ma - mb).max() < 1e-12


class _Stop(Exception):
    pass


def _room(resolution: float = 5.0):
    from pathlib import Path

    from reach_ros.config import load_params_file
    from reach_ros.model import build_model

    cfg = load_params_file(Path(__file__).resolve().parents[1] / "config" / "paper_room.yaml")
    return build_model(cfg.replace(**{"grid.resolution": resolution}))


@pytest.mark.slow
def test_a_joint_lp_can_be_cancelled_while_highs_runs():
    m = _room(2.0)  # large enough for HiGHS's simplex to iterate after presolve
    calls = []

    def progress(done: int, total: int) -> None:
        calls.append((done, total))
        raise _Stop

    with pytest.raises(_Stop):
        solve_lp(m.instance("reach_avoid_max", 10), joint=True, progress=progress)
    assert calls == [(0, 10)]  # called from inside HiGHS's run, before any stage is done


def test_lp_metadata_reports_the_status_highs_returned():
    m = _room()
    table = solve_lp(m.instance("reach_avoid_max", 3))
    assert table.metadata["solver"]["status"] == "Optimal"
    empty = solve_lp(m.instance("reach_avoid_max", 0))
    assert empty.metadata["solver"]["status"].startswith("nothing to solve")
