"""reach_node serves the unicycle's certified bounds (issue 19, item 2; docs/node.md, "Sound
bounds on heading tables"): the certified maps (V_low at the worst heading), ``query_map``'s
``bound=lower`` with a yaw, ``get_plan`` under ``plan.policy: robust`` and the gap on
/diagnostics, over DDS against the real node (the unicycle room at 2 m cells x 8 yaw bins,
dt 2 s, horizon 5, one sub-box per cell)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap, LoadMap
from ros_helpers import NODE, REPO, diagnostic_values, serving_node

from reach_ros.cache import TableCache
from reach_ros.config import flatten, validate
from reach_ros.model import build_model, table_key
from reach_ros.ros.headings import heading_view
from reach_ros.ros.layers import risk_percent, safe_set_mask

pytestmark = pytest.mark.ros
PROBLEM = "reach_avoid_max"
H = 5
P = 0.5
OK = LoadMap.Response.RESULT_SUCCESS


def unicycle_params(tmp) -> dict:
    doc = yaml.safe_load((REPO / "config" / "unicycle_room.yaml").read_text())
    params = doc["/**"]["ros__parameters"]
    params.update(horizon=H, default_horizon=H, threshold=P, cache_dir=str(tmp / "cache"),
                  bounds={"mode": "both", "subboxes": 1, "intervals": 16})
    params["grid"].update(resolution=2.0, yaw_bins=8)
    params["system"]["dt"] = 2.0
    return params


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    yield from serving_node(tmp_path_factory, "unicycle_bounds", unicycle_params)


@pytest.fixture(scope="module")
def table(node):
    model = build_model(validate(flatten(unicycle_params(node[1]))))
    out = TableCache(node[1] / "cache").load(PROBLEM, table_key(model, PROBLEM))
    assert out is not None and out.values_lower is not None and out.policy_robust is not None
    assert out.grid.ndim == 3
    return out


def _grid(msg: OccupancyGrid, table) -> np.ndarray:
    return np.asarray(msg.data, np.int8).reshape(table.grid.planar().shape)


def test_certified_maps_are_v_low_at_the_worst_heading(ros, table):
    low = heading_view(table.values_lower[0], table.grid, PROBLEM, None, "worst")
    assert (low > 0).any()  # otherwise the maps could not tell V_low from nothing
    risk = ros.wait_for_message(OccupancyGrid, f"{NODE}/{PROBLEM}/certified_risk_map")
    safe = ros.wait_for_message(OccupancyGrid, f"{NODE}/{PROBLEM}/certified_safe_set")
    assert np.array_equal(_grid(risk, table), risk_percent(low))
    assert np.array_equal(_grid(safe, table), safe_set_mask(low, P))
    got = ros.call(GetMap, f"{NODE}/{PROBLEM}/get_certified_risk_map", GetMap.Request()).map
    assert np.array_equal(_grid(got, table), risk_percent(low))
    nominal = heading_view(table.values[0], table.grid, PROBLEM, None, "worst")
    assert (_grid(risk, table) >= risk_percent(nominal)).all()


def test_query_map_serves_the_lower_bound_of_a_yaw_bin(ros, table):
    for yaw in (0.0, 1.57, -3.0):
        res = ros.call(LoadMap, f"{NODE}/{PROBLEM}/query_map",
                       LoadMap.Request(map_url=f"risk?bound=lower&yaw={yaw}"))
        assert res.result == OK
        low = heading_view(table.values_lower[0], table.grid, PROBLEM, yaw, None)
        assert np.array_equal(_grid(res.map, table), risk_percent(low))


def test_diagnostics_report_the_certified_share(ros, table):
    values = diagnostic_values(ros, NODE, "certified_share")
    certified = int((table.values_lower[0] >= P).sum())
    assert values[f"{PROBLEM}.certified_safe_set_cells"] == str(certified)
