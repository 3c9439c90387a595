"""The Gaussian-RBF LP approximation of Schmid & Lygeros (section 4.2) with sampled constraints.

* On the paper room over 20 steps the two-norm distance to the Grid100 DP values (at the
  100 x 100 cell centres) falls as the lattice grows from 5 x 5 to 20 x 20 centres.
* The Q-form policy is better than a random policy in simulation, and close to the DP's where
  the DP value is high (on a horizon where the approximation is not saturated; see the module
  docstring of reach_ros.core.solvers.rbf for why 20-step RBF values are biased towards 1).
* On a 1-D system whose value functions the basis resolves, all six problems match the DP and
  the policies attain the DP value.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from reach_ros.config import load_params_file
from reach_ros.core.grid import Grid
from reach_ros.core.kernels import build_kernel
from reach_ros.core.problems import PROBLEMS, Problem
from reach_ros.core.regions import Box
from reach_ros.core.simulate import rollout
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.solvers.instance import ContinuousInstance, ProblemInstance
from reach_ros.core.solvers.lp import LPError
from reach_ros.core.solvers.rbf import (
    GaussianRBF,
    fit_rbf,
    problem_regions,
    sample_inputs,
    solve_rbf,
)
from reach_ros.core.systems import LinearGaussian
from reach_ros.core.tables import ValueTable
from reach_ros.frames import interface_actions
from reach_ros.model import build_model, solve

REPO = Path(__file__).resolve().parents[1]
PAPER_ROOM = REPO / "config" / "paper_room.yaml"
N_PAPER = 20


@pytest.fixture(scope="module")
def paper_cfg():
    return load_params_file(PAPER_ROOM).with_paper_semantics()


@pytest.fixture(scope="module")
def room100(paper_cfg):
    """The paper room on 0.5 m cells: Grid100, the paper's reference."""
    return build_model(paper_cfg.replace(**{"grid.resolution": 0.5}))


@pytest.fixture(scope="module")
def room25(paper_cfg):
    return build_model(paper_cfg.replace(**{"grid.resolution": 2.0}))


@pytest.fixture(scope="module")
def dp100(room100):
    m = room100
    return solve_dp(m.instance("reach_avoid_max", N_PAPER), actions=interface_actions(m.system)[0])


def distances(approx, grid: Grid, reference: ValueTable, n: int) -> np.ndarray:
    """Two-norm distance per stage k = 0..n-1 at the cell centres of ``grid``."""
    centres = grid.centres()
    return np.array([
        np.linalg.norm(approx.value(centres, k) - reference.values[k].reshape(-1))
        for k in range(n)
    ])


@pytest.mark.slow
def test_distance_to_grid100_decreases_with_centres(room100, dp100):
    """The paper's figure: value form, the paper's sampling sizes, eps = (centres / 50 m)."""
    m = room100
    dist = {}
    for c in (5, 10, 15, 20):
        approx = fit_rbf("reach_avoid_max", m.system, m.safe_region, m.target_region,
                         m.grid.origin, m.grid.upper, N_PAPER, centres=(c, c),
                         epsilon=c / 50.0, states=800, inputs=30, noise_samples=15, seed=0,
                         form="value")
        assert approx.horizon == N_PAPER
        dist[c] = distances(approx, m.grid, dp100, N_PAPER)
    means = [dist[c].mean() for c in (5, 10, 15, 20)]
    assert means == sorted(means, reverse=True) and len(set(means)) == 4, means
    assert np.all(dist[20] < dist[5])
    assert dist[20][0] < dist[10][0] < dist[5][0]
    # measured: 38.5, 24.9, 19.7, 15.9 (mean over the 20 stages; 100 for V = 1 everywhere)
    assert means[-1] < 0.6 * means[0]


#: the Q-form tables' horizon: half the paper's 20 steps (the Q form solves one LP per action
#: and stage, 18 per step); the findings below hold at 10 as at 20 (measured at 10: distance
#: 36.5 -> 20.2 from 5 x 5 to 10 x 10 centres; success RBF 0.11, random 0.03, DP 0.28)
N_Q = 10


@pytest.fixture(scope="module")
def dp_q(room100):
    m = room100
    return solve_dp(m.instance("reach_avoid_max", N_Q), actions=interface_actions(m.system)[0])


@pytest.fixture(scope="module")
def q_tables(room100):
    """Q-form tables of the paper room, :data:`N_Q` steps, paper sampling sizes, 5 x 5 and
    10 x 10 centres."""
    m = room100
    return {
        c: solve_rbf(
            m.continuous_instance("reach_avoid_max", N_Q),
            actions=interface_actions(m.system)[0],
            centres=(c, c),
            epsilon=c / 50.0,
            form="q",
        )
        for c in (5, 10)
    }


def random_policy_table(table: ValueTable, seed: int) -> ValueTable:
    rng = np.random.default_rng(seed)
    _, _, cont = Problem(table.problem).sets(table.safe_mask, table.target_mask)
    pol = rng.integers(0, len(table.actions), table.policy.shape)
    pol = np.where(cont[None], pol, -1).astype(np.int16)
    return ValueTable(table.values, pol, table.actions, table.safe_mask, table.target_mask,
                      dict(table.metadata))


@pytest.mark.slow
def test_q_form_distance_decreases(q_tables, dp_q):
    d5 = np.linalg.norm((q_tables[5].values - dp_q.values).reshape(N_Q + 1, -1), axis=1)
    d10 = np.linalg.norm((q_tables[10].values - dp_q.values).reshape(N_Q + 1, -1), axis=1)
    assert d10[:N_Q].mean() < d5[:N_Q].mean()
    assert np.all(d10[:N_Q] <= d5[:N_Q] + 1e-9)


@pytest.mark.slow
def test_q_form_policy_beats_random_policy(room100, q_tables, dp_q):
    m = room100
    table = q_tables[10]
    _, _, cont = Problem("reach_avoid_max").sets(m.safe_mask, m.target_mask)
    rng = np.random.default_rng(7)
    starts = m.grid.centres()[rng.choice(np.flatnonzero(cont.ravel()), 40, replace=False)]
    kw = dict(n_rollouts=300, seed=3, safe_region=m.safe_region, target_region=m.target_region)
    rbf = rollout(table, m.system, starts, **kw).success_rate
    rnd = rollout(random_policy_table(dp_q, 1), m.system, starts, **kw).success_rate
    dp = rollout(dp_q, m.system, starts, **kw).success_rate
    # measured at N_Q = 10: RBF 0.11, random 0.03, DP 0.28 (mean over the starts)
    assert rbf.mean() >= rnd.mean() + 0.03
    assert dp.mean() > rbf.mean()


@pytest.mark.slow
def test_q_form_policy_close_to_dp_where_value_is_high(room100):
    """Five steps: near the target the fit is not yet saturated and the policy is useful."""
    m = room100
    n = 5
    dp = solve_dp(m.instance("reach_avoid_max", n), actions=interface_actions(m.system)[0])
    table = solve_rbf(
        m.continuous_instance("reach_avoid_max", n), centres=(10, 10), epsilon=0.2, form="q"
    )
    _, _, cont = Problem("reach_avoid_max").sets(m.safe_mask, m.target_mask)
    high = np.flatnonzero((cont & (dp.values[0] >= 0.9)).ravel())
    rng = np.random.default_rng(7)
    starts = m.grid.centres()[rng.choice(high, 40, replace=False)]
    kw = dict(n_rollouts=300, seed=3, safe_region=m.safe_region, target_region=m.target_region)
    rbf = rollout(table, m.system, starts, **kw).success_rate.mean()
    best = rollout(dp, m.system, starts, **kw).success_rate.mean()
    rnd = rollout(random_policy_table(dp, 2), m.system, starts, **kw).success_rate.mean()
    # measured: RBF 0.84, DP 0.98, random 0.26
    assert rbf >= best - 0.2
    assert rbf >= rnd + 0.4


# -- a 1-D system the basis resolves -------------------------------------------------------


@pytest.fixture(scope="module")
def line_case():
    grid = Grid((0.0,), (0.05,), (200,))
    system = LinearGaussian(np.eye(1), np.eye(1), np.array([[-0.6], [0.0], [0.6]]),
                            np.array([[0.4**2]]))
    kernel = build_kernel(system, grid, "monte_carlo", samples=4000, seed=1)
    return grid, system, kernel, Box((1.0,), (9.0,)), Box((6.5,), (7.5,))


@pytest.mark.slow
@pytest.mark.parametrize("problem", PROBLEMS)
def test_one_dimensional_six_problems_match_dp(line_case, problem):
    grid, system, kernel, safe, target = line_case
    n = 6
    dp = solve_dp(ProblemInstance.of(problem, kernel, safe.mask(grid), target.mask(grid), n))
    other = problem[:-3] + ("min" if problem.endswith("max") else "max")
    dp_other = solve_dp(ProblemInstance.of(other, kernel, safe.mask(grid), target.mask(grid), n))
    for form in ("value", "q"):
        for common, tol in ((True, 0.08), (False, 0.15)):
            table = solve_rbf(
                ContinuousInstance.of(problem, system, safe, target, grid, n),
                centres=30,
                epsilon=3.0,
                states=300,
                noise_samples=50,
                form=form,
                common_noise=common,
            )
            rms = np.sqrt(((table.values - dp.values) ** 2).reshape(n + 1, -1).mean(axis=1))
            assert rms.max() <= tol, (form, common, rms)
            # the tolerance separates this problem from its opposite sense
            gap = np.sqrt(((dp.values - dp_other.values) ** 2).reshape(n + 1, -1).mean(axis=1))
            assert gap.max() > 2 * tol
            # the policy attains the DP value (within the approximation's error)
            for k in range(n):
                q = kernel.expectation(dp.values[k + 1])
                idx = np.flatnonzero(table.policy[k] >= 0)
                assert len(idx) > 20
                attained = q[table.policy[k][idx], idx]
                assert np.abs(attained - dp.values[k][idx]).mean() <= 0.01


# -- structure, settings, evaluation -------------------------------------------------------


@pytest.mark.parametrize("form", ["value", "q"])
@pytest.mark.parametrize("problem", ["reach_avoid_max", "invariance_min", "reach_max"])
def test_table_structure_and_metadata(room25, form, problem, tmp_path):
    m = room25
    n = 3
    calls: list[tuple[int, int]] = []
    table = solve_rbf(
        m.continuous_instance(problem, n),
        metadata={"frame_id": "map"},
        centres=(5, 6),
        epsilon=(0.1, 0.12),
        states=200,
        inputs=5,
        noise_samples=5,
        seed=4,
        form=form,
        progress=lambda d, t, log=calls: log.append((d, t)),
    )
    assert calls == [(1, n), (2, n), (3, n)]
    assert table.values.shape == (n + 1, *m.grid.shape) and table.horizon == n
    final, ones, cont = Problem(problem).sets(m.safe_mask, m.target_mask)
    assert np.array_equal(table.values[n], final.astype(float))
    for k in range(n):
        assert np.all(table.values[k][ones] == 1.0)
        assert np.all(table.values[k][~ones & ~cont] == 0.0)
        assert np.all(table.policy[k][~cont] == -1)
        assert np.any(table.policy[k][cont] >= 0)
    assert np.all((table.values >= 0) & (table.values <= 1))
    assert np.allclose(table.actions, m.system.actions)  # core speaks the system's own units
    meta = table.metadata
    assert meta["method"] == "rbf" and meta["problem"] == problem and meta["frame_id"] == "map"
    assert meta["rbf"]["centres"] == [5, 6] and meta["rbf"]["form"] == form
    assert meta["rbf"]["inputs_per_state"] == 5
    solver = meta["solver"]
    assert solver["status"] == "Optimal"
    assert solver["lps"] == n * (m.system.n_actions if form == "q" else 1)
    assert solver["stages"]["k"] == list(range(n))
    json.dumps(meta)
    back = ValueTable.load(table.save(tmp_path / "rbf.npz"))
    assert np.array_equal(back.values, table.values)
    assert np.array_equal(back.policy, table.policy)


def test_evaluation_on_any_grid(room25):
    m = room25
    approx = fit_rbf("reach_avoid_max", m.system, m.safe_region, m.target_region,
                     m.grid.origin, m.grid.upper, 4, centres=(6, 6), epsilon=0.12,
                     states=300, noise_samples=8, form="q")
    for grid in (Grid((0.0, 0.0), (1.0, 1.0), (50, 50)), Grid((0.0, 0.0), (2.5, 5.0), (20, 10))):
        safe, target = m.safe_region.mask(grid), m.target_region.mask(grid)
        table = approx.table(grid, safe, target, interface_actions(m.system)[0], {
            "grid": grid.to_dict(), "problem": "reach_avoid_max"})
        for k in range(4):
            expected = approx.value(grid.centres(), k).reshape(grid.shape)
            assert np.allclose(table.values[k], expected, atol=1e-12)
    # points off the state box are outside A and never reach T
    assert np.all(approx.value(np.array([[-1.0, 10.0], [60.0, 49.0]]), 0) == 0.0)


@pytest.mark.slow
def test_q_policy_is_read_off_q(room25):
    m = room25
    n = 3
    table = solve_rbf(
        m.continuous_instance("reach_avoid_max", n),
        centres=(6, 6),
        epsilon=0.12,
        states=300,
        noise_samples=8,
        form="q",
    )
    approx = fit_rbf("reach_avoid_max", m.system, m.safe_region, m.target_region,
                     m.grid.origin, m.grid.upper, n, centres=(6, 6), epsilon=0.12,
                     states=300, noise_samples=8, form="q")
    _, _, cont = Problem("reach_avoid_max").sets(m.safe_mask, m.target_mask)
    cells = np.flatnonzero(cont.ravel())
    for k in range(n):
        q = approx.raw(m.grid.centres()[cells], k)
        srt = np.sort(q, axis=1)
        clear = srt[:, -1] - srt[:, -2] > 1e-9
        pol = table.policy[k].reshape(-1)[cells]
        assert np.array_equal(pol[clear], q.argmax(axis=1)[clear])


def test_lattice_lookahead_matches_pointwise_lookahead(room25):
    """The separable fast path for translation-invariant dynamics = the generic look-ahead."""
    m = room25
    approx = fit_rbf("reach_avoid_max", m.system, m.safe_region, m.target_region,
                     m.grid.origin, m.grid.upper, 3, centres=(6, 6), epsilon=0.12,
                     states=300, noise_samples=6, form="value")
    _, _, cont = Problem("reach_avoid_max").sets(m.safe_mask, m.target_mask)
    cells = np.flatnonzero(cont.ravel())
    fast = approx._lattice_lookahead(m.grid, cells, np.random.default_rng(9))
    slow = approx.lookahead(m.grid.centres()[cells], np.random.default_rng(9))
    for k in (-1, 0, 1, 2):
        assert np.allclose(fast(k), slow(k), atol=1e-9)


def test_input_sampling():
    rng = np.random.default_rng(0)
    chosen = sample_inputs(rng, 500, 18, 5)
    assert chosen.shape == (500, 5)
    assert all(len(set(row)) == 5 for row in chosen.tolist())
    counts = np.bincount(chosen.ravel(), minlength=18)
    assert counts.min() > 80  # every action is drawn, roughly 139 times each
    full = sample_inputs(rng, 4, 18, 30)
    assert np.array_equal(full, np.tile(np.arange(18), (4, 1)))


def test_basis_features_and_evaluation():
    basis = GaussianRBF((0.0, -1.0), (4.0, 1.0), (4, 3), (0.7, 1.3))
    assert basis.n_features == 12
    centres = basis.centres()
    assert np.allclose(centres[:3, 0], 0.5) and np.allclose(centres[:3, 1], [-2 / 3, 0, 2 / 3])
    x = np.random.default_rng(1).uniform(-1, 5, (50, 2))
    f = basis.features(x)
    d2 = (0.7 * (x[:, None, 0] - centres[None, :, 0])) ** 2 + (
        1.3 * (x[:, None, 1] - centres[None, :, 1])) ** 2
    assert np.allclose(f, np.exp(-d2))
    coeffs = np.random.default_rng(2).normal(size=(12, 3))
    assert np.allclose(basis.evaluate(x, coeffs), f @ coeffs)
    big = GaussianRBF((0.0, 0.0), (1.0, 1.0), (9, 9), 3.0)
    c2 = np.random.default_rng(3).normal(size=(81, 2))
    assert np.allclose(big.evaluate(x, c2), big.features(x) @ c2)
    # one function: the axis-by-axis contraction path
    assert np.allclose(big.evaluate(x, c2[:, 1]), big.features(x) @ c2[:, 1:])
    shifts = np.array([[0.1, -0.2], [0.0, 0.3]])
    axes = [np.linspace(0, 1, 4), np.linspace(0, 1, 3)]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    moved = big.evaluate_shifted_lattice(axes, shifts, c2)
    for j, d in enumerate(shifts):
        assert np.allclose(moved[j].reshape(-1, 2), big.evaluate(mesh + d, c2))


def test_seed_determinism(room25):
    m = room25
    kw = dict(centres=(5, 5), epsilon=0.1, states=150, noise_samples=4, form="value")
    inst = m.continuous_instance("invariance_max", 3)
    a = solve_rbf(inst, seed=1, **kw)
    b = solve_rbf(inst, seed=1, **kw)
    c = solve_rbf(inst, seed=2, **kw)
    assert np.array_equal(a.values, b.values) and np.array_equal(a.policy, b.policy)
    assert not np.array_equal(a.values, c.values)


def test_problem_regions(room25):
    m = room25
    box = Box(m.grid.origin, m.grid.upper)
    pts = m.grid.centres()
    for name in PROBLEMS:
        prob = Problem(name)
        final, ones, cont = problem_regions(prob, m.safe_region, m.target_region, box)
        f, o, c = prob.sets(m.safe_mask, m.target_mask)
        assert np.array_equal(final.contains(pts), f.ravel())
        assert np.array_equal(ones.contains(pts), o.ravel())
        assert np.array_equal(cont.contains(pts), c.ravel())


def test_model_solve_by_rbf(paper_cfg):
    cfg = paper_cfg.replace(**{
        "grid.resolution": 2.0, "horizon": 3, "default_horizon": 3, "rbf.centres": [5, 5],
        "rbf.epsilon": 0.1, "rbf.states": 150, "rbf.noise_samples": 4, "rbf.form": "value",
    })
    model = build_model(cfg)
    table = solve(model, "reach_avoid_max", method="rbf")
    assert table.metadata["method"] == "rbf"
    assert table.metadata["rbf"]["states"] == 150 and table.metadata["rbf"]["form"] == "value"
    assert table.metadata["system"]["type"] == "heading_robot"


def test_bad_settings_raise(room25):
    m = room25
    inst = m.continuous_instance("reach_avoid_max", 2)
    with pytest.raises(ValueError, match="form"):
        solve_rbf(inst, form="policy")
    with pytest.raises(ValueError, match="epsilon"):
        solve_rbf(inst, epsilon=0.0)
    with pytest.raises(ValueError, match="centres"):
        solve_rbf(inst, centres=(0, 5))
    with pytest.raises(ValueError, match="states"):
        solve_rbf(inst, states=0)
    with pytest.raises(ValueError, match="horizon"):
        m.continuous_instance("reach_avoid_max", -1)
    # reach with the target covering the whole box: the continue set is empty
    with pytest.raises(ValueError, match="continue set"):
        solve_rbf(
            ContinuousInstance.of(
                "reach_max", m.system, m.safe_region, Box((-1.0, -1.0), (60.0, 60.0)), m.grid, 2
            ),
            centres=(3, 3),
            states=20,
        )


def test_non_optimal_rbf_lp_is_an_lp_error(room25):
    m = room25
    with pytest.raises(LPError, match="model status 'Time limit reached'"):
        solve_rbf(
            m.continuous_instance("reach_avoid_max", 3),
            centres=(8, 8),
            epsilon=0.16,
            states=300,
            noise_samples=4,
            time_limit=0.0,
        )
