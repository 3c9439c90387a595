"""The holonomic point robot, the system added by the recipe of docs/design.md ("Adding a
system"): its shipped configuration builds, its DP and LPs agree, and its served values agree
with rollouts of the continuous robot."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.config import ConfigError, load_params_file, validate
from reach_ros.core.simulate import rollout
from reach_ros.core.systems import PointRobot
from reach_ros.model import build_model, solve

CONFIG = "config/point_room.yaml"


@pytest.fixture(scope="module")
def point_room():
    model = build_model(load_params_file(CONFIG))
    return model, solve(model, "reach_avoid_max")


def test_point_robot_moves_by_its_held_velocity_plus_noise():
    robot = PointRobot(((1.0, 0.0), (0.0, -2.0)), dt=0.5, velocity_noise_std=0.1)
    x = np.array([[1.0, 2.0], [1.0, 2.0]])
    w = np.array([[0.2, -0.2], [0.0, 0.0]])
    assert np.allclose(robot.next_state(x, robot.actions, w), [[1.6, 1.9], [1.0, 1.0]])
    path = robot.path(x, robot.actions, w, substeps=8)
    assert path.shape == (2, 2, 2)  # the straight segment is exact: one chord
    assert robot.translation_invariant
    with pytest.raises(ValueError, match="velocities"):
        PointRobot(())


def test_shipped_point_room_is_a_stencil_kernel_with_velocity_actions(point_room):
    model, table = point_room
    assert model.kernel.to_dict()["method"] == "stencil"
    assert table.values.shape == (31, 40, 40)
    assert np.allclose(table.actions[:2], [[1.0, 0.0], [0.7071, 0.7071]])
    assert table.metadata["action_units"] == "input"
    assert table.values_at(30)[model.target_mask].min() == 1.0


def test_point_robot_dp_matches_the_stage_wise_and_joint_lps():
    cfg = validate({"system.type": "point_robot", "grid.size": [3.0, 2.0],
                    "grid.resolution": 0.25, "horizon": 5, "default_horizon": 5,
                    "system.dt": 0.5, "kernel.samples": 300,
                    "obstacles.boxes": [1.0, 0.0, 1.25, 1.25],
                    "target.boxes": [2.25, 0.0, 3.0, 0.75]})
    model = build_model(cfg)
    for problem in ("reach_avoid_max", "invariance_min"):
        dp = solve(model, problem, method="dp")
        for method in ("lp", "lp-joint"):
            lp = solve(model, problem, method=method)
            assert np.abs(lp.values - dp.values).max() < 1e-7, (problem, method)
            # the policies agree wherever the value is not within the LP's tolerance of 0
            live = dp.values[:-1] > 1e-6
            assert np.array_equal(lp.policy[live], dp.policy[live]), (problem, method)


@pytest.mark.slow
def test_served_point_robot_values_agree_with_continuous_rollouts(point_room):
    """Starts uniform in 16 cells, the served policy, the true inflated wall, every segment
    checked every 5 cm: the served V is above the empirical success by at most its 99 %
    interval (300 rollouts: at most +-0.075) plus 0.05 (the gridding: the nominal table is an
    estimate; the sound bounds are the guarantee), below it by at most 0.2, and below it on
    average (the cell abstraction re-spreads the robot over its landing cell each step)."""
    model, table = point_room
    h = 30
    v0 = table.values_at(h)
    cont = model.safe_mask & ~model.target_mask & (v0 > 0.05) & (v0 < 0.98)
    rng = np.random.default_rng(0)
    cells = rng.choice(np.flatnonzero(cont.reshape(-1)), 16, replace=False)
    per_cell = 300
    centres = np.repeat(model.grid.centres()[cells], per_cell, axis=0)
    starts = centres + rng.uniform(-0.5, 0.5, centres.shape) * np.asarray(model.grid.resolution)
    keep = model.safe_region.contains(starts)
    result = rollout(table, model.system, starts, n_rollouts=1, seed=1,
                     safe_region=model.safe_region, target_region=model.target_region,
                     horizon=h, path="swept", path_spacing=0.05)
    success = np.where(keep, result.success_rate, np.nan).reshape(len(cells), per_cell)
    empirical = np.nanmean(success, axis=1)
    n = np.sum(~np.isnan(success), axis=1)
    interval = 2.576 * np.sqrt(np.clip(empirical * (1 - empirical), 0.01, None) / n)
    served = v0.reshape(-1)[cells]
    gap = empirical - served
    assert np.all(-gap <= interval + 0.05), gap
    assert np.all(gap <= 0.2), gap
    assert gap.mean() > 0.0, gap.mean()


def test_point_robot_refuses_sound_bounds_with_the_declared_reason():
    with pytest.raises(ConfigError, match="bounds.mode.*point_robot.*heading robot"):
        validate({"system.type": "point_robot", "bounds.mode": "lower"})
    with pytest.raises(ConfigError, match="system.velocities"):
        validate({"system.type": "point_robot", "system.velocities": [1.0, 0.0, 2.0]})
