"""Certified bounds on the unicycle's (x, y, yaw) grid (issue 19, item 2; docs/bounds.md,
"The differential-drive robot").

The pieces against dense samples (noise masses, landing windows, swept windows), the robust DP
against Monte Carlo of the continuous robot (:mod:`reach_ros.experiments.unicycle_truth`'s
independent simulator: true geometry, exact arcs, the footprint along the arcs) from random and
adversarial start points, the sandwich with the nominal table, and the memory refusal.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from reach_ros.core.bounds import (
    BoundError,
    BoundSettings,
    UnicycleBoundOperator,
    check_bounds,
    solve_bounds,
)
from reach_ros.core.bounds.unicycle import (
    NOISE_RANGE,
    axis_intervals,
    chord_factor_range,
    sincos_range,
)
from reach_ros.core.grid import Grid, heading_grid
from reach_ros.core.problems import PROBLEMS
from reach_ros.core.systems import Unicycle
from reach_ros.experiments.unicycle_truth import arc_points, simulate_pairs, unicycle_config
from reach_ros.model import build_model, solve

ROBOT = Unicycle(dt=2.0)
GRID = heading_grid(Grid((0.0, 0.0), (1.0, 1.0), (6, 6)), 8)


def _normal_cdf(x: np.ndarray) -> np.ndarray:
    return np.array([0.5 * math.erfc(-v / math.sqrt(2.0)) for v in np.ravel(x)])


def test_noise_interval_masses_bracket_the_normal_mass_and_leave_only_the_tails():
    for sigma, k in ((0.05, 7), (0.3, 40), (1.0, 1)):
        edges, low, up = axis_intervals(sigma, k)
        true = np.diff(_normal_cdf(edges / sigma))
        assert (low <= true).all() and (true <= up).all()
        assert low.sum() <= 1.0 and up.sum() + 2 * _normal_cdf(np.array([-NOISE_RANGE]))[0] >= 1
        assert edges[0] <= -NOISE_RANGE * sigma and edges[-1] >= NOISE_RANGE * sigma
    edges, low, up = axis_intervals(0.0, 5)  # zero std: a point mass
    assert edges.tolist() == [0.0, 0.0] and low.tolist() == [1.0] and up.tolist() == [1.0]


def test_sinc_and_trigonometric_ranges_contain_dense_samples():
    rng = np.random.default_rng(0)
    a = rng.uniform(-12, 12, 400)
    b = a + rng.uniform(0, 7, 400)
    s_lo, s_hi, c_lo, c_hi = sincos_range(a, b)
    u_lo, u_hi = chord_factor_range(a / 3, b / 3)
    t = np.linspace(0, 1, 2001)[:, None]
    x = a + t * (b - a)
    assert (np.sin(x) >= s_lo).all() and (np.sin(x) <= s_hi).all()
    assert (np.cos(x) >= c_lo).all() and (np.cos(x) <= c_hi).all()
    sinc = np.sinc(x / 3 / np.pi)
    assert (sinc >= u_lo).all() and (sinc <= u_hi).all()
    # tight where the samples reach the extremes
    assert np.abs(np.sin(x).max(axis=0) - s_hi).max() < 1e-5


def _samples(op: UnicycleBoundOperator, a: int, j: int, rng, n: int):
    """Start points in lattice cell (0, 0, j), noise pairs and realised (speed, rate)."""
    rx, ry, rpsi = op.grid.resolution
    pairs = op.pairs[a]
    i = rng.integers(0, len(pairs), n)
    f = rng.uniform(0, 1, (n, 2))
    f[: n // 4] = np.round(f[: n // 4])  # interval edges too
    speed = pairs[i, 0] + f[:, 0] * (pairs[i, 1] - pairs[i, 0])
    rate = pairs[i, 2] + f[:, 1] * (pairs[i, 3] - pairs[i, 2])
    start = np.stack([rng.uniform(0, rx, n), rng.uniform(0, ry, n),
                      op.grid.origin[2] + (j + rng.uniform(0, 1, n)) * rpsi], axis=1)
    return i, start, speed, rate


@pytest.mark.parametrize("dt", [0.5, 2.0, 5.0])
def test_landing_windows_hold_the_end_points_of_dense_samples(dt):
    robot = Unicycle(dt=dt)
    op = UnicycleBoundOperator.build(robot, GRID, BoundSettings(2, 64, 0, 2))
    rng = np.random.default_rng(1)
    rx, ry, rpsi = op.grid.resolution
    n_psi = op.n_psi
    for a in range(robot.n_actions):
        for j in rng.choice(n_psi, 4, replace=False):
            i, start, speed, rate = _samples(op, a, j, rng, 3000)
            end = arc_points(start, speed, rate, np.array([dt]))[0]
            cx = np.floor(end[:, 0] / rx).astype(int)
            cy = np.floor(end[:, 1] / ry).astype(int)
            turn = start[:, 2] + rate * dt  # unwrapped yaw
            cz = np.floor((turn - op.grid.origin[2]) / rpsi).astype(int) - j
            w = op.land[a, j, i]
            assert ((cx >= w[:, 0]) & (cx < w[:, 0] + w[:, 3])).all()
            assert ((cy >= w[:, 1]) & (cy < w[:, 1] + w[:, 4])).all()
            rel = np.mod(cz - w[:, 2], n_psi)
            assert ((rel < w[:, 5]) | (w[:, 5] >= n_psi)).all()


def test_swept_windows_hold_dense_samples_of_the_path():
    op = UnicycleBoundOperator.build(ROBOT, GRID, BoundSettings(2, 64, 0, 1))
    rng = np.random.default_rng(2)
    rx, ry, _ = op.grid.resolution
    K = op.pieces
    for a in (3, 7, 12, 14):
        for j in (0, 3, 6):
            (ax, wx) = op.footprints(a, j)
            i, start, speed, rate = _samples(op, a, j, rng, 2000)
            k = rng.integers(0, K, len(i))
            t = (k + rng.uniform(0, 1, len(i))) / K * ROBOT.dt
            pts = np.stack([arc_points(start[n:n + 1], speed[n:n + 1], rate[n:n + 1],
                                       t[n:n + 1])[0, 0] for n in range(len(i))])
            cell = np.floor(pts[:, :2] / [rx, ry]).astype(int)
            lo = ax[i, k]
            hi = lo + wx[i, k]
            assert ((cell >= lo) & (cell < hi)).all()


def _small_cfg(**changes):
    """A 6 m x 6 m room with one wall and a corner dock, 0.5 m cells, 16 yaw bins, dt 2 s."""
    base = {"system.dt": 2.0, "grid.size": [6.0, 6.0], "safe_set.boxes": [0.0, 0.0, 6.0, 6.0],
            "obstacles.boxes": [3.0, 0.0, 3.5, 3.0], "target.boxes": [0.0, 4.0, 2.0, 6.0],
            "bounds.mode": "both", "bounds.subboxes": 2, "bounds.yaw_subboxes": 2,
            "bounds.intervals": 64, "robot.radius": 0.25}
    base.update(changes)
    return unicycle_config(0.5, 16, 4, **base)


@pytest.fixture(scope="module")
def small():
    cfg = _small_cfg()
    model = build_model(cfg)
    table = solve(model, "reach_avoid_max", horizon=4)
    # screened (1 candidate and the previous choice): the certificate must hold all the same
    raw = solve_bounds(model.continuous_instance("reach_avoid_max", 4), "swept",
                       BoundSettings(2, 64, 1, 2), "both")
    return cfg, model, table, raw


def _rollouts(table, cfg, policy, cells, starts_per_cell, rollouts, h, seed, corners=False):
    """Empirical success from points of each (x, y, yaw) cell under ``policy``."""
    grid = table.grid
    rng = np.random.default_rng(seed)
    if len(cells) > 60:  # a random subset keeps the test short
        cells = np.sort(rng.choice(cells, 60, replace=False))
    k, j, i = np.unravel_index(cells, grid.shape)
    lo = np.asarray(grid.origin) + np.stack([i, j, k], axis=1) * np.asarray(grid.resolution)
    res = np.asarray(grid.resolution)
    if corners:  # the cell's corners 1e-9 inside, edge midpoints, a lattice, yaw at the edges
        e = 1e-9 / res
        f = np.array([[x, y, z] for x in (e[0], 0.5, 1 - e[0]) for y in (e[1], 0.5, 1 - e[1])
                      for z in (e[2], 0.5, 1 - e[2])])
    else:
        f = rng.uniform(0, 1, (starts_per_cell, 3))
    starts = lo[:, None] + f[None] * res
    view = SimpleNamespace(actions=table.actions, horizon=table.horizon, policy=policy,
                           grid=grid)
    ok = simulate_pairs(view, cfg, np.repeat(starts.reshape(-1, 3), rollouts, axis=0),
                        np.full(starts.size // 3 * rollouts, h), seed=seed + 1, spacing=0.02)
    return cells, ok.reshape(len(cells), -1, rollouts).mean(axis=2)  # (cells, starts)


@pytest.mark.slow
def test_lower_bound_holds_under_the_robust_policy_from_random_points_of_each_cell(small):
    cfg, model, table, raw = small
    low = raw.values_lower[0].reshape(-1)
    cells = np.flatnonzero((low > 0.02) & (low < 1))
    assert cells.size >= 10  # the bound is not vacuous on this grid
    rollouts = 200
    cells, emp = _rollouts(table, cfg, raw.policy, cells, 6, rollouts, 4, seed=3)
    se = np.sqrt(np.maximum(emp * (1 - emp), 0.25 / rollouts) / rollouts)
    assert (emp >= low[cells, None] - 3 * se).all(), (emp - low[cells, None]).min()


@pytest.mark.slow
def test_upper_bound_is_above_what_the_nominal_policy_achieves(small):
    cfg, model, table, raw = small
    up = raw.values_upper[0].reshape(-1)
    cells = np.flatnonzero((up < 0.98) & table.safe_mask.reshape(-1))
    assert cells.size >= 5
    rollouts = 200
    cells, emp = _rollouts(table, cfg, table.policy, cells, 4, rollouts, 4, seed=5)
    se = np.sqrt(np.maximum(emp * (1 - emp), 0.25 / rollouts) / rollouts)
    assert (emp <= up[cells, None] + 3 * se).all()


@pytest.mark.slow
def test_adversarial_starts_under_the_robust_policy_never_fall_below_the_lower_bound(small):
    cfg, model, table, raw = small
    low = raw.values_lower[0].reshape(-1)
    cells = np.flatnonzero((low > 0.02) & (low < 1))
    rollouts = 100
    cells, emp = _rollouts(table, cfg, raw.policy, cells, 0, rollouts, 4, seed=7, corners=True)
    se = np.sqrt(np.maximum(emp * (1 - emp), 0.25 / rollouts) / rollouts)
    assert (emp >= low[cells, None] - 3 * se).all(), (emp - low[cells, None]).min()


def test_served_bounds_sandwich_the_nominal_table(small):
    cfg, model, table, raw = small
    assert (table.values_lower <= table.values).all()
    assert (table.values <= table.values_upper).all()
    assert (raw.values_lower <= raw.values_upper + 1e-12).all()
    assert table.policy_robust.shape == table.policy.shape
    assert table.metadata["bounds"]["yaw_subboxes"] == 2


@pytest.mark.slow
@pytest.mark.parametrize("problem", PROBLEMS)
def test_every_problem_has_ordered_bounds_on_the_heading_grid(problem):
    model = build_model(_small_cfg(**{"bounds.yaw_subboxes": 1, "bounds.subboxes": 1}))
    raw = solve_bounds(model.continuous_instance(problem, 3), "swept",
                       BoundSettings(1, 32, 0, 1), "both")
    assert (raw.values_lower <= raw.values_upper + 1e-12).all()
    assert ((raw.values_lower >= 0) & (raw.values_upper <= 1)).all()
    assert raw.policy.shape == (3, *model.grid.shape)


def test_a_unicycle_bound_that_would_not_fit_is_refused_before_any_work():
    grid = heading_grid(Grid((0.0, 0.0), (0.25, 0.25), (200, 200)), 72)
    with pytest.raises(BoundError, match="needs about"):
        check_bounds(ROBOT, grid, 100, BoundSettings(4, 2880, 0, 2), "swept", "both",
                     memory=2 ** 30)
    with pytest.raises(BoundError, match="periodic yaw"):
        check_bounds(ROBOT, Grid((0.0, 0.0), (1.0, 1.0), (6, 6)), 3, BoundSettings(),
                     "swept", "lower", memory=2 ** 40)


def test_a_model_whose_bounds_would_not_fit_is_refused_before_its_kernel_is_built(monkeypatch):
    import reach_ros.model as model_module
    from reach_ros.config import ConfigError

    def no_kernel(*args, **kwargs):
        raise AssertionError("the kernel was built before the bounds were checked")

    monkeypatch.setattr(model_module, "build_kernel", no_kernel)
    cfg = unicycle_config(1.0, 128, 20, **{"bounds.mode": "lower", "bounds.subboxes": 16,
                                           "bounds.yaw_subboxes": 16})
    with pytest.raises(ConfigError, match="bounds.mode"):
        build_model(cfg)
