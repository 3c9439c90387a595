"""``reach_lifecycle_node``: the lifecycle transitions over DDS (lifecycle_msgs services), as
Nav2's lifecycle manager drives them; tables survive deactivate / activate."""

from __future__ import annotations

import pytest
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetPlan
from ros_helpers import NODE, RosClient, small_params, start_node

pytestmark = pytest.mark.ros
PLAN = f"{NODE}/reach_avoid_max/get_plan"


def _state(ros) -> int:
    return ros.call(GetState, f"{NODE}/get_state", GetState.Request()).current_state.id


def _change(ros, transition: int) -> bool:
    req = ChangeState.Request(transition=Transition(id=transition))
    return ros.call(ChangeState, f"{NODE}/change_state", req, timeout=60).success


def _served(ros, name: str = PLAN) -> bool:
    """Whether a server (not just a client, which the graph lists too) offers ``name``."""
    return ros.node.count_services(name) > 0


def _plan(ros) -> list:
    req = GetPlan.Request()
    req.start.pose.position.x, req.start.pose.position.y = 5.5, 13.5
    return ros.call(GetPlan, PLAN, req).plan.poses


def test_a_bad_map_file_fails_configure_and_the_node_stays_up(tmp_path):
    """(Runs first, with a client of its own: the module's node is not started yet.)"""
    ros = RosClient("reach_managed_bad")
    params = small_params(tmp_path, map={"yaml_file": str(tmp_path / "missing.yaml")})
    proc = start_node(tmp_path, params, name="bad", module="reach_ros.ros.lifecycle")
    try:
        proc.wait_for_log("unconfigured; waiting")
        assert _change(ros, Transition.TRANSITION_CONFIGURE) is False
        proc.wait_for_log("configure failed: .*missing.yaml")
        assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    finally:
        ros.close()
        assert proc.stop() == 0, proc.log()


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("managed")
    proc = start_node(tmp, module="reach_ros.ros.lifecycle")
    proc.wait_for_log("unconfigured; waiting")
    yield proc
    assert proc.stop() == 0, proc.log()


def test_transitions_configure_activate_deactivate_cleanup_shutdown(node, ros):
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    assert not _served(ros) and "tables ready" not in node.log()

    assert _change(ros, Transition.TRANSITION_CONFIGURE)
    assert _state(ros) == State.PRIMARY_STATE_INACTIVE
    node.wait_for_log(r"tables ready: generation 1 \(start-up; reach_avoid_max computed")
    assert not _served(ros)  # inactive: nothing served yet

    assert _change(ros, Transition.TRANSITION_ACTIVATE)
    assert _state(ros) == State.PRIMARY_STATE_ACTIVE
    assert len(_plan(ros)) >= 2
    grid = ros.wait_for_message(OccupancyGrid, f"{NODE}/reach_avoid_max/risk_map")
    assert grid.info.width == 20

    assert _change(ros, Transition.TRANSITION_DEACTIVATE)
    assert _state(ros) == State.PRIMARY_STATE_INACTIVE
    ros.wait_until(lambda: not _served(ros), what="get_plan to disappear")

    assert _change(ros, Transition.TRANSITION_ACTIVATE)  # the tables survived
    assert len(_plan(ros)) >= 2
    assert node.count("tables ready") == 1 and "cache" not in node.log().split("tables ready")[1]

    assert _change(ros, Transition.TRANSITION_DEACTIVATE)
    assert _change(ros, Transition.TRANSITION_CLEANUP)
    assert _state(ros) == State.PRIMARY_STATE_UNCONFIGURED
    assert _change(ros, Transition.TRANSITION_CONFIGURE)  # the disk cache serves the rebuild
    node.wait_for_log(r"tables ready: generation 1 \(start-up; reach_avoid_max cache, "
                      r"invariance_max cache\)")
    assert _change(ros, Transition.TRANSITION_ACTIVATE)
    assert len(_plan(ros)) >= 2

    assert _change(ros, Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert _state(ros) == State.PRIMARY_STATE_FINALIZED
