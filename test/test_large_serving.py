"""Chunked tables in the cache, the worker and the planner (issue 13, items 1 and 5)."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest
from ros_helpers import WORKER_PARAMS

from reach_ros.cache import TableCache
from reach_ros.config import validate
from reach_ros.core.chunked import ChunkedTable
from reach_ros.frames import interface_actions
from reach_ros.large import solve_chunked
from reach_ros.model import build_model, solve, table_key
from reach_ros.ros import layers
from reach_ros.ros.plan import Planner
from reach_ros.ros.worker import Worker

PARAMS = WORKER_PARAMS


@pytest.fixture(scope="module")
def model():
    return build_model(validate(PARAMS))


@pytest.mark.slow
def test_the_cache_serves_a_valid_chunked_table_and_moves_a_corrupt_one_aside(model, tmp_path):
    logged: list[str] = []
    cache = TableCache(tmp_path, log=logged.append)
    key = table_key(model, "reach_avoid_max")
    path = cache.chunked_path("reach_avoid_max", key)
    solve_chunked(model, "reach_avoid_max", path, chunk=8)
    args = (model.safe_mask, model.target_mask, 6, model.system.n_actions)
    assert isinstance(cache.load_chunked("reach_avoid_max", key, *args), ChunkedTable)
    assert cache.load_chunked("reach_avoid_max", "other-key", *args) is None
    assert cache.files() and cache.files()[0][0] == path
    victim = sorted(f for f in (path / "policy" / "c").rglob("*") if f.is_file())[-1]
    data = bytearray(victim.read_bytes())
    data[-1] ^= 0x5A
    victim.write_bytes(bytes(data))
    assert cache.load_chunked("reach_avoid_max", key, *args) is None
    assert "defective chunked table" in logged[-1] and "moved it aside" in logged[-1]
    assert not path.exists() and path.with_name(path.name + ".corrupt").is_dir()


def test_plans_and_maps_of_a_chunked_table_equal_the_in_memory_table(model, tmp_path):
    ref = solve(model, "reach_avoid_max")
    lazy = solve_chunked(model, "reach_avoid_max", tmp_path / "t.zarr", chunk=8,
                         value_dtype="float64")
    yaw = interface_actions(model.system)[1].value == "yaw_rad"
    p_ref, p_lazy = Planner(ref, model.system, yaw), Planner(lazy, model.system, yaw)
    rng = np.random.default_rng(3)
    for x, y in rng.uniform(0.2, 11.8, (40, 2)):
        if not model.safe_mask.reshape(-1)[p_ref.cell(x, y)]:
            continue
        assert p_lazy.plan_with_reason(x, y, 6) == p_ref.plan_with_reason(x, y, 6)
    np.testing.assert_array_equal(layers.bound_values(lazy, "nominal", 4),
                                  layers.bound_values(ref, "nominal", 4))
    assert layers.bound_values(lazy, "lower", 4) is None


def test_the_worker_solves_large_tables_blocked_and_serves_them_from_the_cache(tmp_path):
    ready, errors, log = [], [], []
    done = threading.Event()

    def on_ready(snapshot):
        ready.append(snapshot)
        done.set()

    cfg = validate({**PARAMS, "compute.engine": "blocked", "compute.block": 10})
    for expected in ("computed", "cache"):
        done.clear()
        worker = Worker(TableCache(tmp_path, log=log.append), on_ready,
                        lambda job, msg: (errors.append(msg), done.set()), log.append)
        try:
            worker.request(cfg, None, expected)
            assert done.wait(120) and not errors, errors
        finally:
            worker.stop()
        assert ready[-1].sources == {"reach_avoid_max": expected}
        assert isinstance(ready[-1].tables["reach_avoid_max"], ChunkedTable)
    assert [p.suffix for p in tmp_path.iterdir()] == [".zarr"]


@pytest.mark.slow
def test_a_scheduler_that_does_not_answer_keeps_the_last_good_tables(model, tmp_path):
    ready, errors = [], []
    done = threading.Event()
    cache = TableCache(tmp_path)
    worker = Worker(cache, lambda s: (ready.append(s), done.set()),
                    lambda job, msg: (errors.append(msg), done.set()), print)
    good = validate({**PARAMS, "compute.engine": "blocked", "compute.block": 10})
    try:
        worker.request(good, None, "good")
        assert done.wait(120) and len(ready) == 1 and not errors
        done.clear()
        bad = validate({**PARAMS, "compute.engine": "blocked",
                        "compute.scheduler": "tcp://127.0.0.1:9"})
        worker.request(bad, None, "unreachable", use_cache=False)
        assert done.wait(60)
        assert len(ready) == 1 and "compute.scheduler 'tcp://127.0.0.1:9'" in errors[0]
    finally:
        worker.stop()
    key = table_key(model, "reach_avoid_max")
    assert cache.load_chunked("reach_avoid_max", key) is not None
    assert [p.name for p in tmp_path.iterdir()] == [f"reach_avoid_max-{key}.zarr"]


def test_the_blocked_engine_refuses_to_drop_requested_bounds(tmp_path):
    model = build_model(validate({**PARAMS, "bounds.mode": "lower"}))
    with pytest.raises(ValueError, match="bounds.mode"):
        solve_chunked(model, "reach_avoid_max", tmp_path / "t.zarr")
    assert list(tmp_path.iterdir()) == []


def test_a_crashed_chunked_write_is_cleaned_at_the_next_start(model, tmp_path):
    from reach_ros.core.chunked import ChunkedTableWriter

    cache = TableCache(tmp_path)
    writer = ChunkedTableWriter(cache.chunked_path("reach_avoid_max", "0" * 64), model.grid, 2,
                                [[0.0]], model.safe_mask, model.target_mask, {})
    dead = writer.tmp.with_name(writer.tmp.name.replace(f".{os.getpid()}.", ".999999999."))
    writer.tmp.rename(dead)  # as if its writer had died
    assert cache.clean_stale() == [dead] and list(tmp_path.iterdir()) == []


def test_cli_compute_writes_a_chunked_table_for_a_zarr_out(repo_root, tmp_path, capsys):
    from reach_ros.cli import main

    out = tmp_path / "ra.zarr"
    rc = main(["compute", str(repo_root / "config" / "paper_room.yaml"), "--problem",
               "reach_avoid_max", "--horizon", "8", "--out", str(out)])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    table = ChunkedTable(out)
    assert table.horizon == 8 and table.metadata["method"] == "dp-blocked"
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a directory")
    rc = main(["compute", str(repo_root / "config" / "paper_room.yaml"), "--horizon", "8",
               "--out", str(blocker / "t.zarr")])
    assert rc == 2 and f"reach-ros: error: cannot write a chunked table under {blocker}" in \
        capsys.readouterr().err
