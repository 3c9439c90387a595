"""TableCache: hits, misses, defective files (corrupt, truncated, mismatched), atomic writes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from reach_ros.cache import TableCache, default_cache_dir
from reach_ros.config import validate
from reach_ros.core.tables import ValueTable
from reach_ros.model import build_model, solve, table_key

PARAMS = {
    "problems": ["reach_avoid_max"],
    "horizon": 5,
    "default_horizon": 5,
    "grid.size": [10.0, 10.0],
    "system.num_actions": 4,
    "target.boxes": [0.0, 7.0, 3.0, 10.0],
    "obstacles.boxes": [5.0, 0.0, 6.0, 6.0],
}


@pytest.fixture(scope="module")
def solved():
    model = build_model(validate(PARAMS))
    return model, solve(model, "reach_avoid_max")


@pytest.fixture
def cache(tmp_path):
    logged: list[str] = []
    return TableCache(tmp_path / "cache", log=logged.append), logged


def _equal(a: ValueTable, b: ValueTable) -> bool:
    return (np.array_equal(a.values, b.values) and np.array_equal(a.policy, b.policy)
            and a.metadata == b.metadata)


def test_store_then_load_round_trips(solved, cache):
    model, table = solved
    store, logged = cache
    key = table_key(model, "reach_avoid_max")
    assert store.load("reach_avoid_max", key) is None  # miss, not an error
    path = store.store("reach_avoid_max", key, table)
    assert path == store.path("reach_avoid_max", key) and path.exists()
    back = store.load("reach_avoid_max", key, model.safe_mask, model.target_mask)
    assert back is not None and _equal(back, table)
    assert logged == []
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary left


def test_key_changes_with_the_configuration(solved):
    model, _ = solved
    other = build_model(validate({**PARAMS, "system.heading_noise_std": 0.2}))
    runtime_only = build_model(validate({**PARAMS, "threshold": 0.3, "plan.step_period": 0.5}))
    key = table_key(model, "reach_avoid_max")
    assert table_key(other, "reach_avoid_max") != key
    assert table_key(runtime_only, "reach_avoid_max") == key
    assert table_key(model, "invariance_max") != key


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_defective_file_is_reported_and_not_served(solved, cache, damage):
    model, table = solved
    store, logged = cache
    key = table_key(model, "reach_avoid_max")
    path = store.store("reach_avoid_max", key, table)
    raw = path.read_bytes()
    path.write_bytes({"garbage": b"not a zip file" * 10, "truncated": raw[: len(raw) // 2],
                      "empty": b""}[damage])
    assert store.load("reach_avoid_max", key) is None
    assert len(logged) == 1 and "defective" in logged[0] and str(path) in logged[0]
    store.store("reach_avoid_max", key, table)  # the recomputed table replaces it
    assert _equal(store.load("reach_avoid_max", key), table)


def test_mismatched_file_is_reported_and_not_served(solved, cache):
    model, table = solved
    store, logged = cache
    key = table_key(model, "reach_avoid_max")
    # a valid table under the wrong name: its config_hash is not the key asked for
    other_key = "0" * 64
    table.save(store.path("reach_avoid_max", other_key))
    assert store.load("reach_avoid_max", other_key) is None
    assert "config_hash" in logged[-1]
    # the right hash but another problem's file name
    table.save(store.path("invariance_max", key))
    assert store.load("invariance_max", key) is None
    assert "problem" in logged[-1]
    # the right file, but masks that differ from the model's
    store.store("reach_avoid_max", key, table)
    safe = model.safe_mask.copy()
    safe[0, 0] = ~safe[0, 0]
    assert store.load("reach_avoid_max", key, safe, model.target_mask) is None
    assert "safe set" in logged[-1]
    assert store.load("reach_avoid_max", key, model.safe_mask, ~model.target_mask) is None
    assert "target set" in logged[-1]


def test_store_refuses_a_table_of_another_key(solved, cache):
    _, table = solved
    store, _ = cache
    with pytest.raises(ValueError, match="config_hash"):
        store.store("reach_avoid_max", "f" * 64, table)


def test_crash_mid_write_leaves_no_file_under_the_final_name(solved, cache, monkeypatch):
    model, table = solved
    store, _ = cache
    key = table_key(model, "reach_avoid_max")

    def crash(*args, **kwargs):
        raise KeyboardInterrupt  # as if the process were interrupted inside the write

    monkeypatch.setattr(np, "savez", crash)
    with pytest.raises(KeyboardInterrupt):
        store.store("reach_avoid_max", key, table)
    monkeypatch.undo()
    assert not store.path("reach_avoid_max", key).exists()
    assert list(store.directory.iterdir()) == []
    assert store.load("reach_avoid_max", key) is None


def test_unwritable_directory_is_reported_not_raised(solved, tmp_path):
    model, table = solved
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache directory should be")
    logged: list[str] = []
    store = TableCache(blocker / "cache", log=logged.append)
    assert store.store("reach_avoid_max", table_key(model, "reach_avoid_max"), table) is None
    assert "cannot write" in logged[0]


def test_default_directory_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "reach_ros"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert default_cache_dir() == Path(os.path.expanduser("~")) / ".cache" / "reach_ros"
