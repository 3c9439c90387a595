"""Run-time changes: threshold and default horizon republish without recomputing; set_map and
recompute rebuild the tables in the background while the old ones keep being served."""

from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetPlan, LoadMap, SetMap
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from ros_helpers import NODE, small_params, start_node, wait_ready
from std_msgs.msg import Float32MultiArray
from std_srvs.srv import Trigger

from reach_ros.config import flatten, validate
from reach_ros.core.grid import Grid
from reach_ros.mapio import OccupancyMap
from reach_ros.model import build_model, solve
from reach_ros.ros.convert import values_from_msg
from reach_ros.ros.layers import risk_percent, safe_set_mask

pytestmark = pytest.mark.ros
PROBLEM = "reach_avoid_max"


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("runtime")
    proc = start_node(tmp)
    wait_ready(proc)
    yield proc, tmp
    assert proc.stop() == 0, proc.log()


@pytest.fixture(scope="module")
def config(node):
    return validate(flatten(small_params(node[1])))


def _set(ros, **values) -> list:
    req = SetParameters.Request(parameters=[Parameter(k.replace("__", "."), value=v)
                                            .to_parameter_msg() for k, v in values.items()])
    return ros.call(SetParameters, f"{NODE}/set_parameters", req).results


def _grid_data(msg: OccupancyGrid) -> np.ndarray:
    return np.asarray(msg.data, np.int8).reshape(msg.info.height, msg.info.width)


def test_threshold_change_republishes_the_safe_set_without_recomputing(node, ros, config):
    proc, _ = node
    v = solve(build_model(config), PROBLEM).values_at(20)
    assert all(r.successful for r in _set(ros, threshold=0.99))
    mask = safe_set_mask(v, 0.99)
    assert not np.array_equal(mask, safe_set_mask(v, 0.9))
    msg = ros.wait_for_message(OccupancyGrid, f"{NODE}/{PROBLEM}/safe_set",
                               predicate=lambda m: np.array_equal(_grid_data(m), mask))
    assert msg.info.width == 20
    assert proc.count("tables ready") == 1
    # an integer for the double parameter is fine too (dynamic typing, validated)
    assert all(r.successful for r in _set(ros, threshold=1))
    ros.wait_for_message(OccupancyGrid, f"{NODE}/{PROBLEM}/safe_set",
                         predicate=lambda m: np.array_equal(_grid_data(m), safe_set_mask(v, 1.0)))
    assert all(r.successful for r in _set(ros, threshold=0.9))


def test_default_horizon_change_republishes_maps_and_values(node, ros, config):
    proc, _ = node
    table = solve(build_model(config), PROBLEM)
    assert all(r.successful for r in _set(ros, default_horizon=4, plan__step_period=0.5))
    risk = risk_percent(table.values_at(4))
    ros.wait_for_message(OccupancyGrid, f"{NODE}/{PROBLEM}/risk_map",
                         predicate=lambda m: np.array_equal(_grid_data(m), risk))
    msg = ros.wait_for_message(Float32MultiArray, f"{NODE}/{PROBLEM}/values",
                               predicate=lambda m: values_from_msg(m)[1] == 4)
    assert np.array_equal(values_from_msg(msg)[0], table.values_at(4).astype(np.float32))
    req = GetPlan.Request()
    req.start.pose.position.x, req.start.pose.position.y = 5.5, 13.5
    plan = ros.call(GetPlan, f"{NODE}/{PROBLEM}/get_plan", req).plan
    assert len(plan.poses) <= 5
    assert [p.header.stamp.nanosec for p in plan.poses[:2]] == [0, 500_000_000]
    assert proc.count("tables ready") == 1
    assert all(r.successful for r in _set(ros, default_horizon=20, plan__step_period=1.0,
                                          diagnostics_period=0.5))


def _wall_map() -> OccupancyMap:
    """The 20 x 20 room, free, with a new wall at x in [12, 13), y >= 4."""
    data = np.zeros((20, 20), np.int8)
    data[4:, 12] = 100
    return OccupancyMap(data, Grid((0.0, 0.0), (1.0, 1.0), (20, 20)))


def test_set_map_with_a_new_wall_changes_the_values_next_to_it(node, ros, config):
    proc, _ = node
    occ = _wall_map()
    msg = OccupancyGrid()
    msg.info.width, msg.info.height, msg.info.resolution = 20, 20, 1.0
    msg.info.origin.orientation.w = 1.0
    msg.data = occ.data.ravel().tolist()
    before = proc.count("tables ready")
    assert ros.call(SetMap, f"{NODE}/set_map", SetMap.Request(map=msg)).success
    # the service keeps answering (old tables, then new ones) while the worker recomputes
    req = GetPlan.Request()
    req.start.pose.position.x, req.start.pose.position.y = 5.5, 13.5
    for _ in range(20):
        assert ros.call(GetPlan, f"{NODE}/{PROBLEM}/get_plan", req).plan.poses
    proc.wait_for_log(r"tables ready: generation 2 \(set_map", count=1)
    assert proc.count("tables ready") == before + 1
    old = solve(build_model(config), PROBLEM).values_at(20)
    new = solve(build_model(config, occupancy=occ), PROBLEM).values_at(20)
    res = ros.call(LoadMap, f"{NODE}/{PROBLEM}/query_map", LoadMap.Request(map_url="risk"))
    assert np.array_equal(_grid_data(res.map), risk_percent(new))
    beside = np.s_[4:, 11]  # the column of cells just left of the new wall
    assert np.all(new[beside] < old[beside])
    assert np.all(_grid_data(res.map)[4:, 12] == 100)  # the wall itself is unsafe


def test_recompute_rebuilds_from_the_current_environment(node, ros, config):
    proc, _ = node
    res = ros.call(Trigger, f"{NODE}/recompute", Trigger.Request())
    assert res.success and "generation 3" in res.message
    text = proc.wait_for_log(r"tables ready: generation 3 \(recompute; "
                             r"reach_avoid_max computed, invariance_max computed\)")
    assert "generation 3" in text
    new = solve(build_model(config, occupancy=_wall_map()), PROBLEM).values_at(20)
    got = ros.call(LoadMap, f"{NODE}/{PROBLEM}/query_map", LoadMap.Request(map_url="risk"))
    assert np.array_equal(_grid_data(got.map), risk_percent(new))
