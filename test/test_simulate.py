"""Rollouts judge success on the grid the table was solved on (issue 12, item 5)."""

from __future__ import annotations

import numpy as np

from reach_ros.core.grid import Grid
from reach_ros.core.kernels import monte_carlo_kernel
from reach_ros.core.regions import Box
from reach_ros.core.simulate import rollout
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.solvers.instance import ProblemInstance
from reach_ros.core.systems import CallableSystem


def test_a_target_region_beyond_the_grid_is_never_reached_in_a_rollout():
    # a robot that moves 1 m in +x per step on a 5 x 1 grid; the target lies past the edge
    grid = Grid((0.0, 0.0), (1.0, 1.0), (5, 1))
    robot = CallableSystem(lambda x, u, w: x + np.asarray(u).reshape(-1, 1) * [1.0, 0.0],
                           lambda rng, n: np.zeros((n, 1)), np.array([[1.0]]))
    kernel = monte_carlo_kernel(robot, grid, samples=1)
    target = Box((5.0, 0.0), (8.0, 1.0))  # entirely off the grid
    safe = Box((0.0, 0.0), (8.0, 1.0))
    table = solve_dp(
        ProblemInstance.of("reach_avoid_max", kernel, safe.mask(grid), target.mask(grid), 4)
    )
    assert np.all(table.values == 0.0)  # the DP cannot see a target off its grid
    result = rollout(table, robot, np.array([[3.5, 0.5]]), n_rollouts=5, safe_region=safe,
                     target_region=target)
    assert result.success_rate[0] == 0.0  # before: 1.0, the step off the grid "reached" T
