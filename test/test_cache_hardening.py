"""The table cache in a shared folder, after crashes and under forged or unwritable stores:
what it owns and touches, what it never evicts, what it refuses before reading, where the
blocked engine writes when the cache is read-only, and the modes of the files it creates."""

from __future__ import annotations

import gc
import json
import os
import re
import stat
import subprocess
import sys
import threading
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.srv import GetPlan
from ros_helpers import NODE, WORKER_PARAMS, RosClient, small_params, start_node, wait_ready

from reach_ros.cache import TableCache
from reach_ros.config import validate
from reach_ros.core.chunked import ChunkedTable, round_down_float32, write_chunked
from reach_ros.core.tables import TableFormatError
from reach_ros.model import build_model, solve, table_key
from reach_ros.ros.worker import Worker

PROBLEM = "reach_avoid_max"
PARAMS = WORKER_PARAMS
BLOCKED = {**PARAMS, "compute.engine": "blocked", "compute.block": 10}
MiB = 2**20


@pytest.fixture(scope="module")
def solved():
    model = build_model(validate(PARAMS))
    return model, solve(model, PROBLEM)


def _old(path: Path, age: float = 3600.0) -> Path:
    t = time.time() - age
    os.utime(path, (t, t))
    return path


def _users_folder(folder: Path, tmp_dirs: bool = True) -> list[Path]:
    """A user's folder with data of their own: large, old, and named like what a cache
    might write (a table, a store, temporaries, a staging directory; with ``tmp_dirs``
    directories ``.tmp`` and ``.x.tmp``)."""
    folder.mkdir(parents=True)
    data = folder / "mydata.npz"
    data.write_bytes(b"\0" * (5 * MiB))
    store = folder / "results.zarr"
    (store / "c").mkdir(parents=True)
    (store / "zarr.json").write_text("{}")
    notes = folder / ".notes.tmp"
    notes.write_text("my notes")
    staging = folder / ".staging-abc"
    staging.mkdir()
    (staging / "draft.txt").write_text("draft")
    mine = [data, store, store / "zarr.json", notes, staging, staging / "draft.txt"]
    if tmp_dirs:
        mine += [folder / ".tmp", folder / ".x.tmp"]
        for path in mine[-2:]:
            path.mkdir()
    for path in mine:
        _old(path)
    return mine


def _wait(worker_done: threading.Event, errors: list[str]) -> None:
    assert worker_done.wait(120) and not errors, errors
    worker_done.clear()


# -- what the cache owns ------------------------------------------------------------------
def test_eviction_and_start_up_cleanup_leave_a_users_files_alone(solved, tmp_path):
    model, table = solved
    folder = tmp_path / "mine"
    users = _users_folder(folder, tmp_dirs=False)
    logged: list[str] = []
    cache = TableCache(folder, log=logged.append, max_bytes=4 * MiB)
    assert cache.clean_stale() == []
    key = table_key(model, PROBLEM)
    stored = cache.store(PROBLEM, key, table)
    assert cache.trim(keep=[stored]) == []
    assert all(p.exists() for p in users), logged
    assert [f[0] for f in cache.files()] == [stored]


def test_a_directory_named_tmp_does_not_stop_the_start_up_cleanup(tmp_path):
    cache = TableCache(tmp_path, log=lambda m: None)
    (tmp_path / ".tmp").mkdir()
    dead = tmp_path / ".staging-999999999"
    dead.mkdir()
    assert cache.clean_stale() == [dead]
    assert (tmp_path / ".tmp").is_dir()


@pytest.mark.slow
def test_a_node_on_a_users_folder_serves_and_touches_only_its_own_files(tmp_path):
    folder = tmp_path / "mine"
    users = _users_folder(folder)
    old_mask = os.umask(0o022)
    try:
        proc = start_node(tmp_path, small_params(tmp_path, cache_dir=str(folder),
                                                 cache_max_mb=4.0))
    finally:
        os.umask(old_mask)
    try:
        wait_ready(proc)
    finally:
        assert proc.stop() == 0
    assert all(p.exists() for p in users), proc.log()
    tables = sorted(p.name for p in folder.glob("*-*.npz"))
    assert [t.split("-")[0] for t in tables] == ["invariance_max", "reach_avoid_max"]
    assert all(stat.S_IMODE((folder / t).stat().st_mode) == 0o644 for t in tables)


# -- crashes and serving ------------------------------------------------------------------
_KILLED_PUBLISH = """
import os, sys
from pathlib import Path
from reach_ros.core import chunked
from reach_ros.core.tables import ValueTable

table, target = ValueTable.load(sys.argv[1]), Path(sys.argv[2])
writer = chunked.ChunkedTableWriter(target, table.grid, table.horizon, table.actions,
                                    table.safe_mask, table.target_mask, table.metadata, chunk=8)
for k in range(table.horizon + 1):
    writer.write_values(k, table.values[k])
for k in range(table.horizon):
    writer.write_policy(k, table.policy[k])
rename = os.replace

def killed_before_the_second_rename(src, dst):
    if Path(dst) == target:
        os._exit(9)
    rename(src, dst)

os.replace = killed_before_the_second_rename
writer.publish()
"""


@pytest.mark.slow
def test_a_publication_killed_between_its_renames_is_repaired_at_the_next_start(solved,
                                                                                tmp_path):
    model, table = solved
    cache = TableCache(tmp_path / "c", log=lambda m: None)
    key = table_key(model, PROBLEM)
    path = cache.chunked_path(PROBLEM, key)
    write_chunked(table, path, chunk=8)
    table.save(tmp_path / "t.npz")
    done = subprocess.run([sys.executable, "-c", _KILLED_PUBLISH, str(tmp_path / "t.npz"),
                           str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 9, done.stderr
    assert not path.exists() and len(list(cache.directory.iterdir())) == 2  # aside, temporary
    cache.clean_stale()
    assert [p.name for p in cache.directory.iterdir()] == [path.name]
    back = cache.load_chunked(PROBLEM, key, model.safe_mask, model.target_mask, 6,
                              model.system.n_actions)
    assert back is not None
    np.testing.assert_array_equal(back.values_at(6), round_down_float32(table.values_at(6)))


@pytest.mark.slow
def test_eviction_spares_a_chunked_table_that_is_still_being_served(tmp_path):
    ready, errors = [], []
    done = threading.Event()
    cache = TableCache(tmp_path, log=lambda m: None, max_bytes=1)  # nothing fits
    worker = Worker(cache, lambda s: (ready.append(s), done.set()),
                    lambda job, msg: (errors.append(msg), done.set()), lambda m: None)
    try:
        worker.request(validate(BLOCKED), None, "start-up")
        _wait(done, errors)
        served = ready.pop().tables[PROBLEM]
        moved = validate({**BLOCKED, "obstacles.boxes": [5.0, 2.0, 6.0, 9.0]})  # a new map
        worker.request(moved, None, "set_map")
        _wait(done, errors)
    finally:
        worker.stop()
    assert served.path.is_dir()
    served.verify()  # every chunk still there and intact
    new = ready.pop().tables[PROBLEM]
    old_path = served.path
    del served
    gc.collect()
    assert cache.trim(keep=[new.path]) == [old_path]  # no longer served: evicted


# -- forged stores --------------------------------------------------------------------------
def _forge(zarr_json: Path, **changes) -> None:
    meta = json.loads(zarr_json.read_text())
    for name, value in changes.items():
        if name == "chunk_shape":
            meta["chunk_grid"]["configuration"]["chunk_shape"] = value
        else:
            meta[name] = value
    zarr_json.write_text(json.dumps(meta))


@pytest.mark.parametrize("array, changes", [
    ("safe_mask", {"shape": [8000, 8000], "chunk_shape": [8000, 8000]}),
    ("values", {"chunk_shape": [1, 3000, 3000]}),
    ("actions", {"shape": [1_000_000, 16], "chunk_shape": [1_000_000, 16]}),
], ids=["mask-shape", "values-chunk", "actions-shape"])
def test_a_forged_store_is_refused_before_anything_large_is_allocated(solved, tmp_path,
                                                                       array, changes):
    model, table = solved
    logged: list[str] = []
    cache = TableCache(tmp_path, log=logged.append)
    key = table_key(model, PROBLEM)
    path = write_chunked(table, cache.chunked_path(PROBLEM, key), chunk=8)
    _forge(path / array / "zarr.json", **changes)
    for chunk in (path / array / "c").rglob("*"):
        if chunk.is_file():
            chunk.unlink()
    tracemalloc.start()
    try:
        got = cache.load_chunked(PROBLEM, key, model.safe_mask, model.target_mask, 6,
                                 model.system.n_actions)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert got is None and peak < 32 * MiB
    assert "inconsistent chunked table" in logged[-1] and "moved it aside" in logged[-1]
    tracemalloc.start()
    try:
        with pytest.raises(TableFormatError, match="inconsistent chunked table"):
            ChunkedTable(path.with_name(path.name + ".corrupt"))  # reach-ros info: no model
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 32 * MiB


# -- a read-only cache and the blocked engine -----------------------------------------------
def _unwritable(tmp_path: Path) -> Path:
    """A cache directory nobody can write, root included: beneath a regular file."""
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a directory")
    return blocker / "cache"


def test_the_blocked_engine_falls_back_to_a_temporary_directory_without_a_writable_cache(
        tmp_path):
    ready, errors, logged = [], [], []
    done = threading.Event()
    cache = TableCache(_unwritable(tmp_path), log=logged.append)
    worker = Worker(cache, lambda s: (ready.append(s), done.set()),
                    lambda job, msg: (errors.append(msg), done.set()), lambda m: None)
    try:
        worker.request(validate(BLOCKED), None, "start-up")
        _wait(done, errors)
    finally:
        worker.stop()
    table = ready[-1].tables[PROBLEM]
    fallback = table.path.parent
    assert isinstance(table, ChunkedTable) and fallback.is_dir()
    assert f"chunked tables of this run go to the temporary directory {fallback}" in logged[0]
    assert "is not writable" in logged[0] and len(logged) == 1
    cache.close()
    assert not fallback.exists()


@pytest.mark.slow
def test_a_node_with_a_read_only_cache_serves_blocked_tables(tmp_path):
    params = small_params(tmp_path, cache_dir=str(_unwritable(tmp_path)),
                          compute={"engine": "blocked", "block": 10})
    params["problems"] = [PROBLEM]
    proc = start_node(tmp_path, params)
    client = RosClient()
    try:
        log = wait_ready(proc)
        req = GetPlan.Request()
        req.start.pose.position.x, req.start.pose.position.y = 2.5, 2.5
        plan = client.call(GetPlan, f"{NODE}/{PROBLEM}/get_plan", req).plan
        assert len(plan.poses) > 1
    finally:
        client.close()
        status = proc.stop()
    assert status == 0, proc.log()
    fallback = Path(re.search(r"temporary directory (\S+)", log).group(1))
    assert fallback.name.startswith("reach_ros-tables-") and not fallback.exists()


# -- file modes -------------------------------------------------------------------------------
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o027, 0o640)])
def test_tables_and_stores_are_created_as_the_umask_says(solved, tmp_path, umask, mode):
    model, table = solved
    cache = TableCache(tmp_path / "c", log=lambda m: None)
    key = table_key(model, PROBLEM)
    old_mask = os.umask(umask)
    try:
        npz = cache.store(PROBLEM, key, table)
        store = write_chunked(table, cache.chunked_path(PROBLEM, key), chunk=8)
    finally:
        os.umask(old_mask)
    dir_mode = mode | (mode & 0o444) >> 2  # read implies search for directories
    assert stat.S_IMODE(npz.stat().st_mode) == mode
    assert stat.S_IMODE(store.stat().st_mode) == dir_mode
    for path in store.rglob("*"):
        want = dir_mode if path.is_dir() else mode
        assert stat.S_IMODE(path.stat().st_mode) == want, path
