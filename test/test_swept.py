"""Swept-path semantics and the robot's footprint (issue 8): closed forms, builders, rollouts."""

import numpy as np
import pytest
from scipy.special import ndtr, ndtri

from reach_ros.cli import main
from reach_ros.config import ConfigError, load_params_file
from reach_ros.core.grid import Grid
from reach_ros.core.kernels import build_kernel
from reach_ros.core.motion import path_cells, path_clear, segment_cells, segment_cells_2d
from reach_ros.core.regions import Box, Polygon, Union, erode, inflate
from reach_ros.core.simulate import rollout
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.systems import HeadingRobot, double_integrator
from reach_ros.model import build_model, solve, table_key
from reach_ros.ros.plan import Planner

ROBOT = HeadingRobot(3.0, np.pi / 5, 18)


@pytest.fixture(scope="module")
def corridor():
    """0.5 m cells, 20 m x 20 m, one thin wall: the cell row y in [12, 12.5) across the grid."""
    grid = Grid((0.0, 0.0), (0.5, 0.5), (40, 40))
    free = np.ones(grid.shape, bool)
    free[24, :] = False
    return grid, free


def wall_miss_probability(u: float, gap: float, sigma: float = np.pi / 5, L: float = 3.0):
    """P(the straight step of length L misses a wall ``gap`` metres ahead along +y):
    the heading theta = u + w must satisfy L cos(theta) < gap."""
    half = np.arccos(gap / L)
    k = np.arange(-3, 4) * 2 * np.pi
    hit = (ndtr((half - u + k) / sigma) - ndtr((-half - u + k) / sigma)).sum()
    return 1.0 - hit


def test_swept_probability_of_a_thin_wall_is_the_mass_of_headings_that_miss_it(corridor):
    grid, free = corridor
    kernel = build_kernel(ROBOT, grid, "quadrature", path="swept", traversable=free)
    landing = build_kernel(ROBOT, grid, "quadrature")
    q = kernel.expectation(free.astype(float))
    q_land = landing.expectation(free.astype(float))
    cell = (20, 20)  # centre (10.25, 10.25): the wall's near edge is 1.75 m ahead along +y
    for a, u in enumerate(ROBOT.actions[:, 0]):
        assert q[a][cell] == pytest.approx(wall_miss_probability(u, 1.75), abs=1e-12)
    # landing-only semantics counts every landing beyond the wall as a success
    ahead = 0  # action 0 heads along +y, straight at the wall
    assert q_land[ahead][cell] - q[ahead][cell] > 0.5


@pytest.fixture(scope="module")
def short_corridor():
    """The corridor's middle, 8 m x 8 m from (6, 6): the same wall (cell row 12, y in
    [12, 12.5)), and every 3 m step from cell (8, 8) (centre (10.25, 10.25)) stays on the grid,
    so the per-pair Monte Carlo kernel has 256 cells to trace instead of 1600."""
    grid = Grid((6.0, 6.0), (0.5, 0.5), (16, 16))
    free = np.ones(grid.shape, bool)
    free[12, :] = False
    return grid, free


@pytest.mark.slow
@pytest.mark.parametrize("method", ["stencil", "monte_carlo"])
def test_sampled_builders_match_the_closed_form_within_sampling_error(short_corridor, method):
    grid, free = short_corridor
    samples = 2000
    kernel = build_kernel(ROBOT, grid, method, samples, seed=3, path="swept", traversable=free,
                          start="centre")
    q = kernel.expectation(free.astype(float))
    for a in (0, 3, 9):
        p = wall_miss_probability(ROBOT.actions[a, 0], 1.75)
        se = np.sqrt(p * (1 - p) / samples) + 1e-9
        assert abs(q[a][8, 8] - p) < 5 * se + 1e-12, (a, q[a][8, 8], p)


def brute_force_expectation(grid, free, values, cell_xy, u, n_angles=20000, spacing=0.004):
    """E[V(landing) 1{segment clear}] by heading quantiles and points every ``spacing`` m."""
    theta = u + ROBOT.heading_noise_std * ndtri((np.arange(n_angles) + 0.5) / n_angles)
    t = np.linspace(0.0, 1.0, int(ROBOT.step_length / spacing) + 1)
    x = cell_xy[0] + np.outer(np.sin(theta), t) * ROBOT.step_length
    y = cell_xy[1] + np.outer(np.cos(theta), t) * ROBOT.step_length
    j = np.floor((x - grid.origin[0]) / grid.resolution[0]).astype(int)
    i = np.floor((y - grid.origin[1]) / grid.resolution[1]).astype(int)
    inside = (j >= 0) & (j < grid.counts[0]) & (i >= 0) & (i < grid.counts[1])
    ok = np.where(inside, free[np.clip(i, 0, grid.counts[1] - 1),
                                np.clip(j, 0, grid.counts[0] - 1)], False).all(axis=1)
    return float(np.mean(ok * values[i[:, -1], j[:, -1]]))


@pytest.mark.slow
def test_swept_quadrature_is_exact_against_a_brute_force_segment_check():
    grid = Grid((0.0, 0.0), (0.5, 0.5), (30, 30))
    free = np.ones(grid.shape, bool)
    free[12:14, 4:20] = False  # a wall with an open end
    free[5:22, 17] = False  # a thin post across it
    rng = np.random.default_rng(5)
    values = rng.uniform(0.2, 1.0, grid.shape) * free
    q = build_kernel(ROBOT, grid, "quadrature", path="swept", traversable=free).expectation(values)
    for (i, j) in [(10, 10), (15, 16), (11, 19)]:
        centre = (grid.origin[0] + (j + 0.5) * 0.5, grid.origin[1] + (i + 0.5) * 0.5)
        for a in (0, 4, 13):
            ref = brute_force_expectation(grid, free, values, centre, ROBOT.actions[a, 0])
            assert q[a][i, j] == pytest.approx(ref, abs=2e-3), (i, j, a)


@pytest.mark.slow
def test_the_three_builders_agree_on_a_room_with_walls_for_starts_in_the_cell():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (24, 24))
    free = np.ones(grid.shape, bool)
    free[10, 3:20] = False
    free[4:16, 15] = False
    values = free.astype(float)
    quad = build_kernel(ROBOT, grid, "quadrature", path="swept", traversable=free, start="cell",
                        start_points=12).expectation(values)
    samples = 1500
    for method in ("stencil", "monte_carlo"):
        got = build_kernel(ROBOT, grid, method, samples, seed=1, path="swept", traversable=free,
                           start="cell").expectation(values)
        # binomial error with a floor of one sample (for probabilities near 0 or 1), over
        # 10,000 cell-action pairs; the quadrature's 12 x 12 midpoint rule adds about 1e-3
        se = np.sqrt((np.clip(quad * (1 - quad), 0, None) + 1 / samples) / samples)
        assert np.all(np.abs(got - quad) <= 5.5 * se + 3e-3), method


@pytest.mark.slow
def test_a_swept_kernel_never_exceeds_the_landing_kernel_and_rows_of_walls_are_empty(corridor):
    grid, free = corridor
    v = np.random.default_rng(2).uniform(size=grid.shape)
    for method in ("stencil", "quadrature"):
        swept = build_kernel(ROBOT, grid, method, 500, path="swept", traversable=free)
        landing = build_kernel(ROBOT, grid, method, 500)
        qs, ql = swept.expectation(v), landing.expectation(v * free)
        assert np.all(qs <= ql + 1e-12)
        assert np.all(qs[:, ~free] == 0)
        # the CSR expansion is the same operator as the FFT path with the correction
        mats = swept.matrices()
        for a in (0, 7):
            np.testing.assert_allclose((mats[a] @ v.ravel()).reshape(grid.shape), qs[a],
                                       atol=1e-12)


def test_segment_cells_are_the_cells_a_dense_walk_visits():
    rng = np.random.default_rng(0)
    g0 = rng.uniform(-5, 5, (400, 2))
    g1 = g0 + rng.uniform(-7, 7, (400, 2))
    cells, valid = segment_cells(g0, g1)
    t = np.linspace(0, 1, 20001)
    for r in range(0, 400, 37):
        walk = np.floor(g0[r] + t[:, None] * (g1[r] - g0[r])).astype(int)
        expected = {tuple(c) for c in walk}
        got = {tuple(c) for c in cells[r][valid[r]]}
        assert got == expected
    grid = Grid((0.0, 0.0), (0.5, 0.5), (20, 20))
    path = np.stack([g0[:50] + 5, g1[:50] + 5]) * 0.5
    flat = path_cells(grid, path)
    for r in range(50):
        scalar = segment_cells_2d(grid, *path[0, r], *path[1, r])
        assert scalar == [c for c in flat[r] if c != -2]


def test_bounding_box_shortcut_gives_the_same_verdict_as_tracing(corridor):
    grid, free = corridor
    rng = np.random.default_rng(4)
    x = rng.uniform(-1, 21, (5000, 2))
    states = ROBOT.path(x, rng.uniform(0, 2 * np.pi, (5000, 1)), np.zeros((5000, 1)))
    cells = path_cells(grid, states)
    traced = np.where(cells >= 0, free.ravel()[np.maximum(cells, 0)], cells == -2).all(axis=1)
    assert np.array_equal(path_clear(grid, free, states), traced)
    assert 0.2 < traced.mean() < 0.9


def test_inflation_and_erosion_are_exact_for_boxes_and_polygons():
    wall = Box((2.0, 2.0), (4.0, 3.0))
    grown = inflate(wall, 0.5)
    pts = np.array([[1.6, 2.5], [1.4, 2.5], [4.3, 3.3], [4.4, 3.4], [3.0, 3.49], [3.0, 3.51]])
    assert grown.contains(pts).tolist() == [True, False, True, False, True, False]
    tri = Polygon(((0.0, 0.0), (4.0, 0.0), (0.0, 4.0)))
    assert inflate(tri, 0.5).contains(np.array([[2.3, 2.3], [2.5, 2.5]])).tolist() == [True, False]
    room = erode(Box((0.0, 0.0), (10.0, 10.0)), 0.5)
    assert room.contains(np.array([[0.51, 5.0], [0.49, 5.0], [9.4, 9.4]])).tolist() == [
        True, False, True]
    # a disc inside one part of a union is inside the union (conservative where parts meet)
    two = erode(Union((Box((0.0, 0.0), (5.0, 5.0)), Box((5.0, 0.0), (10.0, 5.0)))), 1.0)
    assert two.contains(np.array([[2.5, 2.5], [7.5, 2.5]])).all()
    assert inflate(wall, 0.0) is wall and erode(room, 0.0) is room


def test_obstacles_from_boxes_and_from_the_same_map_inflate_alike(repo_root):
    boxes = build_model(load_params_file(repo_root / "config" / "paper_room.yaml"))
    mapped = build_model(load_params_file(repo_root / "config" / "paper_room_mapfile.yaml"))
    assert boxes.config["robot.radius"] == 0.5
    assert np.array_equal(boxes.safe_mask, mapped.safe_mask)
    bare = build_model(boxes.config.replace(**{"robot.radius": 0.0}))
    assert (~boxes.safe_mask).sum() > 2 * (~bare.safe_mask).sum()


@pytest.fixture(scope="module")
def served_room(repo_root):
    """The node's default configuration (swept, 0.5 m robot, 1 m cells), 10 steps."""
    model = build_model(load_params_file(repo_root / "config" / "paper_room.yaml"))
    return model, solve(model, "reach_avoid_max", horizon=10)


def starts_in_free_space(model, n, seed):
    """Start points uniform in the free part of random continue cells (a robot cannot stand
    where its body overlaps a wall)."""
    rng = np.random.default_rng(seed)
    cells = np.flatnonzero(model.safe_mask.ravel() & ~model.target_mask.ravel())
    centres = model.grid.centres()[rng.choice(cells, n, replace=False)]
    res = np.asarray(model.grid.resolution)
    starts = centres + rng.uniform(-0.5, 0.5, centres.shape) * res
    for _ in range(200):
        bad = ~model.safe_region.contains(starts)
        if not bad.any():
            return starts
        starts[bad] = centres[bad] + rng.uniform(-0.5, 0.5, (bad.sum(), 2)) * res
    raise AssertionError("no free start found in some cell")


#: per start, the served value may be below the continuous robot's success by this much (the
#: cell average and the conservative walls), and above it by at most this much (discretisation)
PESSIMISM_TOLERANCE = 0.15
OPTIMISM_TOLERANCE = 0.05


@pytest.mark.slow
def test_continuous_robot_under_the_served_policy_is_not_beaten_by_the_served_value(served_room):
    model, table = served_room
    starts = starts_in_free_space(model, 60, seed=7)
    n = 500
    # the truth: the inflated walls themselves, every motion checked every 5 cm
    result = rollout(table, model.system, starts, n_rollouts=n, seed=3,
                     safe_region=model.safe_region, target_region=model.target_region,
                     path="swept", path_spacing=0.05)
    v = table.value_at(starts, table.horizon)
    emp = result.success_rate
    sd = np.sqrt(np.maximum(emp * (1 - emp), 0.25 / n) / n)
    assert np.ptp(v) > 0.5
    assert np.all(v <= emp + 3 * sd + OPTIMISM_TOLERANCE), np.c_[starts, v, emp]
    assert np.all(v >= emp - 3 * sd - PESSIMISM_TOLERANCE), np.c_[starts, v, emp]
    # averaged over the starts the served value is not above the empirical success
    assert v.mean() - emp.mean() <= 3 * np.sqrt((sd**2).sum()) / len(sd)


def test_landing_semantics_is_optimistic_for_the_same_robot(served_room, repo_root):
    """The same check fails for the paper's landing-only, centre-start model: the test can
    tell a sound physics from an optimistic one."""
    model, _ = served_room
    cfg = model.config.replace(**{"safety.path": "landing", "kernel.start": "centre",
                                  "robot.radius": 0.0, "obstacles.boxes": [20.0, 0.0, 21.0, 50.0]})
    thin = build_model(cfg)
    table = solve(thin, "reach_avoid_max", horizon=10)
    truth = build_model(cfg.replace(**{"safety.path": "swept"}))
    starts = starts_in_free_space(truth, 40, seed=1)
    result = rollout(table, thin.system, starts, n_rollouts=300, seed=3,
                     safe_region=truth.safe_region, target_region=truth.target_region,
                     path="swept", path_spacing=0.05)
    v = table.value_at(starts, table.horizon)
    assert v.mean() - result.success_rate.mean() > 0.05


def test_plans_never_cross_an_inflated_obstacle(served_room):
    model, table = served_room
    planner = Planner(table, model.system, yaw_actions=True)
    starts = starts_in_free_space(model, 150, seed=2)
    reasons = set()
    for x, y in starts:
        points, reason = planner.plan_with_reason(float(x), float(y), table.horizon)
        reasons.add(reason)
        for (x0, y0, _), (x1, y1, _) in zip(points, points[1:]):
            t = np.linspace(0.0, 1.0, 301)[:, None]
            seg = np.array([x0, y0]) + t * np.array([x1 - x0, y1 - y0])
            assert model.safe_region.contains(seg[:-1]).all() or reason == "target"
    assert "target" in reasons


def test_dp_and_lp_agree_on_a_swept_kernel(repo_root):
    from reach_ros.core.solvers.lp import solve_lp

    cfg = load_params_file(repo_root / "config" / "paper_room.yaml").replace(
        **{"grid.resolution": 5.0, "robot.radius": 0.0, "kernel.method": "quadrature"})
    model = build_model(cfg)
    assert model.kernel.path == "swept"
    for problem in ("reach_avoid_max", "invariance_min"):
        dp = solve_dp(model.instance(problem, 6))
        lp = solve_lp(model.instance(problem, 6), joint=True)
        np.testing.assert_allclose(lp.values, dp.values, atol=1e-8)


def test_the_semantics_is_part_of_the_cache_key_and_the_metadata(repo_root):
    cfg = load_params_file(repo_root / "config" / "paper_room.yaml").replace(
        **{"grid.resolution": 5.0})
    swept = build_model(cfg)
    landing = build_model(cfg.replace(**{"safety.path": "landing"}))
    wider = build_model(cfg.replace(**{"robot.radius": 1.0}))
    keys = {table_key(m, "reach_avoid_max") for m in (swept, landing, wider)}
    assert len(keys) == 3
    table = solve(swept, "reach_avoid_max", horizon=3)
    assert table.metadata["safety"] == {"path": "swept", "robot_radius": 0.5, "substeps": 8}


def test_a_new_map_reuses_the_motions_and_matches_a_fresh_build(repo_root):
    cfg = load_params_file(repo_root / "config" / "paper_room.yaml").replace(
        **{"grid.resolution": 2.0})
    first = build_model(cfg)
    moved = cfg.replace(**{"obstacles.boxes": [10.0, 10.0, 30.0, 12.0]})
    reused = build_model(moved, kernel=first.kernel)
    fresh = build_model(moved)
    assert reused.kernel.motion is first.kernel.motion
    v = np.random.default_rng(0).uniform(size=reused.grid.shape)
    np.testing.assert_allclose(reused.kernel.expectation(v), fresh.kernel.expectation(v),
                               atol=1e-12)


def test_double_integrator_motion_is_the_constant_acceleration_path():
    di = double_integrator(dt=0.5)
    x = np.array([[0.0, 1.0]])
    w = np.array([[0.5 * 0.25 * 0.2, 0.5 * 0.2]])  # eta = 0.2 m/s^2 held over the step
    states = di.path(x, np.array([[1.0]]), w, substeps=4)
    assert states.shape == (5, 1, 2)
    np.testing.assert_allclose(states[-1], di.next_state(x, np.array([[1.0]]), w))
    t = 0.25
    np.testing.assert_allclose(states[2, 0], [1.0 * t + 0.5 * 1.2 * t * t, 1.0 + 1.2 * t],
                               atol=1e-9)
    # braking hard past a wall: the end points are safe, the path in between is not
    grid = Grid((-2.0, -3.0), (0.1, 0.2), (40, 30))
    free = np.ones(grid.shape, bool)
    free[:, 23] = False  # positions in [0.3, 0.4)
    fast = np.array([[0.0, 2.9]])
    brake = di.path(fast, np.array([[-11.6]]), np.zeros((1, 2)), substeps=16)
    assert abs(brake[-1, 0, 0]) < 1e-9 < 0.3 < brake[:, 0, 0].max()  # turns at 2.9^2 / 23.2 m
    assert not path_clear(grid, free, brake)[0]
    assert path_clear(grid, free, brake[[0, -1]])[0]


@pytest.mark.parametrize(("change", "field"), [
    ({"robot.radius": -0.1}, "robot.radius"),
    ({"robot.radius": float("inf")}, "robot.radius"),
    ({"robot.radius": 30.0}, "robot.radius"),
    ({"system.substeps": 0}, "system.substeps"),
    ({"system.substeps": 10**6}, "system.substeps"),
    ({"safety.path": "teleport"}, "safety.path"),
])
def test_bad_footprint_or_path_settings_name_the_parameter(repo_root, change, field):
    cfg = load_params_file(repo_root / "config" / "paper_room.yaml")
    with pytest.raises(ConfigError) as err:
        build_model(cfg.replace(**change))
    assert err.value.name == field


def test_cli_exits_2_on_a_radius_that_leaves_no_free_cell(tmp_path, repo_root, capsys):
    text = (repo_root / "config" / "paper_room.yaml").read_text()
    path = tmp_path / "wide.yaml"
    path.write_text(text.replace("radius: 0.5", "radius: 26.0"))
    assert main(["compute", str(path), "--horizon", "2", "--out", str(tmp_path / "t.npz")]) == 2
    err = capsys.readouterr().err
    assert "robot.radius" in err and str(path) in err
