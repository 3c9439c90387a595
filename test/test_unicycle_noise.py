"""The differential drive's noise grows with its command: a robot told to stand still stays
in its cell, and the policy no longer counts on creeping into the dock."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.config import ConfigError, load_params_file
from reach_ros.core.grid import Grid, heading_grid
from reach_ros.core.kernels import heading_stencil_kernel
from reach_ros.core.systems import Unicycle
from reach_ros.experiments.common import paper_params_file
from reach_ros.model import build_model, solve


def test_noise_std_is_the_floor_plus_terms_proportional_to_the_command():
    robot = Unicycle(speed_noise_std=0.01, turn_rate_noise_std=0.02, speed_noise_per_speed=0.1,
                     turn_rate_noise_per_turn_rate=0.2, turn_rate_noise_per_speed=0.4)
    std = robot.noise_std(np.array([[0.0, 0.0], [0.5, 0.0], [0.0, -1.0], [0.25, 0.5]]))
    np.testing.assert_allclose(std, [[0.01, 0.02], [0.06, 0.22], [0.01, 0.22],
                                     [0.035, 0.22]])


def test_a_robot_commanded_to_stand_still_does_not_move():
    robot = Unicycle()
    rest = int(np.flatnonzero((robot.actions == 0).all(axis=1))[0])
    x = np.array([[1.0, 2.0, 0.3]] * 1000)
    w = robot.sample_noise(np.random.default_rng(0), 1000)
    np.testing.assert_allclose(robot.next_state(x, robot.actions[[rest] * 1000], w), x,
                               rtol=0, atol=1e-12)
    moving = robot.next_state(x, np.tile([0.5, 0.0], (1000, 1)), w)
    assert moving[:, 0].std() > 0.01 and moving[:, 2].std() > 0.02  # speed and heading drift


@pytest.mark.parametrize("path", ["landing", "swept"])
def test_kernel_row_at_rest_is_the_cell_itself(path):
    robot = Unicycle()
    grid = heading_grid(Grid((0.0, 0.0), (0.25, 0.25), (8, 8)), 16)
    trav = np.ones(grid.planar().shape, bool)
    kernel = heading_stencil_kernel(robot, grid, 500, 0, path,
                                    trav if path == "swept" else None)
    rest = int(np.flatnonzero((robot.actions == 0).all(axis=1))[0])
    mat = kernel.matrices()[rest]
    n_xy = 64
    for k in (0, 5, 15):
        cell = k * n_xy + 3 * 8 + 4
        row = mat.getrow(cell)
        assert row.indices.tolist() == [cell]
        assert row.data[0] == pytest.approx(1.0, abs=1e-12)


def test_defaults_and_the_shipped_room_do_not_drift_at_rest():
    cfg = load_params_file(paper_params_file("unicycle_room.yaml"))
    robot = build_model(cfg.replace(**{"grid.resolution": 5.0, "grid.yaw_bins": 4,
                                       "kernel.samples": 1})).system
    assert robot.noise_std(np.zeros((1, 2))).tolist() == [[0.0, 0.0]]


def test_a_negative_noise_growth_is_refused_with_the_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("/**:\n  ros__parameters:\n    system: {type: unicycle, "
                    "speed_noise_per_speed: -0.1}\n")
    with pytest.raises(ConfigError, match="system.speed_noise_per_speed"):
        load_params_file(path)


@pytest.mark.slow
def test_policy_does_not_creep_into_the_dock_from_below_it():
    """The shipped room's dock corner at its resolution (0.25 m x 36 yaw bins), cropped to
    8 m x 10 m: from x [4.25, 4.5), y [41.75, 42), just below the dock, facing away from it
    (yaw -pi/2) one step of 0.5 s cannot reach it; a constant speed noise made V_1 > 0 there
    (the robot at v = 0 crept backwards over the edge) and the policy chose to stand still.
    The step is 0.5 s (the shipped 3 s turns a robot round within a step: it may reach the
    dock by driving, which is not creep)."""
    cfg = load_params_file(paper_params_file("unicycle_room.yaml")).replace(
        **{"grid.origin": [0.0, 38.0], "grid.size": [8.0, 8.0], "horizon": 2,
           "default_horizon": 2, "kernel.samples": 300, "system.dt": 0.5})
    table = solve(build_model(cfg), "reach_avoid_max")
    pose = np.array([[4.375, 41.875, -np.pi / 2]])
    assert table.value_at(pose, 1)[0] == 0.0
    facing = np.array([[4.375, 41.875, np.pi / 2]])  # facing the dock: one step reaches it
    assert table.value_at(facing, 1)[0] > 0.9
    assert table.actions[table.action_index_at(facing, 1)[0]][0] > 0
