"""Chunked tables on disk: lazy lookups, float32 rounded down, checksums (issue 13, item 1)."""

from __future__ import annotations

import errno

import numpy as np
import pytest

from reach_ros.core.chunked import (
    FLOAT32_TOLERANCE,
    ChunkedTable,
    ChunkedTableWriter,
    TableStoreError,
    round_down_float32,
    write_chunked,
)
from reach_ros.core.tables import TableFormatError
from reach_ros.experiments.common import paper_config
from reach_ros.model import build_model, solve


@pytest.fixture(scope="module")
def table():
    model = build_model(paper_config().replace(**{
        "grid.resolution": 2.0, "horizon": 12, "default_horizon": 6, "kernel.samples": 300}))
    return solve(model, "reach_avoid_max")


def test_float32_values_are_rounded_down_within_one_ulp():
    v = np.random.default_rng(1).random(100_000)
    v[:3] = (0.0, 1.0, 1.0 - 1e-17)
    v32 = round_down_float32(v)
    assert v32.dtype == np.float32
    diff = v - v32.astype(float)
    assert diff.min() >= 0.0 and diff.max() <= FLOAT32_TOLERANCE
    assert v32[0] == 0.0 and v32[1] == 1.0


def test_lookups_of_a_chunked_table_equal_the_in_memory_table(table, tmp_path):
    lazy = ChunkedTable(write_chunked(table, tmp_path / "t.zarr", chunk=7))
    rng = np.random.default_rng(2)
    pts = rng.uniform(-5.0, 55.0, (500, 2))  # some off the grid
    for h in (0, 1, 6, table.horizon):
        ref = table.values_at(h)
        got = lazy.values_at(h)
        assert np.all(got <= ref) and np.all(ref - got <= FLOAT32_TOLERANCE)
        np.testing.assert_allclose(lazy.value_at(pts, h), table.value_at(pts, h),
                                   atol=FLOAT32_TOLERANCE, rtol=0)
        np.testing.assert_array_equal(lazy.level_set(0.5, h), got >= 0.5)
    for h in (1, 6, table.horizon):
        np.testing.assert_array_equal(lazy.policy_at(h), table.policy_at(h))
        np.testing.assert_array_equal(lazy.action_index_at(pts, h),
                                      table.action_index_at(pts, h))
    assert lazy.summary()["grid_shape"] == table.summary()["grid_shape"]
    np.testing.assert_array_equal(lazy.safe_mask, table.safe_mask)
    np.testing.assert_array_equal(lazy.actions, table.actions)
    assert lazy.metadata["config_hash"] == table.metadata["config_hash"]


def test_float64_chunked_table_holds_the_exact_values(table, tmp_path):
    lazy = ChunkedTable(write_chunked(table, tmp_path / "t.zarr", value_dtype="float64"))
    np.testing.assert_array_equal(lazy.values_at(3), table.values_at(3))


def test_only_the_requested_horizons_are_kept_with_the_full_policy(table, tmp_path):
    lazy = ChunkedTable(write_chunked(table, tmp_path / "t.zarr", keep_horizons=[6]))
    assert lazy.kept_horizons == [6, table.horizon]
    with pytest.raises(ValueError, match=r"kept horizons: \[6, 12\]"):
        lazy.values_at(3)
    np.testing.assert_array_equal(lazy.policy_at(3), table.policy_at(3))
    assert lazy.summary()["horizon"] == table.horizon


def _chunk_files(path):
    return sorted(p for p in (path / "values" / "c").rglob("*") if p.is_file())


@pytest.mark.parametrize("damage", ["flip", "delete"])
def test_a_corrupt_or_missing_chunk_is_detected_not_served(table, tmp_path, damage):
    path = write_chunked(table, tmp_path / "t.zarr", chunk=8)
    victim = _chunk_files(path)[0]  # values[0] (stage 0 = the full horizon), its first chunk
    row, col = (int(part) for part in victim.parts[-2:])  # chunks of all-zero values are absent
    index = row * -(-table.grid.shape[1] // 8) + col
    if damage == "flip":
        data = bytearray(victim.read_bytes())
        data[len(data) // 2] ^= 0xFF
        victim.write_bytes(bytes(data))
    else:
        victim.unlink()
    lazy = ChunkedTable(path)
    with pytest.raises(TableFormatError, match=rf"chunk {index} of values\[0\]"):
        lazy.values_at(table.horizon)
    with pytest.raises(TableFormatError):
        ChunkedTable(path).verify()


def test_an_unpublished_store_is_not_a_table(table, tmp_path):
    writer = ChunkedTableWriter(tmp_path / "t.zarr", table.grid, table.horizon, table.actions,
                                table.safe_mask, table.target_mask, table.metadata)
    writer.write_values(table.horizon, table.values[table.horizon])
    with pytest.raises(TableStoreError, match="stages never written"):
        writer.publish()
    assert not (tmp_path / "t.zarr").exists() and list(tmp_path.iterdir()) == []
    with pytest.raises(TableFormatError, match="not a readable chunked table"):
        ChunkedTable(tmp_path / "t.zarr")


def test_a_store_path_that_is_not_writable_is_named(table, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(TableStoreError, match=str(blocker)):
        write_chunked(table, blocker / "t.zarr")


def test_a_full_disk_keeps_the_last_good_table(table, tmp_path, monkeypatch):
    path = write_chunked(table, tmp_path / "t.zarr", keep_horizons=[1])
    import zarr

    def full(self, key, value):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(zarr.Array, "__setitem__", full)
    with pytest.raises(TableStoreError, match="No space left"):
        write_chunked(table, path)
    monkeypatch.undo()
    assert ChunkedTable(path).kept_horizons == [1, table.horizon]
    assert [p.name for p in tmp_path.iterdir()] == ["t.zarr"]


def test_kept_horizons_must_hold_the_default_horizon():
    from reach_ros.config import ConfigError, validate

    assert validate({"horizon": 10, "default_horizon": 4,
                     "table.keep_horizons": [4]})["table.keep_horizons"] == [4]
    with pytest.raises(ConfigError, match="table.keep_horizons.*default_horizon"):
        validate({"horizon": 10, "default_horizon": 4, "table.keep_horizons": [5]})
    with pytest.raises(ConfigError, match="table.keep_horizons"):
        validate({"horizon": 10, "default_horizon": 10, "table.keep_horizons": [11]})
