"""The blocked DP on Dask equals the in-memory DP (issue 13, item 3)."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.core.problems import PROBLEMS
from reach_ros.core.solvers.blocked import (
    SchedulerError,
    block_kernel,
    connect,
    kernel_halo,
    plan_blocks,
    solve_blocked,
)
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.solvers.policy import PolicyPass, settle_candidates, stage_candidates
from reach_ros.experiments.common import paper_config
from reach_ros.large import solve_chunked
from reach_ros.limits import check_grid, choose_engine
from reach_ros.model import build_model, solve


def _model(resolution: float, path: str, horizon: int = 6):
    return build_model(paper_config().replace(**{
        "grid.resolution": resolution, "safety.path": path, "horizon": horizon,
        "default_horizon": min(horizon, 5), "kernel.samples": 300}))


@pytest.fixture(scope="module")
def cluster():
    """A 2-worker in-process ``distributed`` cluster, closed after the module."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as lc:
        yield lc


def _collect(n: int):
    values: dict[int, np.ndarray] = {}
    policy: dict[int, np.ndarray] = {}

    def writer(kind: str, k: int, array: np.ndarray) -> None:
        (values if kind == "values" else policy)[k] = array.copy()

    def tables():
        return (np.stack([values[k] for k in range(n + 1)]),
                np.stack([policy[k] for k in range(n)]) if n else np.zeros((0,)))
    return writer, tables


def _assert_same_policy(kernel, values, policy, ref_policy, tie_tol=1e-12):
    """Equal policies, except that of two actions that tie (within round-off) at the stage and
    one stage further either may be taken (an FFT's round-off depends on the tiling)."""
    for k, i, j in zip(*np.nonzero(policy != ref_policy)):
        a, b = ref_policy[k, i, j], policy[k, i, j]
        assert a >= 0 and b >= 0, (k, i, j, a, b)
        q = kernel.expectation(values[k + 1])[:, i, j]
        further = kernel.expectation(values[k])[:, i, j]
        assert abs(q[a] - q[b]) <= tie_tol and abs(further[a] - further[b]) <= 1e-13


@pytest.mark.slow
@pytest.mark.parametrize("problem", PROBLEMS)
def test_blocked_dp_on_a_two_worker_cluster_equals_the_in_memory_dp(cluster, problem):
    model = _model(2.0, "swept")
    n = 6
    ref = solve_dp(model.instance(problem, n))
    writer, tables = _collect(n)
    with connect(cluster.scheduler_address) as runner:
        info = solve_blocked(model.instance(problem, n), writer, runner, block=13)
    assert info["blocks"] == 4
    values, policy = tables()
    np.testing.assert_allclose(values, ref.values, atol=1e-12, rtol=0)
    np.testing.assert_array_equal(policy, ref.policy)


@pytest.mark.slow
@pytest.mark.parametrize("path", ["landing", "swept"])
def test_blocked_dp_on_fft_tiles_equals_the_in_memory_dp(path):
    model = _model(0.5, path, horizon=6)  # 100 x 100 cells: both use the FFT backend
    n = 6
    ref = solve_dp(model.instance("reach_avoid_max", n))
    writer, tables = _collect(n)
    with connect(None, workers=2) as runner:
        solve_blocked(model.instance("reach_avoid_max", n), writer, runner, block=40)
    values, policy = tables()
    np.testing.assert_allclose(values, ref.values, atol=1e-12, rtol=0)
    _assert_same_policy(model.kernel, ref.values, policy, ref.policy)


def test_block_kernel_expectation_equals_the_global_one_on_the_block():
    model = _model(1.0, "swept")
    kernel = model.kernel
    kernel.landing.backend = "sparse"
    halo = kernel_halo(kernel)
    assert halo >= kernel.motion.reach
    v = np.random.default_rng(0).random(kernel.grid.shape)
    whole = kernel.expectation(v)
    vpad = np.pad(v, halo)
    for b in plan_blocks(kernel.grid.shape, 17):
        q = block_kernel(kernel, b, halo).expectation(vpad[b.grown(halo)])
        np.testing.assert_allclose(q[:, halo:-halo, halo:-halo], whole[:, b.rows, b.cols],
                                   atol=1e-15, rtol=0)


def test_solve_chunked_equals_solve_through_the_crop(tmp_path):
    model = _model(2.0, "swept")
    ref = solve(model, "reach_avoid_max")
    table = solve_chunked(model, "reach_avoid_max", tmp_path / "t.zarr", block=10,
                          value_dtype="float64")
    assert table.metadata["method"] == "dp-blocked"
    for h in range(0, ref.horizon + 1):
        np.testing.assert_array_equal(table.values_at(h), ref.values_at(h))
    for h in range(1, ref.horizon + 1):
        np.testing.assert_array_equal(table.policy_at(h), ref.policy_at(h))
    assert table.metadata["config_hash"] == ref.metadata["config_hash"]


@pytest.mark.slow
def test_a_scheduler_that_does_not_answer_names_the_parameter():
    with pytest.raises(SchedulerError, match="compute.scheduler 'tcp://127.0.0.1:9'"):
        with connect("tcp://127.0.0.1:9"):
            pass


def test_a_failed_blocked_solve_keeps_the_last_good_table(tmp_path):
    model = _model(2.0, "swept")
    path = tmp_path / "t.zarr"
    good = solve_chunked(model, "reach_avoid_max", path, block=10)
    before = good.values_at(5).copy()

    def boom(done, total):
        if done == 3:
            raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError, match="interrupted"):
        solve_chunked(model, "reach_avoid_max", path, horizon=8, block=10, progress=boom)
    from reach_ros.core.chunked import ChunkedTable

    again = ChunkedTable(path)
    assert again.horizon == good.horizon
    np.testing.assert_array_equal(again.values_at(5), before)
    assert [p.name for p in tmp_path.iterdir()] == ["t.zarr"]  # no temporary left


def test_the_in_memory_dp_is_chosen_when_the_table_fits():
    assert choose_engine("auto", 10_000, 100, 18, memory=8 * 2**30) == "memory"
    assert choose_engine("auto", 10_000_000, 100, 18, memory=24 * 2**30) == "blocked"
    assert choose_engine("blocked", 10, 1, 1, memory=1) == "blocked"
    with pytest.raises(ValueError, match="compute.engine"):
        choose_engine("gpu", 10, 1, 1)


def test_the_size_check_accepts_a_4e7_cell_blocked_site_on_24_gib():
    from reach_ros.config import ConfigError
    from reach_ros.experiments.bench_large import site_config

    cfg = site_config(40_000_000, 100, engine="blocked")
    assert check_grid(cfg, memory=24 * 2**30) == 6324 ** 2
    with pytest.raises(ConfigError, match="grid.resolution"):
        check_grid(cfg, memory=8 * 2**30)


def test_a_per_pair_kernel_is_refused_by_the_blocked_dp():
    model = build_model(paper_config().replace(**{
        "grid.resolution": 5.0, "kernel.method": "monte_carlo", "kernel.samples": 20,
        "horizon": 3, "default_horizon": 3}))
    with pytest.raises(ValueError, match="stencil kernel"):
        kernel_halo(model.kernel)


@pytest.mark.parametrize("maximise", [True, False])
@pytest.mark.parametrize("tie_tol", [0.0, 1e-12])
def test_the_two_halves_of_the_tie_rule_equal_policy_pass_on_ties(maximise, tie_tol):
    """The blocked DP's reduction (candidates as soon as Q_k is known, settled with Q_{k-1};
    the later stages' sum left None while every Q is 0) against :class:`PolicyPass`, on Q
    made of few levels, offsets of about the tolerance and all-zero stages: many ties."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        m, n = int(rng.integers(1, 6)), 8
        shape = (6, 5)
        cont = rng.random(shape) < 0.8
        qs = []  # Q_{N-1}, ..., Q_0, Q_{-1}
        for k in range(n + 1):
            if k < 3 and rng.random() < 0.7:
                qs.append(np.zeros((m, *shape)))  # V not reached yet
                continue
            q = rng.integers(0, 3, (m, *shape)) / 2.0
            q += rng.choice([0.0, 5e-13, 1e-12, 2e-12], q.shape) * (rng.random(q.shape) < 0.4)
            qs.append(q)
        ref = PolicyPass(n, cont, maximise, tie_tol)
        for q in qs[:-1]:
            ref.push(q)
        ref_policy = ref.finish(qs[-1])
        cands, total = None, None
        for j, q in enumerate(qs):
            k = n - 1 - j
            if cands is not None:
                got = settle_candidates(cands, q if q.any() else None)
                np.testing.assert_array_equal(got, ref_policy[k + 1])
            if k >= 0:
                cands = stage_candidates(q, cont, maximise, tie_tol, total)
                if total is not None or q.any():
                    total = q.copy() if total is None else total + q
