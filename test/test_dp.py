"""Dynamic programming: closed forms, the duality theorem, structure, policies."""

import numpy as np
import pytest
import scipy.sparse as sp

from reach_ros.core.grid import Grid
from reach_ros.core.kernels import SparseKernel, quadrature_kernel
from reach_ros.core.problems import PROBLEMS, Problem
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.solvers.instance import ProblemInstance
from reach_ros.core.systems import HeadingRobot


def line_kernel(n: int, moves: list[dict[int, float]]) -> SparseKernel:
    """A 1-D chain of ``n`` cells; each action maps offset -> probability (off the end: lost)."""
    grid = Grid((0.0,), (1.0,), (n,))
    mats = []
    for move in moves:
        rows, cols, vals = [], [], []
        for off, p in move.items():
            src = np.arange(n)
            dst = src + off
            ok = (dst >= 0) & (dst < n)
            rows.append(src[ok])
            cols.append(dst[ok])
            vals.append(np.full(ok.sum(), p))
        mats.append(sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                          np.concatenate(cols))), shape=(n, n)))
    return SparseKernel(grid, mats, "test", {})


def random_kernel(n_cells: int, n_actions: int, seed: int) -> SparseKernel:
    """A random row-stochastic system (no mass leaves)."""
    rng = np.random.default_rng(seed)
    grid = Grid((0.0,), (1.0,), (n_cells,))
    mats = []
    for _ in range(n_actions):
        dense = rng.random((n_cells, n_cells)) * (rng.random((n_cells, n_cells)) < 0.3)
        dense[np.arange(n_cells), rng.integers(0, n_cells, n_cells)] += 0.1
        mats.append(sp.csr_matrix(dense / dense.sum(axis=1, keepdims=True)))
    return SparseKernel(grid, mats, "random", {})


def test_deterministic_walk_reaches_exactly_the_cells_within_the_horizon():
    n, horizon = 30, 7
    kernel = line_kernel(n, [{-1: 1.0}, {+1: 1.0}])
    safe = np.ones(n, bool)
    target = np.zeros(n, bool)
    target[20] = True
    table = solve_dp(ProblemInstance.of("reach_avoid_max", kernel, safe, target, horizon))
    cells = np.arange(n)
    for h in range(horizon + 1):
        np.testing.assert_array_equal(table.values_at(h), (np.abs(cells - 20) <= h).astype(float))
    # at the edge of the reach set only the step towards the target keeps the value
    assert table.policy_at(horizon)[13] == 1 and table.policy_at(horizon)[27] == 0


@pytest.mark.slow
def test_gamblers_ruin_reach_avoid_probability_is_x_over_l():
    L = 10
    kernel = line_kernel(L + 1, [{-1: 0.5, +1: 0.5}])
    safe = np.ones(L + 1, bool)
    safe[0] = False
    target = np.zeros(L + 1, bool)
    target[L] = True
    table = solve_dp(ProblemInstance.of("reach_avoid_max", kernel, safe, target, 3000))
    np.testing.assert_allclose(table.values[0], np.arange(L + 1) / L, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1])
def test_duality_reach_equals_one_minus_invariance_of_the_complement(seed):
    kernel = random_kernel(40, 4, seed)
    rng = np.random.default_rng(seed + 10)
    s_set = rng.random(40) < 0.3
    none = np.zeros(40, bool)
    horizon = 12
    reach_max = solve_dp(ProblemInstance.of("reach_max", kernel, none, s_set, horizon)).values
    reach_min = solve_dp(ProblemInstance.of("reach_min", kernel, none, s_set, horizon)).values
    inv_min = solve_dp(ProblemInstance.of("invariance_min", kernel, ~s_set, none, horizon)).values
    inv_max = solve_dp(ProblemInstance.of("invariance_max", kernel, ~s_set, none, horizon)).values
    np.testing.assert_allclose(reach_max, 1 - inv_min, atol=1e-12, rtol=0)
    np.testing.assert_allclose(reach_min, 1 - inv_max, atol=1e-12, rtol=0)
    assert np.abs(reach_max - reach_min).max() > 1e-3  # the policies matter here


@pytest.fixture(scope="module")
def room():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (24, 20))
    kernel = quadrature_kernel(HeadingRobot(), grid)
    centres = grid.centres()
    safe = ~((centres[:, 0] >= 8) & (centres[:, 0] < 9) & (centres[:, 1] < 14))
    target = (centres[:, 0] < 4) & (centres[:, 1] >= 16)
    return kernel, safe.reshape(grid.shape), target.reshape(grid.shape)


@pytest.fixture(scope="module")
def room_tables(room):
    kernel, safe, target = room
    return {p: solve_dp(ProblemInstance.of(p, kernel, safe, target, 15)) for p in PROBLEMS}


def test_values_lie_in_unit_interval_and_max_dominates_min(room_tables):
    for name, table in room_tables.items():
        assert table.values.min() >= 0 and table.values.max() <= 1, name
    for kind in ("invariance", "reach", "reach_avoid"):
        hi, lo = room_tables[f"{kind}_max"].values, room_tables[f"{kind}_min"].values
        assert np.all(hi >= lo - 1e-15)
        assert (hi - lo).max() > 0.05


def test_reach_avoid_grows_and_invariance_shrinks_with_the_horizon(room_tables):
    ra = room_tables["reach_avoid_max"].values  # values[k]: horizon N - k
    inv = room_tables["invariance_max"].values
    assert np.all(np.diff(ra, axis=0) <= 1e-15)  # V_k >= V_{k+1}
    assert np.all(np.diff(inv, axis=0) >= -1e-15)  # V_k <= V_{k+1}


def test_policy_attains_the_dp_value(room, room_tables):
    kernel, safe, target = room
    for name, table in room_tables.items():
        _, _, cont = Problem(name).sets(safe, target)
        for k in range(table.horizon):
            q = kernel.expectation(table.values[k + 1])
            pol = table.policy[k]
            chosen = pol >= 0
            assert np.all(chosen <= cont), name
            got = np.take_along_axis(q, np.maximum(pol, 0)[None], axis=0)[0]
            np.testing.assert_allclose(got[chosen], table.values[k][chosen], atol=1e-12)
            # where no action is chosen inside the continue set, every action is optimal
            idle = cont & ~chosen
            assert np.all(q.max(axis=0)[idle] - q.min(axis=0)[idle] <= 1e-12), name


def test_ties_are_broken_towards_progress_not_by_index():
    # far from the target nothing is reachable within h steps, so every action ties at value
    # 0; one step further out the right-moving action (index 2) is the only one that helps
    kernel = line_kernel(20, [{-1: 1.0}, {0: 1.0}, {+1: 1.0}])
    safe = np.ones(20, bool)
    target = np.zeros(20, bool)
    target[19] = True
    table = solve_dp(ProblemInstance.of("reach_avoid_max", kernel, safe, target, 5))
    for h in range(1, 6):
        assert table.values_at(h)[19 - h - 1] == 0.0
        assert table.policy_at(h)[19 - h - 1] == 2  # tie at V = 0, broken by V one step out
        assert table.policy_at(h)[5] == -1  # nothing matters this far away
        # next to the target, waiting (index 1) also attains V = 1 but stepping in is sooner
        assert np.all(table.policy_at(h)[19 - h : 19] == 2)


def test_solve_dp_rejects_a_negative_horizon(room):
    kernel, safe, target = room
    with pytest.raises(ValueError, match="horizon"):
        solve_dp(ProblemInstance.of("reach_max", kernel, safe, target, -1))
    with pytest.raises(ValueError, match="unknown problem"):
        solve_dp(ProblemInstance.of("reach_maximum", kernel, safe, target, 3))
