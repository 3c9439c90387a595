"""``reach_ros`` itself is the public API: the names a user needs, imported on first use."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import reach_ros


def test_importing_reach_ros_loads_no_heavy_dependency():
    code = ("import sys, reach_ros; "
            "print(sorted(m for m in ('numpy', 'rclpy', 'dask', 'numba', 'highspy', 'zarr') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("name", sorted(reach_ros.PUBLIC))
def test_each_public_name_is_its_home_module_object(name):
    home = importlib.import_module(reach_ros.PUBLIC[name])
    assert getattr(reach_ros, name) is getattr(home, name)
    assert name in reach_ros.__all__ and name in dir(reach_ros)


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'solve_everything'"):
        reach_ros.solve_everything  # noqa: B018


def test_the_readme_example_runs_from_the_public_api(tmp_path):
    from reach_ros import ValueTable, build_model, load_params_file, solve

    cfg = load_params_file("config/point_room.yaml").replace(horizon=5, default_horizon=5)
    table = solve(build_model(cfg), "reach_avoid_max")
    table.save(tmp_path / "ra.npz")
    again = ValueTable.load(tmp_path / "ra.npz")
    assert again.value_at([[2.0, 18.0]], 5)[0] == 1.0  # inside the target
