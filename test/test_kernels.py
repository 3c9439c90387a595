"""Kernel builders agree: Monte Carlo per pair, shared stencil, exact heading quadrature."""

import numpy as np
import pytest

from reach_ros.core.grid import Grid
from reach_ros.core.kernels import (
    SparseKernel,
    build_kernel,
    monte_carlo_kernel,
    quadrature_kernel,
    stencil_kernel,
)
from reach_ros.core.systems import HeadingRobot, double_integrator
from reach_ros.frames import heading_to_yaw, yaw_to_heading

GRID = Grid((0.0, 0.0), (1.0, 1.0), (14, 12))
ROBOT = HeadingRobot()


def _dense(kernel):
    return np.stack([m.toarray() for m in kernel.matrices()])


def test_quadrature_rows_are_probabilities_and_lose_mass_only_at_the_edge():
    k = _dense(quadrature_kernel(ROBOT, GRID))
    rows = k.sum(axis=2)
    assert np.all(k >= 0) and np.all(rows <= 1 + 1e-12)
    centre = GRID.cell_index(np.array([[7.5, 6.5]]))[0]
    # 3 m steps from the middle of a 14 x 12 grid: mass leaves only through the tails
    assert np.all(rows[:, centre] > 0.99)
    corner = GRID.cell_index(np.array([[0.5, 0.5]]))[0]
    assert np.all(rows[:, corner] < 0.9)


def test_monte_carlo_matches_quadrature_within_sampling_error():
    samples = 2000
    mc = _dense(monte_carlo_kernel(ROBOT, GRID, samples=samples, seed=3))
    exact = _dense(quadrature_kernel(ROBOT, GRID))
    sigma = np.sqrt(exact * (1 - exact) / samples)
    assert np.all(np.abs(mc - exact) <= 5.5 * sigma + 2.0 / samples)
    assert np.abs(mc - exact).max() > 0  # really sampled


@pytest.mark.slow
def test_stencil_matches_quadrature_within_sampling_error():
    samples = 100_000  # the bound is in units of its own sampling error
    st = _dense(stencil_kernel(ROBOT, GRID, samples=samples, seed=1))
    exact = _dense(quadrature_kernel(ROBOT, GRID))
    sigma = np.sqrt(exact * (1 - exact) / samples)
    assert np.all(np.abs(st - exact) <= 5.5 * sigma + 1e-12)


def test_stencil_fft_expectation_equals_its_sparse_matrices_including_the_edges():
    kernel = quadrature_kernel(ROBOT, GRID)
    kernel.backend = "fft"
    sparse = SparseKernel(GRID, kernel.matrices(), "quadrature", {})
    v = np.random.default_rng(0).random(GRID.shape)
    np.testing.assert_allclose(kernel.expectation(v), sparse.expectation(v), atol=1e-14)


def test_tiled_fft_expectation_equals_one_tile():
    grid = Grid((0.0, 0.0), (0.5, 0.5), (70, 45))
    whole = quadrature_kernel(ROBOT, grid)
    whole.backend = "fft"
    v = np.random.default_rng(1).random(grid.shape)
    v[:, :30] = 0.0  # a region of exact zeros exercises the skipped tiles
    tiled = quadrature_kernel(ROBOT, grid)
    tiled.tile_size = 16
    tiled.tiles_per_batch = 3
    tiled.backend = "fft"
    np.testing.assert_allclose(tiled.expectation(v), whole.expectation(v), atol=1e-14)


def test_monte_carlo_kernel_is_reproducible_from_its_seed():
    a = _dense(monte_carlo_kernel(ROBOT, GRID, samples=50, seed=7))
    b = _dense(monte_carlo_kernel(ROBOT, GRID, samples=50, seed=7))
    c = _dense(monte_carlo_kernel(ROBOT, GRID, samples=50, seed=8))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0


def test_auto_kernel_takes_the_stencil_only_for_translation_invariant_dynamics():
    assert build_kernel(ROBOT, GRID, "auto", 100).method == "stencil"
    di = double_integrator()
    grid = Grid((-2.0, -2.0), (0.25, 0.25), (16, 16))
    k = build_kernel(di, grid, "auto", 200)
    assert k.method == "monte_carlo"
    rows = _dense(k).sum(axis=2)
    assert np.all(rows <= 1 + 1e-12)
    with pytest.raises(ValueError, match="translation-invariant"):
        stencil_kernel(di, grid)


def test_heading_to_yaw_follows_rep_103():
    # the paper's heading 0 points along +y (yaw pi/2); heading pi/2 points along +x (yaw 0)
    np.testing.assert_allclose(heading_to_yaw(np.array([0.0, np.pi / 2, np.pi])),
                               [np.pi / 2, 0.0, -np.pi / 2])
    theta = np.linspace(0, 2 * np.pi, 13)[:-1]
    np.testing.assert_allclose(np.cos(yaw_to_heading(heading_to_yaw(theta)) - theta), 1.0)
    # driving with heading theta moves along (cos yaw, sin yaw)
    x = ROBOT.next_state(np.zeros((12, 2)), theta, np.zeros(12))
    yaw = heading_to_yaw(theta)
    np.testing.assert_allclose(x, 3.0 * np.c_[np.cos(yaw), np.sin(yaw)], atol=1e-12)


def test_user_defined_callable_system_gets_a_monte_carlo_kernel():
    from reach_ros.core.systems import CallableSystem

    # a 1-D conveyor: move u cells, then slip back one cell with probability 0.25
    system = CallableSystem(
        next_state_fn=lambda x, u, w: x + u - (w < 0.25),
        noise_fn=lambda rng, n: rng.random(n),
        actions=np.array([1.0, 2.0]),
        state_dim=1,
    )
    grid = Grid((0.0,), (1.0,), (10,))
    k = _dense(monte_carlo_kernel(system, grid, samples=4000, seed=0))
    assert abs(k[1, 3, 5] - 0.75) < 0.03 and abs(k[1, 3, 4] - 0.25) < 0.03
    assert abs(k[0, 3, 4] - 0.75) < 0.03 and abs(k[0, 3, 3] - 0.25) < 0.03
    assert k[1, 9].sum() < 0.3  # steps past the end leave the grid
