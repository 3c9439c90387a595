"""Maps at the node: a malformed map file fails start-up (exit 2) and lifecycle configure
naming the field; a map that defines the grid is served on its extent; maps too costly to
inflate are refused from their estimate while the node keeps publishing; rotated origins are
refused; a map that leaves the target off the grid is reported in the log and /diagnostics."""

from __future__ import annotations

import array
import math
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap, SetMap
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from ros_helpers import (
    NODE,
    REPO,
    RosClient,
    small_params,
    start_node,
    wait_ready,
    write_params,
)

from reach_ros.experiments.node_process import SMALL

pytestmark = pytest.mark.ros
RISK = f"{NODE}/reach_avoid_max/get_risk_map"


def _malformed_map(tmp_path, yaml_text: str, pgm: bytes) -> dict:
    (tmp_path / "m.pgm").write_bytes(pgm)
    (tmp_path / "m.yaml").write_text(yaml_text)
    return {**small_params(tmp_path), "map": {"yaml_file": str(tmp_path / "m.yaml")}}


def test_a_malformed_map_file_fails_lifecycle_configure_saying_why(tmp_path):
    """(Runs before the module's node starts, with a client of its own.)"""
    ros = RosClient("reach_maps_lifecycle")
    params = _malformed_map(tmp_path, "image: m.pgm\nresolution: 1.0\norigin: [.nan, 0, 0]\n",
                            b"P5\n2 2\n255\n" + bytes(4))
    proc = start_node(tmp_path, params, name="bad", module="reach_ros.ros.lifecycle")
    try:
        proc.wait_for_log("unconfigured; waiting")
        req = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE))
        assert ros.call(ChangeState, f"{NODE}/change_state", req, timeout=60).success is False
        proc.wait_for_log(r"configure failed: .*m\.yaml: field 'origin'")
        state = ros.call(GetState, f"{NODE}/get_state", GetState.Request()).current_state.id
        assert state == State.PRIMARY_STATE_UNCONFIGURED
    finally:
        ros.close()
        assert proc.stop() == 0, proc.log()


@pytest.mark.parametrize("yaml_text, pgm, words", [
    ("image: m.pgm\nresolution: 1.0\norigin: ['a', 0, 0]\n", b"P5\n2 2\n255\n" + bytes(4),
     "field 'origin'"),
    ("image: m.pgm\nresolution: .inf\norigin: [0, 0, 0]\n", b"P5\n2 2\n255\n" + bytes(4),
     "field 'resolution'"),
    ("image: m.pgm\nresolution: 1.0\norigin: [0, 0, 0]\n", b"P2\n2 2\n255\n0 254\nabc 254\n",
     "field 'image'"),
])
def test_a_malformed_map_file_fails_start_up_with_exit_2_naming_the_field(tmp_path, yaml_text,
                                                                          pgm, words):
    params = write_params(tmp_path / "bad.yaml", _malformed_map(tmp_path, yaml_text, pgm))
    result = subprocess.run([sys.executable, "-m", "reach_ros.ros.node", "--ros-args",
                             "--params-file", str(params)], capture_output=True, text=True,
                            cwd=REPO, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "reach_node: error:" in result.stderr and words in result.stderr
    assert "Traceback" not in result.stderr


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    """A node on a 40 x 30 map at 0.5 m with its origin at (-2, 1), no grid.* parameters."""
    tmp = tmp_path_factory.mktemp("maps")
    img = np.full((30, 40), 254, np.uint8)
    img[10:, 20] = 0  # a wall (image rows from the top)
    (tmp / "site.pgm").write_bytes(b"P5\n40 30\n255\n" + img.tobytes())
    (tmp / "site.yaml").write_text(yaml.safe_dump(
        {"image": "site.pgm", "resolution": 0.5, "origin": [-2.0, 1.0, 0.0], "negate": 0,
         "occupied_thresh": 0.65, "free_thresh": 0.25}))
    params = {k: v for k, v in SMALL.items() if k not in ("grid", "obstacles", "target")}
    params.update({"cache_dir": str(tmp / "cache"), "diagnostics_period": 0.25,
                   "map": {"yaml_file": str(tmp / "site.yaml")},
                   "robot": {"radius": 0.5}, "target": {"boxes": [-2.0, 12.0, 0.0, 16.0]}})
    proc = start_node(tmp, params)
    wait_ready(proc)
    yield proc
    assert proc.stop() == 0, proc.log()


def _map_msg(width: int, height: int, resolution: float, origin=(0.0, 0.0),
             orientation=(0.0, 0.0, 0.0, 1.0), value: int = 0) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.frame_id = "map"
    msg.info.width, msg.info.height, msg.info.resolution = width, height, resolution
    msg.info.origin.position.x, msg.info.origin.position.y = origin
    q = msg.info.origin.orientation
    q.x, q.y, q.z, q.w = orientation
    msg.data = array.array("b", bytes([value]) * (width * height))
    return msg


def _status(msg: DiagnosticArray) -> DiagnosticStatus | None:
    return next((s for s in msg.status if s.hardware_id == NODE), None)


def test_a_map_without_grid_parameters_is_served_on_its_own_extent(node, ros):
    info = ros.call(GetMap, RISK, GetMap.Request()).map.info
    assert (info.width, info.height) == (40, 30)
    assert math.isclose(info.resolution, 0.5)
    assert (info.origin.position.x, info.origin.position.y) == (-2.0, 1.0)


def test_a_map_too_costly_to_inflate_is_refused_while_diagnostics_keep_coming(node, ros):
    """2000 x 2000 cells at 1 cm with a 0.5 m robot: over the inflation budget, refused from
    the estimate; the node's /diagnostics never pause while the map is checked."""
    stamps: list[float] = []
    lock = threading.Lock()

    def on_diag(msg: DiagnosticArray) -> None:
        if _status(msg) is not None:
            with lock:
                stamps.append(time.monotonic())

    sub = ros.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    try:
        ros.wait_until(lambda: len(stamps) >= 2, what="diagnostics")
        seen = node.count("set_map: refused")
        start = time.monotonic()
        res = ros.call(SetMap, f"{NODE}/set_map",
                       SetMap.Request(map=_map_msg(2000, 2000, 0.01)), timeout=60)
        done = time.monotonic()
        ros.wait_until(lambda: stamps and stamps[-1] > done, what="diagnostics after set_map")
    finally:
        ros.node.destroy_subscription(sub)
    assert res.success is False
    node.wait_for_log("set_map: refused: .*(row passes|max_cells|memory)", count=seen + 1)
    with lock:
        during = [t for t in stamps if t >= start - 1.0]
    gaps = np.diff(during)
    assert gaps.size and gaps.max() < 3.0, gaps


@pytest.mark.parametrize("orientation, words", [
    ((1.0, 0.0, 0.0, 0.0), "not a rotation about z"),  # a half turn about x: mirrored
    ((math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)), "not a rotation about z"),
    ((0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4)), "not a rotation about z"),
    ((0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)), "rotated by yaw"),
])
def test_set_map_refuses_an_origin_that_is_not_the_identity(node, ros, orientation, words):
    seen = node.count(f"set_map: refused: .*{words}")
    msg = _map_msg(40, 30, 0.5, origin=(-2.0, 1.0), orientation=orientation)
    assert ros.call(SetMap, f"{NODE}/set_map", SetMap.Request(map=msg)).success is False
    node.wait_for_log(f"set_map: refused: .*{words}", count=seen + 1)


def test_a_map_that_leaves_the_target_off_the_grid_is_a_loud_warning(node, ros):
    """The grid follows the new map; the target (in map coordinates) is then off it: the log
    and /diagnostics say so, and the next map that holds it clears the warning."""
    ready = node.count("tables ready: generation")
    # a run-time parameter change leaves the grid to the map
    threshold = ParameterMsg(name="threshold", value=Parameter("threshold", value=0.95)
                             .get_parameter_value())
    res = ros.call(SetParameters, f"{NODE}/set_parameters",
                   SetParameters.Request(parameters=[threshold]))
    assert res.results[0].successful
    far = _map_msg(20, 20, 1.0, origin=(100.0, 100.0))
    assert ros.call(SetMap, f"{NODE}/set_map", SetMap.Request(map=far)).success is True
    wait_ready(node, count=ready + 1)
    node.wait_for_log("target set is empty")
    status = _status(ros.wait_for_message(
        DiagnosticArray, "/diagnostics", qos=10,
        predicate=lambda m: (s := _status(m)) is not None and "target" in s.message))
    assert status.level == DiagnosticStatus.WARN
    assert any(kv.key == "environment_warnings" for kv in status.values)
    info = ros.call(GetMap, RISK, GetMap.Request()).map.info
    assert (info.width, info.origin.position.x) == (20, 100.0)
    back = _map_msg(40, 30, 0.5, origin=(-2.0, 1.0))
    assert ros.call(SetMap, f"{NODE}/set_map", SetMap.Request(map=back)).success is True
    wait_ready(node, count=ready + 2)
    ros.wait_for_message(DiagnosticArray, "/diagnostics", qos=10,
                         predicate=lambda m: (s := _status(m)) is not None
                         and s.level == DiagnosticStatus.OK)

