"""reach_shield over DDS: one shield node on the coarse unicycle room (module-scoped), a client
that publishes poses and commands, and the closed loop with the simulator node."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from ros_helpers import NAMESPACE, REPO, TIMEOUT, NodeProcess  # noqa: E402
from shield_ros import SHIELD, Robot, fresh_pose, shield_params  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def params_file(tmp_path_factory):
    return shield_params(tmp_path_factory.mktemp("shield"))


@pytest.fixture(scope="module")
def node(params_file):
    proc = NodeProcess(params_file, params_file.parent / "shield.log",
                       module="reach_ros.ros.shield_node")
    proc.wait_for_log(r"shield ready", timeout=240)
    yield proc
    assert proc.stop() == 0


@pytest.fixture(scope="module")
def robot(ros):
    r = Robot(ros)
    ros.wait_until(lambda: ros.node.count_subscribers(f"{NAMESPACE}/cmd_vel_in") > 0,
                   what="the shield's subscription")
    ros.wait_until(lambda: ros.node.count_subscribers(f"{NAMESPACE}/amcl_pose") > 0,
                   what="the shield's pose subscription")
    return r


def test_a_command_into_a_wall_is_replaced_and_a_free_one_passes(robot):
    # facing the wall x in [20, 50] x y in [17, 18] from 1 m below it: full speed ahead
    # would hit it within the episode; turning away is admissible
    fresh_pose(robot, 30.5, 15.5, math.pi / 2)
    time.sleep(0.6)  # the next step
    robot.pose(30.5, 15.5, math.pi / 2)
    out = robot.command(0.5, 0.0)
    state = robot.state_after(lambda s: s["last"] and s["last"]["v"] == out.linear.x
                              and s["last"]["omega"] == out.angular.z)
    assert state["ready"] and state["value"] is not None
    assert state["last"]["kind"] in ("modified", "passed")
    assert state["last"]["q_sent"] >= state["budget"] - 1e-9


def test_a_nan_command_gets_zero_velocity_and_the_reason(robot):
    fresh_pose(robot, 10.5, 25.5, 0.0)
    out = robot.command(math.nan, 0.0)
    assert (out.linear.x, out.angular.z) == (0.0, 0.0)
    state = robot.state_after(lambda s: s["last"] and "not finite" in s["last"]["reason"])
    assert state["last"]["kind"] == "stopped"
    out = robot.command(1e308, 0.0)
    assert (out.linear.x, out.angular.z) == (0.0, 0.0)


@pytest.mark.parametrize("pose, why", [
    (dict(x=10.5, y=25.5, yaw=0.0, frame="odom"), "frame"),
    (dict(x=10.5, y=25.5, yaw=0.0, age=5.0), "old"),
    (dict(x=10.5, y=25.5, yaw=0.0, age=-5.0), "future"),
    (dict(x=10.5, y=25.5, yaw=0.0, qz=0.5, qw=0.5), "unit quaternion"),
    (dict(x=math.inf, y=25.5, yaw=0.0), "not finite"),
    (dict(x=80.0, y=25.5, yaw=0.0), "off the table"),
])
def test_an_unusable_pose_stops_the_robot(robot, pose, why):
    robot.pose(**pose)
    deadline = time.monotonic() + TIMEOUT
    while time.monotonic() < deadline:
        out = robot.command(0.25, 0.0)
        last = robot.states[-1]["last"] if robot.states else None
        if out.linear.x == 0.0 and last and why in last["reason"]:
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"no stop for {why}: {robot.states[-1]}")
    assert out.angular.z == 0.0


def _set(ros, name, value):
    req = SetParameters.Request()
    pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value)) \
        if isinstance(value, float) else \
        ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=int(value))
    req.parameters = [Parameter(name=name, value=pv)]
    return ros.call(SetParameters, f"{SHIELD}/set_parameters", req).results[0]


def test_threshold_and_horizon_change_at_run_time(ros, robot):
    assert _set(ros, "shield.threshold", 0.6).successful
    assert _set(ros, "shield.horizon", 20).successful
    robot.state_after(lambda s: s["threshold"] == 0.6 and s["horizon"] == 20)
    bad = _set(ros, "shield.threshold", 1.5)
    assert not bad.successful and "shield.threshold" in bad.reason
    bad = _set(ros, "shield.horizon", 41)
    assert not bad.successful and "at most horizon" in bad.reason
    assert _set(ros, "shield.threshold", 0.8).successful
    assert _set(ros, "shield.horizon", 40).successful
    table = _set(ros, "threshold", 0.5)  # the schema's: run time for reach_node, not here
    assert not table.successful and "fixed while configured" in table.reason


def test_a_burst_of_bad_commands_leaves_the_shield_serving(node, robot):
    for k in range(3000):
        robot.command(math.nan if k % 2 else 1e308, 0.0, wait=False)
    fresh_pose(robot, 10.5, 25.5, 0.0)
    out = robot.command(0.25, 0.0)
    assert math.isfinite(out.linear.x)
    assert node.proc.poll() is None
    # bounded logs: the throttled warnings, not one line per command
    assert node.count(r"zero velocity") < 100


#: the closed loop: the greedy driver from 2 m below the long wall, heading for (30.5, 30)
#: straight through it; episodes of H steps, the shield's budget rule with p and H
LOOP_START, LOOP_GOAL, LOOP_P, LOOP_H, LOOP_EPISODES = (30.5, 14.5, 1.5708), (30.5, 30.0), \
    0.9, 20, 10
LOOP_TOPICS = ("-r", "cmd_vel_in:=loop_cmd_in", "-r", "cmd_vel_out:=loop_cmd_out", "-r",
               "amcl_pose:=loop_pose")


def _start_sim(params_file, name, *remaps) -> subprocess.Popen:
    """Start the simulator node in lockstep (its own /clock), its output in ``<name>.log``."""
    with open(params_file.parent / f"{name}.log", "wb") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "reach_ros.ros.shield_sim", str(params_file), "--lockstep",
             "--episodes", str(LOOP_EPISODES), "--steps", str(LOOP_H), "--command-rate", "2",
             "--seed", "3", "--start", *map(str, LOOP_START), "--goal", *map(str, LOOP_GOAL),
             "--ros-args", "-r", f"__ns:={NAMESPACE}", "-r", f"__node:={name}", *remaps],
            stdout=out, stderr=subprocess.STDOUT, cwd=REPO)


def _sim_episodes(params_file, name, sim: subprocess.Popen):
    """The episodes' JSON lines of a simulator run, once it has ended."""
    try:
        sim.wait(timeout=180)
    finally:
        if sim.poll() is None:
            sim.kill()
    text = (params_file.parent / f"{name}.log").read_text()
    assert sim.returncode == 0, text
    episodes = [json.loads(line) for line in text.splitlines() if line.startswith("{")]
    assert len(episodes) == LOOP_EPISODES, text
    return episodes


def test_the_closed_loop_keeps_the_promise_over_dds(node, params_file, robot):
    """The real nodes over DDS: a second shield on the simulator's clock (use_sim_time), the
    simulator node driving the greedy driver into the wall. The start is admitted (V at the
    pose >= p, read from the module's shield), so the promise is P(no collision in H steps)
    >= b_0 = p: the success rate must reach p - 3 sampling errors. The same check fails for
    the same driver without the shield (the driver's commands straight to the robot)."""
    fresh_pose(robot, *LOOP_START)
    state = robot.state_after(lambda s: s.get("pose") and s["value"] is not None and
                              abs(s["pose"][1] - LOOP_START[1]) < 1e-6)
    assert state["value"] >= LOOP_P  # V_40 >= p, and V_H >= V_40 for invariance: admitted
    # the run without the shield at the same time, on topics (and a clock) of its own
    bare_sim = _start_sim(params_file, "sim_bare", "-r", "cmd_vel_in:=bare_cmd", "-r",
                          "cmd_vel_out:=bare_cmd", "-r", "amcl_pose:=bare_pose", "-r",
                          "/clock:=bare_clock")
    shield = NodeProcess(params_file, params_file.parent / "loop_shield.log", "-p",
                         "use_sim_time:=true", "-p", f"shield.horizon:={LOOP_H}", "-p",
                         f"shield.threshold:={LOOP_P}", "-r", "__node:=reach_shield_loop",
                         *LOOP_TOPICS, module="reach_ros.ros.shield_node")
    try:
        shield.wait_for_log(r"shield ready", timeout=120)
        shielded = _sim_episodes(params_file, "sim_shielded",
                                 _start_sim(params_file, "sim_shielded", *LOOP_TOPICS))
    finally:
        assert shield.stop() == 0, shield.log()
        bare = _sim_episodes(params_file, "sim_bare", bare_sim)
    bound = LOOP_P - 3 * math.sqrt(LOOP_P * (1 - LOOP_P) / LOOP_EPISODES)
    rate = sum(not e["collided"] for e in shielded) / LOOP_EPISODES
    assert rate >= bound, shielded
    assert not any(e["missed"] for e in shielded), shielded  # every command was answered
    assert sum(e["changed"] for e in shielded) > 0, shielded  # the shield intervened
    bare_rate = sum(not e["collided"] for e in bare) / LOOP_EPISODES
    assert bare_rate < bound, bare
