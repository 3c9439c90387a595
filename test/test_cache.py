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


# -- issue 11, item 2: no file can crash the loader --------------------------------------------
SMALL = {"problems": ["reach_avoid_max"], "horizon": 3, "default_horizon": 3,
         "grid.size": [4.0, 4.0], "system.num_actions": 3, "target.boxes": [0.0, 3.0, 1.0, 4.0]}


@pytest.fixture(scope="module")
def small():
    model = build_model(validate(SMALL))
    return model, solve(model, "reach_avoid_max")


def _expect(model):
    return dict(safe_mask=model.safe_mask, target_mask=model.target_mask,
                horizon=model.config["horizon"], n_actions=model.system.n_actions)


@pytest.mark.slow
def test_fuzzed_cache_files_never_escape_the_loader(small, tmp_path):
    """Thousands of single-byte mutations (every byte of the zip directory and headers,
    random bytes elsewhere): each loads as the original table or is refused; none raises."""
    model, table = small
    key = table_key(model, "reach_avoid_max")
    logged: list[str] = []
    store = TableCache(tmp_path / "c", log=logged.append)
    path = store.store("reach_avoid_max", key, table)
    good = path.read_bytes()
    rng = np.random.default_rng(0)
    positions = list(range(min(len(good), 300))) + list(range(max(0, len(good) - 400), len(good)))
    positions += rng.integers(0, len(good), 1300).tolist()
    refused = 0
    for pos in positions:
        raw = bytearray(good)
        raw[pos] = (raw[pos] + int(rng.integers(1, 256))) % 256
        path.write_bytes(bytes(raw))
        got = store.load("reach_avoid_max", key, **_expect(model))
        if got is None:
            refused += 1
            assert not path.exists()  # moved aside: a restart does not meet it again
        else:
            assert _equal(got, table) or np.array_equal(got.values, table.values)
    assert refused > len(positions) // 2 and len(logged) >= refused


@pytest.mark.parametrize("member, shape", [("values", (31, 100000, 100000)),
                                           ("policy", (2**40,)), ("safe_mask", (4, 5))])
def test_a_header_declaring_a_huge_or_wrong_shape_is_refused_before_allocating(
        small, tmp_path, member, shape):
    model, table = small
    key = table_key(model, "reach_avoid_max")
    logged: list[str] = []
    store = TableCache(tmp_path / "c", log=logged.append)
    path = store.store("reach_avoid_max", key, table)
    raw = path.read_bytes()
    real = repr(getattr(table, member).shape)
    fake = repr(shape)
    at = raw.index(f"'shape': {real}".encode(), raw.index(f"{member}.npy".encode()))
    # same header length: pad the dict with spaces (npy headers are space padded)
    header_end = raw.index(b"\n", at)
    old = raw[at:header_end]
    new = old.replace(real.encode(), fake.encode())
    new = new.rstrip(b" ")
    assert len(new) <= len(old), "the test's fake shape does not fit in the header"
    new = new + b" " * (len(old) - len(new))
    path.write_bytes(raw[:at] + new + raw[header_end:])
    assert store.load("reach_avoid_max", key, **_expect(model)) is None
    assert "defective" in logged[-1] and "moved it aside" in logged[-1]
    assert path.with_name(path.name + ".corrupt").exists() and not path.exists()


def test_a_restart_after_a_corrupt_file_recomputes_and_replaces_it(small, tmp_path):
    model, table = small
    key = table_key(model, "reach_avoid_max")
    store = TableCache(tmp_path / "c", log=lambda m: None)
    path = store.store("reach_avoid_max", key, table)
    path.write_bytes(b"PK\x03\x04" + b"\xff" * 100)
    for _ in range(3):  # every "restart" meets a miss, never an exception
        assert store.load("reach_avoid_max", key, **_expect(model)) is None
    store.store("reach_avoid_max", key, table)
    assert _equal(store.load("reach_avoid_max", key, **_expect(model)), table)


# -- item 7: bounded size, least recently used first; stale temporaries ----------------------
def _fake(store: TableCache, name: str, size: int, age: float) -> Path:
    store.directory.mkdir(parents=True, exist_ok=True)
    path = store.directory / name
    path.write_bytes(b"\0" * size)
    t = __import__("time").time() - age
    os.utime(path, (t, t))
    return path


def test_trim_evicts_least_recently_used_first_and_never_the_tables_in_use(small, tmp_path):
    model, table = small
    store = TableCache(tmp_path / "c", log=lambda m: None, max_bytes=10_000)
    old = _fake(store, f"reach_avoid_max-{'1' * 64}.npz", 4000, 300)
    mid = _fake(store, f"reach_avoid_max-{'2' * 64}.npz", 4000, 200)
    new = _fake(store, f"reach_avoid_max-{'3' * 64}.npz", 4000, 100)
    corrupt = _fake(store, f"reach_avoid_max-{'4' * 64}.npz.corrupt", 1000, 1)
    in_use = store.store("reach_avoid_max", table_key(model, "reach_avoid_max"), table)
    os.utime(in_use, (0, 0))  # the oldest of all, but in use
    # room for the table in use and one 4000-byte file (the table's size follows its metadata)
    store.max_bytes = in_use.stat().st_size + 4500
    evicted = store.trim(keep=[in_use])
    assert corrupt in evicted and old in evicted
    assert in_use.exists() and new.exists()
    assert sum(size for _, size, _ in store.files()) <= store.max_bytes or not mid.exists()
    # a cache hit makes a file recently used
    key = table_key(model, "reach_avoid_max")
    assert store.load("reach_avoid_max", key) is not None
    assert in_use.stat().st_mtime > new.stat().st_mtime


def test_distinct_maps_do_not_grow_the_cache_without_bound(small, tmp_path):
    model, table = small
    store = TableCache(tmp_path / "c", log=lambda m: None, max_bytes=3 * 4096)
    size = len(store.store("reach_avoid_max", table_key(model, "reach_avoid_max"),
                           table).read_bytes())
    for i in range(20):  # twenty "environments", each a new key
        meta = {**table.metadata, "config_hash": f"{i:064x}"}
        t = ValueTable(table.values, table.policy, table.actions, table.safe_mask,
                       table.target_mask, meta)
        kept = store.store("reach_avoid_max", f"{i:064x}", t)
        store.trim(keep=[kept])
        assert sum(s for _, s, _ in store.files()) <= max(3 * 4096, size)


def test_stale_temporaries_are_removed_at_start_up(tmp_path):
    store = TableCache(tmp_path / "c", log=lambda m: None, stale_after=600)
    dead = store.directory / ".staging-999999999"
    dead.mkdir(parents=True)
    (dead / f".reach_avoid_max-{'5' * 64}.npz.abc.tmp").write_bytes(b"\0" * 1000)
    mine = store.directory / f".staging-{os.getpid()}"  # left by a previous life of this pid
    mine.mkdir()
    alive = store.directory / f".staging-{os.getppid()}"  # a live writer: kept
    alive.mkdir()
    old_tmp = _fake(store, f".reach_avoid_max-{'6' * 64}.npz.q1.tmp", 100, 3600)
    fresh_tmp = _fake(store, f".reach_avoid_max-{'7' * 64}.npz.q2.tmp", 100, 1)
    removed = store.clean_stale()
    assert set(removed) == {dead, mine, old_tmp}
    assert alive.exists() and fresh_tmp.exists()
