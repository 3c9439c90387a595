"""Environment sources: boxes in the parameters, a map_server map (YAML + PGM) and an
OccupancyGrid topic give the node the same safe set, and so the same tables."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap, GetPlan, LoadMap
from ros_helpers import (
    LATCHED,
    NAMESPACE,
    NODE,
    REPO,
    NodeProcess,
    RosClient,
    small_params,
    start_node,
    wait_ready,
)
from std_srvs.srv import Trigger

from reach_ros.config import flatten, load_params_file, validate
from reach_ros.core.grid import Grid
from reach_ros.mapio import OccupancyMap, load_map_yaml, write_map_yaml
from reach_ros.model import build_grid, build_model, build_regions, solve
from reach_ros.ros.layers import risk_percent
from reach_ros.ros.params import check_params_files

CONFIG = REPO / "config"


def _paper_room_occupancy() -> OccupancyMap:
    """The walls themselves (the map holds no footprint; the robot's radius inflates them)."""
    cfg = load_params_file(CONFIG / "paper_room.yaml").replace(**{"robot.radius": 0.0})
    grid = build_grid(cfg)
    safe, _ = build_regions(cfg)
    return OccupancyMap(np.where(safe.mask(grid), 0, 100).astype(np.int8), grid)


def test_shipped_map_is_exactly_the_paper_rooms_walls(tmp_path):
    occ = _paper_room_occupancy()
    write_map_yaml(tmp_path / "paper_room_map.yaml", occ)
    for name in ("paper_room_map.yaml", "paper_room_map.pgm"):
        assert (tmp_path / name).read_bytes() == (CONFIG / name).read_bytes(), name
    loaded = load_map_yaml(CONFIG / "paper_room_map.yaml")
    assert loaded.grid == occ.grid and np.array_equal(loaded.data, occ.data)


@pytest.mark.slow
def test_boxes_and_map_file_descriptions_give_the_same_tables():
    boxes = build_model(load_params_file(CONFIG / "paper_room.yaml"))
    mapped = build_model(load_params_file(CONFIG / "paper_room_mapfile.yaml"))
    assert np.array_equal(boxes.safe_mask, mapped.safe_mask)
    assert np.array_equal(boxes.target_mask, mapped.target_mask)
    for problem in boxes.config["problems"]:
        a, b = solve(boxes, problem), solve(mapped, problem)
        assert np.array_equal(a.values, b.values) and np.array_equal(a.policy, b.policy)


def test_map_file_path_resolves_from_any_directory_and_an_install(tmp_path, monkeypatch):
    install = tmp_path / "install" / "share" / "reach_ros" / "config"
    shutil.copytree(CONFIG, install)
    monkeypatch.chdir(tmp_path)
    expected = np.where(build_model(load_params_file(CONFIG / "paper_room.yaml")).safe_mask, 0, 100)
    for params in (CONFIG / "paper_room_mapfile.yaml", install / "paper_room_mapfile.yaml"):
        model = build_model(load_params_file(params))
        assert np.array_equal(np.where(model.safe_mask, 0, 100), expected)
        files = check_params_files(["reach_node", "--ros-args", "--params-file", str(params)])
        assert files.base_dir == params.parent.resolve() and files.source == str(params)


@pytest.mark.ros
def test_node_on_the_map_file_serves_the_boxes_tables(tmp_path):
    proc = NodeProcess(CONFIG / "paper_room_mapfile.yaml", tmp_path / "node.log", "-p",
                       f"cache_dir:={tmp_path / 'cache'}")
    ros = RosClient()
    try:
        text = wait_ready(proc)
        assert "environment: map file" in text
        boxes = build_model(load_params_file(CONFIG / "paper_room.yaml"))
        v = solve(boxes, "reach_avoid_max").values_at(100)
        got = ros.call(GetMap, f"{NODE}/reach_avoid_max/get_risk_map", GetMap.Request()).map
        risk = np.asarray(got.data, np.int8).reshape(50, 50)
        assert np.array_equal(risk, risk_percent(v))
        # the published map shows the inflated walls: the 1 m wall at y in [34, 35) covers
        # rows 33..35 once grown by the 0.5 m robot, and the outer ring is unsafe too
        assert np.all(risk[33:36, 1:30] == 100) and np.all(risk[:, 0] == 100)
        assert np.all(risk[~boxes.safe_mask] == 100)
    finally:
        ros.close()
        assert proc.stop() == 0, proc.log()


def _map_msg(occ: OccupancyMap) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.frame_id = "map"
    msg.info.width, msg.info.height = occ.grid.counts
    msg.info.resolution = occ.grid.resolution[0]
    msg.info.origin.position.x, msg.info.origin.position.y = occ.grid.origin
    msg.info.origin.orientation.w = 1.0
    msg.data = occ.data.ravel().tolist()
    return msg


@pytest.mark.ros
def test_node_takes_its_environment_from_a_map_topic(tmp_path):
    params = small_params(tmp_path)
    params["map"] = {"topic": "map"}  # relative: resolved in the node's namespace
    proc = start_node(tmp_path, params)
    ros = RosClient()
    try:
        proc.wait_for_log("waiting for the first map on map")
        req = GetPlan.Request()
        req.start.pose.position.x, req.start.pose.position.y = 5.5, 13.5
        assert ros.call(GetPlan, f"{NODE}/reach_avoid_max/get_plan", req).plan.poses == []
        refused = ros.call(Trigger, f"{NODE}/recompute", Trigger.Request())
        assert not refused.success and "waiting for map" in refused.message
        # a map at 0.5 m with its own origin: a wall column at x in [14, 15), y < 15
        data = np.zeros((44, 44), np.int8)
        data[:32, 30:32] = 100
        occ = OccupancyMap(data, Grid((-1.0, -1.0), (0.5, 0.5), (44, 44)))
        pub = ros.node.create_publisher(OccupancyGrid, f"{NAMESPACE}/map", LATCHED)
        pub.publish(_map_msg(occ))
        text = wait_ready(proc)
        assert "map topic map" in text
        expected = solve(build_model(validate(flatten(params)), occupancy=occ),
                         "reach_avoid_max").values_at(20)
        got = ros.call(LoadMap, f"{NODE}/reach_avoid_max/query_map",
                       LoadMap.Request(map_url="risk"))
        data_got = np.asarray(got.map.data, np.int8).reshape(20, 20)
        assert np.array_equal(data_got, risk_percent(expected))
        assert np.all(data_got[:14, 14] == 100) and np.all(data_got[:12, 8] == 100)
        # a newer map on the topic replaces the environment
        data[:] = 0
        pub.publish(_map_msg(occ))
        wait_ready(proc, count=2)
        got = ros.call(LoadMap, f"{NODE}/reach_avoid_max/query_map",
                       LoadMap.Request(map_url="risk"))
        assert not np.all(np.asarray(got.map.data, np.int8).reshape(20, 20)[:14, 14] == 100)
    finally:
        ros.close()
        assert proc.stop() == 0, proc.log()
