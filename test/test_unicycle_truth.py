"""The independent continuous simulator of the differential drive
(reach_ros.experiments.unicycle_truth): closed forms for its geometry, arcs and noise, and the
physics table it reports for a served table."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from reach_ros.cli import main
from reach_ros.config import load_params_file
from reach_ros.experiments.unicycle_truth import (
    Geometry,
    arc_points,
    command_noise_std,
    physical_table,
    simulate_pairs,
    step,
)
from reach_ros.model import build_model, solve

WALL_ROOM = """
/**:
  ros__parameters:
    problems: [reach_avoid_max]
    horizon: 12
    default_horizon: 12
    grid: {{origin: [0.0, 0.0], size: [8.0, 6.0], resolution: 1.0, yaw_bins: 8}}
    system: {{type: unicycle, speed_noise_std: {speed_std}, turn_rate_noise_std: {turn_std},
              speed_noise_per_speed: 0.0, turn_rate_noise_per_turn_rate: 0.0,
              turn_rate_noise_per_speed: 0.0}}
    kernel: {{samples: 200}}
    robot: {{radius: 0.25}}
    obstacles: {{boxes: [5.0, 0.0, 6.0, 4.0]}}
    target: {{boxes: [6.0, 0.0, 8.0, 2.0]}}
"""


def _room(tmp_path, speed_std: float = 0.05, turn_std: float = 0.0):
    path = tmp_path / "wall_room.yaml"
    path.write_text(WALL_ROOM.format(speed_std=speed_std, turn_std=turn_std))
    return load_params_file(path)


def test_footprint_is_free_only_beyond_the_radius_of_walls_and_room_edge(tmp_path):
    geo = Geometry.from_config(_room(tmp_path))
    pts = np.array([[4.74, 1.0], [4.76, 1.0],  # the wall's face at x = 5 inflated by 0.25
                    [5.5, 4.24], [5.5, 4.26],  # its top face at y = 4
                    [6.0 + 0.17, 4.17], [6.0 + 0.18, 4.18],  # its corner: distance 0.24 / 0.255
                    [0.24, 3.0], [0.26, 3.0], [3.0, 5.76], [3.0, 5.74]])  # the room's edges
    assert geo.free(pts).tolist() == [True, False, False, True, False, True,
                                      False, True, False, True]


def test_target_counts_only_where_the_robot_can_stand(tmp_path):
    geo = Geometry.from_config(_room(tmp_path))
    states = np.array([[7.0, 1.0, 0.0], [6.1, 1.0, 0.0], [7.0, 2.5, 0.0]])
    assert geo.in_target(states).tolist() == [True, False, False]


def test_arc_points_follow_the_unicycle_ode():
    rng = np.random.default_rng(1)
    start = np.column_stack([rng.uniform(0, 5, 6), rng.uniform(0, 5, 6),
                             rng.uniform(-np.pi, np.pi, 6)])
    speed = np.array([0.5, 0.25, 0.0, 0.5, 0.3, 0.4])
    rate = np.array([1.0, -0.5, 1.0, 0.0, 1e-9, -2.0])
    # explicit midpoint integration of x' = v cos yaw, y' = v sin yaw, yaw' = w
    x = start.copy()
    n, dt = 20000, 0.5
    for _ in range(n):
        mid = x[:, 2] + 0.5 * rate * dt / n
        x[:, 0] += speed * np.cos(mid) * dt / n
        x[:, 1] += speed * np.sin(mid) * dt / n
        x[:, 2] += rate * dt / n
    end = arc_points(start, speed, rate, np.array([dt]))[0]
    np.testing.assert_allclose(end[:, :2], x[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(end[:, 2] - x[:, 2]), 1.0, atol=1e-12)


def test_one_step_towards_a_wall_collides_with_the_normal_cdf_probability(tmp_path):
    cfg = _room(tmp_path, speed_std=0.05, turn_std=0.0)
    geo = Geometry.from_config(cfg)
    n = 40000
    rng = np.random.default_rng(7)
    x0 = 4.48  # 0.27 m from the inflated face; 0.25 m nominal travel in dt = 0.5 s at 0.5 m/s
    states = np.tile([x0, 1.0, 0.0], (n, 1))
    speed = 0.5 + 0.05 * rng.standard_normal(n)
    _, free = step(geo, states, speed, np.zeros(n), 0.5)
    expected = norm.sf(((4.75 - x0) / 0.5 - 0.5) / 0.05)
    se = np.sqrt(expected * (1 - expected) / n)
    assert abs((1 - free.mean()) - expected) < 4 * se


def test_a_wall_crossed_between_start_and_landing_is_a_collision(tmp_path):
    geo = Geometry.from_config(_room(tmp_path))
    # 2 m straight through the 1 m wall from x = 4.0 to 6.0: both ends are free
    assert geo.free(np.array([[4.0, 1.0], [6.5, 1.0]])).all()
    _, free = step(geo, np.array([[4.0, 1.0, 0.0]]), np.array([5.0]), np.zeros(1), 0.5)
    assert not free[0]


def test_rollouts_of_one_straight_step_succeed_with_the_normal_cdf_probability(tmp_path):
    """One action (0.5 m/s straight) facing a target strip just before a wall: a rollout of
    one step succeeds iff the landing x falls in [4.65, 4.75) (beyond, the footprint meets
    the wall inflated to x = 4.75), so its rate is a difference of two normal CDFs."""
    text = WALL_ROOM.format(speed_std=0.05, turn_std=0.0).replace(
        "boxes: [6.0, 0.0, 8.0, 2.0]", "boxes: [4.65, 0.0, 4.9, 2.0]").replace(
        "type: unicycle,", "type: unicycle, speeds: [0.5], turn_rates: [0.0],").replace(
        "resolution: 1.0", "resolution: 0.25")
    path = tmp_path / "strip.yaml"
    path.write_text(text)
    cfg = load_params_file(path)
    table = solve(build_model(cfg), "reach_avoid_max")
    n, x0 = 20000, 4.45
    starts = np.tile([x0, 1.0, 0.0], (n, 1))
    rate = simulate_pairs(table, cfg, starts, np.ones(n, np.int64), seed=5).mean()
    z = lambda edge: ((edge - x0) / 0.5 - 0.5) / 0.05  # noqa: E731
    expected = norm.cdf(z(4.75)) - norm.cdf(z(4.65))
    assert abs(rate - expected) < 4 * np.sqrt(expected * (1 - expected) / n)
    # in the target already: success at step 0; in collision: never
    assert simulate_pairs(table, cfg, np.array([[4.7, 1.0, 0.0]]), np.array([1])).all()
    assert not simulate_pairs(table, cfg, np.array([[4.9, 1.0, 0.0]]), np.array([3])).any()


def test_command_noise_reads_the_configured_standard_deviations(tmp_path):
    cfg = _room(tmp_path, speed_std=0.05, turn_std=0.1).replace(
        **{"system.speed_noise_per_speed": 0.1, "system.turn_rate_noise_per_turn_rate": 0.2,
           "system.turn_rate_noise_per_speed": 0.4})
    sv, sw = command_noise_std(cfg, np.array([[0.5, 1.0], [0.25, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(sv, [0.1, 0.075, 0.05])
    np.testing.assert_allclose(sw, [0.5, 0.2, 0.1])


def test_physics_table_of_a_small_room_has_every_statistic(tmp_path):
    # 0.5 m cells: at 1 m the whole-cell rule leaves no safe way round the wall to the dock
    cfg = _room(tmp_path, speed_std=0.05, turn_std=0.1).replace(**{"grid.resolution": 0.5})
    table = solve(build_model(cfg), "reach_avoid_max")
    stats = physical_table(table, cfg, pairs=12, rollouts=40, max_h=12, seed=3)
    assert 0 < stats["pairs"] <= 12 and stats["rollouts"] == 40
    for key in ("mean_abs_gap", "share_V_over_0.2", "share_V_over_0.1", "share_emp_over_0.2"):
        assert 0.0 <= stats[key] <= 1.0
    assert -1.0 <= stats["worst_gap"] <= stats["mean_gap"] <= 1.0


def test_physics_table_says_so_when_no_cell_has_a_value_to_measure(tmp_path):
    cfg = _room(tmp_path)  # 1 m cells: the dock is cut off, every V is 0 or 1
    table = solve(build_model(cfg), "reach_avoid_max")
    with pytest.raises(ValueError, match="nothing to measure"):
        physical_table(table, cfg, pairs=4, rollouts=4)


def test_physics_table_refuses_a_table_of_another_problem(tmp_path):
    cfg = _room(tmp_path).replace(problems=["reach_max"])
    table = solve(build_model(cfg), "reach_max")
    with pytest.raises(ValueError, match="reach_avoid_max"):
        physical_table(table, cfg, pairs=2, rollouts=2)


def test_bench_refuses_a_malformed_unicycle_grid(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--suite", "physics", "--unicycle-grid", "1.0"])
    assert exc.value.code == 2
    assert "RES,YAW_BINS" in capsys.readouterr().err
