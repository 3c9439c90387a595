"""Issue 11 over DDS: no request silences the node, parameters cannot be deleted, bursts are
answered, bad requests cost bounded log, size limits, signals, messages that say what is wrong.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap, GetPlan, LoadMap, SetMap
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter
from ros_helpers import (
    NAMESPACE,
    NODE,
    REPO,
    occupancy_grid_msg,
    small_params,
    start_node,
    wait_ready,
    write_params,
)

pytestmark = pytest.mark.ros
PLAN = f"{NODE}/reach_avoid_max/get_plan"
QUERY = f"{NODE}/reach_avoid_max/query_map"


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    """The small room on 0.5 m cells (where 1e308 used to overflow), a small max_cells."""
    tmp = tmp_path_factory.mktemp("hardening")
    params = small_params(tmp, max_cells=10_000)
    params["grid"] = {**params["grid"], "resolution": 0.5}
    proc = start_node(tmp, params)
    wait_ready(proc)
    yield proc
    assert proc.stop() == 0, proc.log()


def _plan_req(x: float, y: float, start_s: int = 0, goal_s: int = 0) -> GetPlan.Request:
    req = GetPlan.Request()
    req.start.pose.position.x, req.start.pose.position.y = x, y
    req.start.header.stamp.sec, req.goal.header.stamp.sec = start_s, goal_s
    return req


def _serving(ros) -> bool:
    plan_ok = len(ros.call(GetPlan, PLAN, _plan_req(5.25, 13.25), timeout=10).plan.poses) >= 2
    res = ros.call(LoadMap, QUERY, LoadMap.Request(map_url="risk"), timeout=10)
    grid = ros.call(GetMap, f"{NODE}/reach_avoid_max/get_risk_map", GetMap.Request(), timeout=10)
    return plan_ok and res.result == 0 and grid.map.info.width == 40


def _diagnostics(ros) -> DiagnosticStatus:
    msg = ros.wait_for_message(DiagnosticArray, "/diagnostics", qos=10,
                               predicate=lambda m: any(s.hardware_id == NODE for s in m.status))
    return next(s for s in msg.status if s.hardware_id == NODE)


# -- 1 --------------------------------------------------------------------------------------
@pytest.mark.parametrize("x, y", [(1e308, 5.0), (5.0, -1e308), (1.7976931348623157e308, 1e308)])
def test_a_huge_coordinate_gets_an_empty_plan_and_the_services_keep_answering(node, ros, x, y):
    seen = node.count("get_plan: .*off the grid")
    plan = ros.call(GetPlan, PLAN, _plan_req(x, y), timeout=10).plan
    assert plan.poses == [] and plan.header.frame_id == "map"
    node.wait_for_log("get_plan: .*off the grid", count=seen + 1)
    assert _serving(ros)
    status = _diagnostics(ros)
    assert status.level == DiagnosticStatus.OK
    assert dict((v.key, v.value) for v in status.values)["handler_errors"] == "0"
    assert "OverflowError" not in node.log()


# -- 3 --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["threshold", "default_horizon", "plan.step_period",
                                  "diagnostics_period", "horizon"])
def test_parameters_cannot_be_deleted(node, ros, name):
    before = ros.call(GetParameters, f"{NODE}/get_parameters",
                      GetParameters.Request(names=[name])).values[0]
    msg = ParameterMsg(name=name)
    msg.value.type = ParameterType.PARAMETER_NOT_SET  # what `ros2 param delete` sends
    res = ros.call(SetParameters, f"{NODE}/set_parameters",
                   SetParameters.Request(parameters=[msg])).results[0]
    assert res.successful is False
    assert "cannot be undeclared" in res.reason or "read-only" in res.reason
    after = ros.call(GetParameters, f"{NODE}/get_parameters",
                     GetParameters.Request(names=[name])).values[0]
    assert after == before
    if name == "threshold":  # later sets still work
        ok = ros.call(SetParameters, f"{NODE}/set_parameters", SetParameters.Request(
            parameters=[Parameter("threshold", value=0.8).to_parameter_msg()])).results[0]
        assert ok.successful
        ros.call(SetParameters, f"{NODE}/set_parameters", SetParameters.Request(
            parameters=[Parameter("threshold", value=0.9).to_parameter_msg()]))


# -- 4 --------------------------------------------------------------------------------------
def test_a_burst_of_32_simultaneous_clients_is_answered(node, ros):
    """32 requests sent back to back by 32 separate clients (the default request history of
    10 lost about a third of them); all are answered. The clients keep a deep response
    history too (with rclpy's default of 10 the loss moves to the client side: docs/node.md,
    measured by reach_ros/experiments/node_burst.py, as are the numbers at 128)."""
    import threading

    from reach_ros.ros.server import service_qos

    clients = [ros.node.create_client(GetPlan, PLAN, qos_profile=service_qos(1000))
               for _ in range(32)]
    try:
        for client in clients:
            assert client.wait_for_service(timeout_sec=30)
        done = threading.Semaphore(0)
        futures = []
        for client in clients:
            future = client.call_async(_plan_req(5.25, 13.25))
            future.add_done_callback(lambda _: done.release())
            futures.append(future)
        answered = sum(done.acquire(timeout=30) for _ in futures)
        assert answered == 32
        assert all(len(f.result().plan.poses) >= 2 for f in futures)
    finally:
        for client in clients:
            ros.node.destroy_client(client)


# -- 5 --------------------------------------------------------------------------------------
def test_a_flood_of_huge_bad_requests_costs_bounded_log(node, ros):
    url = "safe_set?p=" + "9" * 100_000
    size = node.log_path.stat().st_size
    for _ in range(40):
        res = ros.call(LoadMap, QUERY, LoadMap.Request(map_url=url))
        assert res.result == LoadMap.Response.RESULT_INVALID_MAP_METADATA
    node.wait_for_log("p must be a number")
    assert _serving(ros)
    grown = node.log_path.stat().st_size - size
    assert grown < 20_000, f"{grown} bytes of log for 40 requests"  # was 200 kB per request
    lines = node.log()[size:].splitlines()
    assert max(len(line) for line in lines) < 1000


# -- 6 --------------------------------------------------------------------------------------
def test_set_map_above_max_cells_is_refused_before_it_is_converted(node, ros):
    seen = node.count("set_map: refused: .*max_cells")
    msg = occupancy_grid_msg(200, 200, [0] * 40_000)  # 40 000 cells > max_cells = 10 000
    assert ros.call(SetMap, f"{NODE}/set_map", SetMap.Request(map=msg)).success is False
    node.wait_for_log(r"set_map: refused: .*200 x 200 = 40,000 cells .*max_cells = 10,000",
                      count=seen + 1)
    assert _serving(ros)
    assert "generation 2" not in node.log()


def test_set_map_with_an_all_zero_origin_quaternion_is_refused(node, ros):
    msg = occupancy_grid_msg(20, 20, [0] * 400)
    msg.info.origin.orientation.w = 0.0
    assert ros.call(SetMap, f"{NODE}/set_map", SetMap.Request(map=msg)).success is False
    node.wait_for_log("set_map: refused: .*not a unit quaternion")


def test_a_parameters_file_with_tiny_cells_fails_start_up_with_the_estimate(tmp_path):
    params = small_params(tmp_path)
    params["grid"] = {**params["grid"], "resolution": 0.0001}
    path = write_params(tmp_path / "tiny.yaml", params)
    result = subprocess.run([sys.executable, "-m", "reach_ros.ros.node", "--ros-args",
                             "--params-file", str(path)], capture_output=True, text=True,
                            cwd=REPO, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "grid.resolution" in result.stderr and "200000 x 200000" in result.stderr
    assert "GiB" in result.stderr and "MemoryError" not in result.stderr


# -- 8 --------------------------------------------------------------------------------------
def test_node_wide_query_with_a_problem_but_no_layer_says_so(node, ros):
    res = ros.call(LoadMap, f"{NODE}/query_map", LoadMap.Request(map_url="reach_avoid_max"))
    assert res.result == LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
    text = node.wait_for_log("names problem 'reach_avoid_max' but no layer")
    assert "unknown problem 'reach_avoid_max'" not in text


def test_a_deadline_past_int32_seconds_gets_an_empty_plan(node, ros):
    plan = ros.call(GetPlan, PLAN, _plan_req(5.25, 13.25, start_s=2**31 - 3)).plan
    assert plan.poses == []
    node.wait_for_log("largest Time stamp")
    assert _serving(ros)


def _wait_until_caught(pid: int, sig: int, timeout: float = 30.0) -> None:
    """Poll /proc until process ``pid`` has a handler for ``sig`` (the SigCgt mask)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with open(f"/proc/{pid}/status") as f:
            caught = next(int(line.split()[1], 16) for line in f if line.startswith("SigCgt"))
        if caught >> (sig - 1) & 1:
            return
        time.sleep(0.001)
    raise AssertionError(f"process {pid} never installed a handler for {sig}")


def _entry(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "reach_ros.ros.entry", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO,
                            env={**os.environ, "RCUTILS_COLORIZED_OUTPUT": "0"})


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_importing_exits_zero_without_a_traceback(tmp_path, sig):
    path = write_params(tmp_path / "p.yaml", small_params(tmp_path))
    proc = _entry("--ros-args", "-r", f"__ns:={NAMESPACE}", "--params-file", str(path))
    # as soon as the entry point handles SIGTERM (Python itself does not): from then on, the
    # imports of numpy, scipy and rclpy (about half a second) are still to come
    _wait_until_caught(proc.pid, signal.SIGTERM)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err.decode()
    assert b"Traceback" not in err


def test_double_sigint_during_a_compute_exits_zero_quietly(tmp_path):
    params = small_params(tmp_path, horizon=400, default_horizon=400,
                          problems=["reach_avoid_max"])
    params["grid"] = {"origin": [0, 0], "size": [20, 20], "resolution": 0.1}
    proc = start_node(tmp_path, params)
    proc.wait_for_log("computing reach_avoid_max")
    proc.proc.send_signal(signal.SIGINT)
    proc.wait_for_log("shutting down")
    proc.proc.send_signal(signal.SIGINT)
    assert proc.stop(timeout=60) == 0
    log = proc.log()
    assert "Traceback" not in log
    assert "Failed to publish log message to rosout" not in log
    assert "tables ready" not in log


# -- 12 -------------------------------------------------------------------------------------
def test_the_shipped_config_works_under_another_node_name(tmp_path, ros):
    from nav_msgs.srv import GetMap as _GetMap

    env = {**os.environ, "RCUTILS_COLORIZED_OUTPUT": "0", "XDG_CACHE_HOME": str(tmp_path)}
    log = open(tmp_path / "reach2.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "reach_ros.ros.node", "--ros-args", "-r",
                             f"__ns:={NAMESPACE}", "-r", "__node:=reach2", "--params-file",
                             "config/paper_room.yaml"], stdout=log, stderr=subprocess.STDOUT,
                            cwd=REPO, env=env)
    try:
        grid = ros.wait_for_message(OccupancyGrid, f"{NAMESPACE}/reach2/reach_avoid_max/"
                                    "risk_map", timeout=120)
        assert grid.header.frame_id == "map" and grid.info.width == 50
        served = ros.call(_GetMap, f"{NAMESPACE}/reach2/reach_avoid_max/get_risk_map",
                          _GetMap.Request(), timeout=60).map
        assert served.info.width == 50
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 0
        log.close()
    assert "tables ready" in (tmp_path / "reach2.log").read_text()


def test_a_file_without_a_section_for_the_renamed_node_names_the_section(tmp_path):
    path = write_params(tmp_path / "old.yaml", small_params(tmp_path), node="reach_node")
    result = subprocess.run([sys.executable, "-m", "reach_ros.ros.node", "--ros-args", "-r",
                             "__node:=reach2", "--params-file", str(path)],
                            capture_output=True, text=True, cwd=REPO, timeout=60)
    assert result.returncode == 2
    assert "no section for node 'reach2'" in result.stderr
    assert "parameter '" not in result.stderr and "'/**:'" in result.stderr


# -- 13 -------------------------------------------------------------------------------------
def test_start_up_time_is_measured_from_the_node_not_from_the_process(tmp_path):
    """The node is exec-ed by a shell that first sleeps 3 s (as a bootstrap would): the
    logged time since start excludes that sleep (it is at most the process age minus 3 s)."""
    path = write_params(tmp_path / "p.yaml", small_params(tmp_path))
    log_path = tmp_path / "late.log"
    with open(log_path, "wb") as log:
        cmd = (f"sleep 3; exec {sys.executable} -m reach_ros.ros.entry --ros-args -r "
               f"__ns:={NAMESPACE} --params-file {path}")
        proc = subprocess.Popen(["bash", "-c", cmd], stdout=log, stderr=subprocess.STDOUT,
                                cwd=REPO, env={**os.environ, "RCUTILS_COLORIZED_OUTPUT": "0"})
        try:
            start = time.monotonic()
            while "tables ready" not in log_path.read_text():
                assert proc.poll() is None and time.monotonic() - start < 60
                time.sleep(0.05)
            age = time.monotonic() - start  # the process is at least this old
        finally:
            proc.send_signal(signal.SIGINT)
            assert proc.wait(60) == 0
    text = log_path.read_text()
    logged = float(re.search(r"([0-9.]+) s after reach_node started", text).group(1))
    assert logged <= age - 3.0 + 0.5
