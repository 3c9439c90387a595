"""ValueTable persistence, validation, lookups and level sets."""

import json
import zipfile

import numpy as np
import pytest

from reach_ros.core.grid import Grid
from reach_ros.core.kernels import quadrature_kernel
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.solvers.instance import ProblemInstance
from reach_ros.core.systems import HeadingRobot
from reach_ros.core.tables import TABLE_KEYS, TableFormatError, ValueTable
from reach_ros.frames import interface_actions


@pytest.fixture(scope="module")
def table():
    grid = Grid((10.0, -5.0), (1.0, 1.0), (16, 12))
    robot = HeadingRobot()
    kernel = quadrature_kernel(robot, grid)
    safe = np.ones(grid.shape, bool)
    target = np.zeros(grid.shape, bool)
    target[-3:, :3] = True
    return solve_dp(ProblemInstance.of("reach_avoid_max", kernel, safe, target, 8),
                    actions=interface_actions(robot)[0], metadata={"note": "test"})


def test_save_and_load_round_trip_with_exactly_the_documented_keys(table, tmp_path):
    path = table.save(tmp_path / "t.npz")
    with np.load(path) as data:
        assert sorted(data.files) == sorted(TABLE_KEYS)
        meta = json.loads(str(data["metadata"]))
    assert meta["problem"] == "reach_avoid_max" and meta["horizon"] == 8
    assert meta["grid"] == table.grid.to_dict() and meta["note"] == "test"
    back = ValueTable.load(path)
    np.testing.assert_array_equal(back.values, table.values)
    np.testing.assert_array_equal(back.policy, table.policy)
    np.testing.assert_array_equal(back.actions, table.actions)
    assert back.metadata == meta
    assert not list(tmp_path.glob(".*tmp"))  # the atomic write leaves no temporary file


def test_truncated_or_foreign_files_are_rejected(table, tmp_path):
    path = table.save(tmp_path / "t.npz")
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(TableFormatError, match="cut.npz"):
        ValueTable.load(tmp_path / "cut.npz")
    np.savez(tmp_path / "other.npz", values=table.values)
    with pytest.raises(TableFormatError, match="keys"):
        ValueTable.load(tmp_path / "other.npz")
    with pytest.raises(TableFormatError):
        ValueTable.load(tmp_path / "missing.npz")


def test_inconsistent_contents_are_rejected(table, tmp_path):
    bad = dict(values=table.values, policy=table.policy[:-1], actions=table.actions,
               safe_mask=table.safe_mask, target_mask=table.target_mask,
               metadata=np.array(json.dumps(table.metadata)))
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(TableFormatError, match="policy shape"):
        ValueTable.load(tmp_path / "bad.npz")
    bad["policy"] = table.policy
    bad["values"] = table.values * 2
    np.savez(tmp_path / "bad2.npz", **bad)
    with pytest.raises(TableFormatError, match=r"outside \[0, 1\]"):
        ValueTable.load(tmp_path / "bad2.npz")
    bad["values"] = table.values
    bad["metadata"] = np.array("{not json")
    np.savez(tmp_path / "bad3.npz", **bad)
    with pytest.raises(TableFormatError, match="JSON"):
        ValueTable.load(tmp_path / "bad3.npz")
    with zipfile.ZipFile(tmp_path / "bad3.npz") as z:
        assert "metadata.npy" in z.namelist()


def test_lookup_at_continuous_points_uses_the_containing_cell(table):
    grid = table.grid
    centres = grid.centres()
    for h in (0, 3, 8):
        flat = table.values_at(h).reshape(-1)
        np.testing.assert_array_equal(table.value_at(centres + 0.49, h), flat)
        np.testing.assert_array_equal(table.value_at(centres - 0.49, h), flat)
    assert table.value_at(np.array([[0.0, 0.0]]), 4)[0] == 0.0  # off the grid
    assert table.action_index_at(np.array([[np.nan, 0.0]]), 4)[0] == -1
    np.testing.assert_array_equal(table.values_at(8), table.values[0])
    with pytest.raises(ValueError, match="horizon"):
        table.values_at(9)
    with pytest.raises(ValueError, match="horizon"):
        table.policy_at(0)


def test_level_set_is_the_superlevel_set_of_the_values(table):
    omega = table.level_set(0.9, 8)
    np.testing.assert_array_equal(omega, table.values[0] >= 0.9)
    assert table.level_set(0.0, 8).all()
    with pytest.raises(ValueError, match="threshold"):
        table.level_set(1.5, 8)
