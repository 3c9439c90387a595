"""The LP formulation of Schmid & Lygeros against dynamic programming (the paper's theorem).

On a grid with a weight c > 0 on every free cell, the optimum of the stage-wise and of the
joint LP is the DP value function, for all six problems; the policy read from the LP's tight
constraints attains the DP value; and every failure (non-optimal status, malformed input, a
joint LP too big) is an :class:`LPError`, and malformed input a ``ValueError``, with a message
that says what happened.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from reach_ros.config import load_params_file
from reach_ros.core.grid import Grid
from reach_ros.core.kernels import SparseKernel, build_kernel
from reach_ros.core.problems import PROBLEMS, Problem
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.solvers.highs import highs_solve
from reach_ros.core.solvers.instance import ProblemInstance
from reach_ros.core.solvers.lp import LPError, estimate_joint_size, solve_lp
from reach_ros.core.systems import double_integrator
from reach_ros.core.tables import ValueTable
from reach_ros.frames import interface_actions
from reach_ros.model import build_model, solve

REPO = Path(__file__).resolve().parents[1]
PAPER_ROOM = REPO / "config" / "paper_room.yaml"
TOL = 1e-7


@pytest.fixture(scope="module")
def paper_cfg():
    return load_params_file(PAPER_ROOM)


@pytest.fixture(scope="module")
def small_room(paper_cfg):
    """The paper room on 5 m cells (10 x 10): small enough for the joint LP of every problem."""
    return build_model(paper_cfg.replace(**{"grid.resolution": 5.0}))


@pytest.fixture(scope="module")
def medium_room(paper_cfg):
    """The paper room on 2 m cells (25 x 25), the Grid25 of the paper."""
    return build_model(paper_cfg.replace(**{"grid.resolution": 2.0}))


@pytest.fixture(scope="module")
def integrator_case():
    """A non-translation-invariant system with a Monte Carlo (sparse) kernel and a box target."""
    grid = Grid((-2.0, -2.0), (0.4, 0.4), (10, 10))
    system = double_integrator(dt=0.5, noise_std=0.3)
    kernel = build_kernel(system, grid, "monte_carlo", samples=200, seed=3)
    c = grid.centres()
    safe = (np.abs(c[:, 0]) < 1.7) & (np.abs(c[:, 1]) < 1.7)
    target = (np.abs(c[:, 0]) < 0.5) & (np.abs(c[:, 1]) < 0.5)
    return kernel, safe.reshape(grid.shape), target.reshape(grid.shape)


def random_kernel(grid: Grid, n_actions: int, seed: int, leak: float = 0.0) -> SparseKernel:
    """A random sparse stochastic kernel; rows sum to ``1 - leak``."""
    rng = np.random.default_rng(seed)
    n = grid.n_cells
    mats = []
    for _ in range(n_actions):
        m = sp.random(n, n, density=0.15, random_state=rng, format="csr")
        m = m + sp.identity(n, format="csr") * 0.05
        sums = np.asarray(m.sum(axis=1)).reshape(-1)
        mats.append(sp.csr_matrix(sp.diags((1 - leak) / sums) @ m))
    return SparseKernel(grid, mats, "random", {"seed": seed})


def assert_policy_attains_dp(lp_table: ValueTable, dp_table: ValueTable, kernel, problem):
    """The LP's action attains the DP value at every decision cell, at every stage."""
    prob = Problem(problem)
    _, _, cont = prob.sets(dp_table.safe_mask, dp_table.target_mask)
    for k in range(dp_table.horizon):
        q = kernel.expectation(dp_table.values[k + 1])
        v = dp_table.values[k]
        pol = lp_table.policy[k]
        chosen = pol >= 0
        assert np.all(~chosen | cont), "a policy outside the continue set"
        i = np.nonzero(chosen)
        q_chosen = q[(pol[i], *i)]
        assert np.max(np.abs(q_chosen - v[i]), initial=0.0) <= TOL
        # where the LP says "no action matters", every action attains the DP value
        idle = cont & ~chosen
        spread = np.where(idle, q.max(axis=0) - q.min(axis=0), 0.0)
        assert spread.max() <= TOL


@pytest.mark.parametrize("problem", PROBLEMS)
def test_joint_lp_equals_dp_small_room(small_room, problem):
    m = small_room
    n = 8
    dp = solve_dp(m.instance(problem, n))
    lp = solve_lp(m.instance(problem, n), joint=True)
    assert np.max(np.abs(lp.values - dp.values)) <= TOL
    assert_policy_attains_dp(lp, dp, m.kernel, problem)
    assert lp.metadata["method"] == "lp-joint"
    solver = lp.metadata["solver"]
    assert solver["status"] == "Optimal" and solver["lps"] == 1
    # the size estimate made before building is the size that was built
    est = estimate_joint_size(m.instance(problem, n))
    assert solver["nonzeros"] == solver["built_nonzeros"] == est["nonzeros"]
    assert solver["rows"] == est["rows"] and solver["cols"] == est["cols"]


@pytest.mark.slow
@pytest.mark.parametrize("problem", PROBLEMS)
def test_stagewise_lp_equals_dp_medium_room(medium_room, problem):
    m = medium_room
    n = 10
    dp = solve_dp(m.instance(problem, n))
    lp = solve_lp(m.instance(problem, n))
    assert np.max(np.abs(lp.values - dp.values)) <= TOL
    assert_policy_attains_dp(lp, dp, m.kernel, problem)
    assert lp.metadata["method"] == "lp"
    stages = lp.metadata["solver"]["stages"]
    assert stages["k"] == list(range(n)) and lp.metadata["solver"]["lps"] == n
    # policies agree with the DP's wherever the DP's choice is not a numerical tie
    q = [m.kernel.expectation(dp.values[k + 1]) for k in range(n)]
    for k in range(n):
        srt = np.sort(q[k], axis=0)
        gap = (srt[-1] - srt[-2]) if Problem(problem).maximise else (srt[1] - srt[0])
        clear = (dp.policy[k] >= 0) & (gap > 1e-6)
        assert np.array_equal(lp.policy[k][clear], dp.policy[k][clear])


@pytest.mark.parametrize("joint", [False, True])
@pytest.mark.parametrize("problem", ["reach_avoid_max", "invariance_min", "reach_max"])
def test_lp_equals_dp_sparse_kernel(integrator_case, problem, joint):
    kernel, safe, target = integrator_case
    n = 6
    dp = solve_dp(ProblemInstance.of(problem, kernel, safe, target, n))
    lp = solve_lp(ProblemInstance.of(problem, kernel, safe, target, n), joint=joint)
    assert np.max(np.abs(lp.values - dp.values)) <= TOL
    assert_policy_attains_dp(lp, dp, kernel, problem)


@pytest.mark.parametrize("problem", PROBLEMS)
def test_lp_equals_dp_random_kernels_with_leak(problem):
    grid = Grid((0.0, 0.0), (1.0, 1.0), (6, 5))
    kernel = random_kernel(grid, 4, seed=11, leak=0.1)
    rng = np.random.default_rng(5)
    safe = rng.random(grid.shape) < 0.8
    target = rng.random(grid.shape) < 0.2
    n = 7
    dp = solve_dp(ProblemInstance.of(problem, kernel, safe, target, n))
    for joint in (False, True):
        lp = solve_lp(ProblemInstance.of(problem, kernel, safe, target, n), joint=joint)
        assert np.max(np.abs(lp.values - dp.values)) <= TOL
        assert_policy_attains_dp(lp, dp, kernel, problem)


def test_any_positive_weights_give_the_same_values(small_room):
    """The theorem holds for every c > 0: uniform, cell area and a random positive array."""
    m = small_room
    dp = solve_dp(m.instance("reach_avoid_max", 6))
    rng = np.random.default_rng(0)
    weights = ["uniform", "cell_area", rng.uniform(0.01, 5.0, m.grid.shape)]
    objectives = []
    for w in weights:
        for joint in (False, True):
            lp = solve_lp(m.instance("reach_avoid_max", 6), joint=joint, weights=w)
            assert np.max(np.abs(lp.values - dp.values)) <= TOL
            objectives.append(lp.metadata["solver"]["objective"])
    # the objective is the c-weighted sum of the optimal values, so it depends on c
    assert abs(objectives[0] - objectives[2]) > 1.0
    _, _, cont = Problem("reach_avoid_max").sets(m.safe_mask, m.target_mask)
    expected_joint = float((dp.values[:6] * cont).sum())
    assert objectives[1] == pytest.approx(expected_joint, abs=1e-6)


def test_reach_duality_theorem_with_lp():
    """reach_max(T) = 1 - invariance_min(not T), reach_min(T) = 1 - invariance_max(not T).

    The identity needs a kernel that loses no mass (leaving the grid would count as leaving
    the complement of T, but not as reaching T), so the kernel here is row-stochastic.
    """
    grid = Grid((0.0, 0.0), (1.0, 1.0), (5, 6))
    kernel = random_kernel(grid, 3, seed=2)
    target = np.zeros(grid.shape, bool)
    target[0, :2] = True
    target[3, 4] = True
    n = 9
    everything = np.ones(grid.shape, bool)
    for reach, inv in (("reach_max", "invariance_min"), ("reach_min", "invariance_max")):
        r = solve_lp(ProblemInstance.of(reach, kernel, everything, target, n), joint=True)
        i = solve_lp(
            ProblemInstance.of(inv, kernel, ~target, np.zeros(grid.shape, bool), n), joint=True
        )
        assert np.max(np.abs(r.values - (1.0 - i.values))) <= TOL


def test_metadata_and_round_trip(medium_room, tmp_path):
    m = medium_room
    table = solve_lp(
        m.instance("reach_avoid_max", 4),
        actions=interface_actions(m.system)[0],
        metadata={"frame_id": "map"},
    )
    meta = table.metadata
    assert meta["method"] == "lp" and meta["problem"] == "reach_avoid_max"
    assert meta["frame_id"] == "map" and meta["kernel"]["method"] == m.kernel.method
    solver = meta["solver"]
    for key in ("status", "objective", "iterations", "seconds", "lps", "stages"):
        assert key in solver
    json.dumps(meta)  # JSON-serialisable, as tables store it
    path = table.save(tmp_path / "lp.npz")
    back = ValueTable.load(path)
    assert np.array_equal(back.values, table.values)
    assert back.metadata["solver"]["stages"]["k"] == [0, 1, 2, 3]


@pytest.mark.parametrize("method", ["lp", "lp-joint"])
def test_model_solve_by_lp(paper_cfg, method):
    cfg = paper_cfg.replace(**{"grid.resolution": 5.0, "horizon": 5, "default_horizon": 5})
    model = build_model(cfg)
    table = solve(model, "invariance_max", method=method)
    ref = solve(model, "invariance_max", method="dp")
    assert table.metadata["method"] == method
    assert np.max(np.abs(table.values - ref.values)) <= TOL


def test_progress_is_reported_per_stage(small_room):
    m = small_room
    for joint in (False, True):
        calls: list[tuple[int, int]] = []
        solve_lp(
            m.instance("reach_max", 5),
            joint=joint,
            progress=lambda done, total, log=calls: log.append((done, total)),
        )
        stages = [c for c in calls if c[0] > 0]  # the joint LP also polls (0, N) while HiGHS runs
        assert stages[-1] == (5, 5) and len(stages) == 5
        assert [d for d, _ in calls] == sorted(d for d, _ in calls)


def test_horizon_zero_and_no_free_cells(small_room):
    m = small_room
    t0 = solve_lp(m.instance("invariance_max", 0), joint=True)
    assert t0.values.shape == (1, *m.grid.shape)
    assert np.array_equal(t0.values[0], m.safe_mask.astype(float))
    # the target covers every cell: nothing is free, V = 1 everywhere, no LP is solved
    full = np.ones(m.grid.shape, bool)
    t = solve_lp(ProblemInstance.of("reach_max", m.kernel, m.safe_mask, full, 3))
    assert np.all(t.values == 1.0) and np.all(t.policy == -1)
    assert t.metadata["solver"]["lps"] == 0


# -- failures -------------------------------------------------------------------------------


def test_infeasible_lp_raises():
    # x >= 1 and x <= 0
    a = sp.csr_matrix(np.array([[1.0], [1.0]]))
    with pytest.raises(LPError, match="Infeasible"):
        highs_solve(np.array([1.0]), a, np.array([1.0, -np.inf]), np.array([np.inf, 0.0]))


def test_unbounded_lp_raises():
    # min -x subject to x >= 0: no optimum
    a = sp.csr_matrix(np.array([[1.0]]))
    with pytest.raises(LPError, match="(?i)unbounded"):
        highs_solve(np.array([-1.0]), a, np.array([0.0]), np.array([np.inf]))


def test_malformed_lp_input_raises():
    a = sp.csr_matrix(np.array([[1.0, 2.0]]))
    with pytest.raises(ValueError, match="malformed"):
        highs_solve(np.array([1.0, np.nan]), a, np.array([0.0]), np.array([1.0]))
    with pytest.raises(ValueError, match="malformed"):
        highs_solve(np.array([1.0]), a, np.array([0.0]), np.array([1.0]))  # cost too short
    with pytest.raises(ValueError, match="malformed"):
        highs_solve(np.array([1.0, 1.0]), a, np.array([2.0]), np.array([1.0]))  # lo > hi
    bad = sp.csr_matrix(np.array([[1.0, np.inf]]))
    with pytest.raises(ValueError, match="malformed"):
        highs_solve(np.array([1.0, 1.0]), bad, np.array([0.0]), np.array([1.0]))


def test_time_limit_is_a_clear_error(medium_room):
    m = medium_room
    with pytest.raises(LPError, match="model status 'Time limit reached'"):
        solve_lp(m.instance("reach_avoid_max", 10), joint=True, time_limit=0.0)


def test_bad_weights_raise(small_room):
    m = small_room
    _, _, cont = Problem("invariance_max").sets(m.safe_mask, m.target_mask)
    w = np.ones(m.grid.shape)
    w[np.nonzero(cont)[0][0], np.nonzero(cont)[1][0]] = 0.0
    with pytest.raises(ValueError, match="positive"):
        solve_lp(m.instance("invariance_max", 3), weights=w)
    with pytest.raises(ValueError, match="weights"):
        solve_lp(m.instance("invariance_max", 3), weights=np.ones(7))
    with pytest.raises(ValueError, match="unknown LP weights"):
        solve_lp(m.instance("invariance_max", 3), weights="lebesgue")
    # zero weight outside the free cells is allowed (c only has to be positive where V is free)
    w2 = np.where(cont, 1.0, 0.0)
    solve_lp(m.instance("invariance_max", 2), weights=w2)


def test_malformed_kernel_raises():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (3, 3))
    good = random_kernel(grid, 2, seed=0)
    safe = np.ones(grid.shape, bool)
    target = np.zeros(grid.shape, bool)
    mats = [m.copy() for m in good.matrices()]
    mats[1] = mats[1] * 1.5  # rows sum to 1.5
    with pytest.raises(ValueError, match="sums to"):
        solve_lp(
            ProblemInstance.of(
                "invariance_max", SparseKernel(grid, mats, "bad", {}), safe, target, 2
            )
        )
    mats = [m.copy() for m in good.matrices()]
    mats[0].data[0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        solve_lp(
            ProblemInstance.of(
                "invariance_max", SparseKernel(grid, mats, "bad", {}), safe, target, 2
            )
        )
    mats = [m.copy() for m in good.matrices()]
    mats[0].data[0] = -0.5
    with pytest.raises(ValueError, match="negative"):
        solve_lp(
            ProblemInstance.of(
                "invariance_max", SparseKernel(grid, mats, "bad", {}), safe, target, 2
            )
        )
    with pytest.raises(ValueError, match="masks"):
        solve_lp(
            ProblemInstance.of(
                "invariance_max", good, np.ones((2, 2), bool), np.zeros((2, 2), bool), 2
            )
        )
    with pytest.raises(ValueError, match="horizon"):
        solve_lp(ProblemInstance.of("invariance_max", good, safe, target, -1))


def test_joint_lp_too_big_is_refused_before_building(medium_room):
    m = medium_room
    est = estimate_joint_size(m.instance("reach_avoid_max", 20))
    assert est["rows"] == 20 * m.kernel.n_actions * int((m.safe_mask & ~m.target_mask).sum())
    with pytest.raises(LPError, match="refusing the joint LP") as info:
        solve_lp(m.instance("reach_avoid_max", 20), joint=True, max_nonzeros=est["nonzeros"] - 1)
    text = str(info.value)
    assert f"{est['nonzeros']:,} nonzeros" in text and "method 'lp'" in text


# -- the command line -----------------------------------------------------------------------


def small_params_file(tmp_path: Path, **params) -> Path:
    """The paper room on 5 m cells with some parameters changed, as a parameters file."""
    import yaml

    doc = yaml.safe_load(PAPER_ROOM.read_text())
    ros = (doc.get("/**") or doc["reach_node"])["ros__parameters"]  # the shipped '/**:' section
    ros["grid"]["resolution"] = 5.0
    ros["horizon"] = ros["default_horizon"] = 4
    for dotted, value in params.items():
        *path, leaf = dotted.split(".")
        node = ros
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = value
    out = tmp_path / "params.yaml"
    out.write_text(yaml.safe_dump(doc))
    return out


@pytest.mark.parametrize("method", ["lp", "lp-joint", "rbf"])
def test_cli_compute_by_method(tmp_path, capsys, method):
    from reach_ros.cli import main

    params = small_params_file(tmp_path, **{"rbf.centres": [4, 4], "rbf.epsilon": 0.08,
                                            "rbf.states": 100, "rbf.noise_samples": 3})
    out = tmp_path / "table.npz"
    rc = main(["compute", str(params), "--method", method, "--out", str(out)])
    assert rc == 0
    assert f"method {method}" in capsys.readouterr().out
    assert ValueTable.load(out).metadata["method"] == method


def test_cli_refuses_a_joint_lp_over_the_limit(tmp_path, capsys):
    from reach_ros.cli import main

    params = small_params_file(tmp_path, **{"lp.max_nonzeros": 1000})
    rc = main(["compute", str(params), "--method", "lp-joint"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "refusing the joint LP" in err and "lp.max_nonzeros = 1,000" in err


def test_solving_prints_nothing(small_room, capfd):
    """HiGHS's log (and its licence banner) stay off stdout, which the CLI and node own."""
    m = small_room
    solve_lp(m.instance("invariance_max", 3), joint=True)
    solve_lp(m.instance("invariance_max", 3))
    out, err = capfd.readouterr()
    assert "HiGHS" not in out and "HiGHS" not in err
