"""reach_ros.client against a running node: each helper equals the table it reports on."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ros_helpers import NODE, small_params, start_node, wait_ready

from reach_ros.client import ReachClient, ReachClientError
from reach_ros.config import flatten, validate
from reach_ros.model import build_model, solve
from reach_ros.ros.plan import Planner

pytestmark = pytest.mark.ros
H = 20


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("client")
    proc = start_node(tmp)
    wait_ready(proc)
    yield proc, tmp
    assert proc.stop() == 0, proc.log()


@pytest.fixture(scope="module")
def model(node):
    return build_model(validate(flatten(small_params(node[1]))))


@pytest.fixture(scope="module")
def table(model):
    return solve(model, "reach_avoid_max")


@pytest.fixture(scope="module")
def client(node):
    with ReachClient(node_name=NODE) as c:  # problem: the node's first
        yield c


def test_problem_defaults_to_the_first_and_unknown_ones_are_refused(node, client):
    assert client.problem == "reach_avoid_max"
    with pytest.raises(ReachClientError, match="unknown problem 'reach_min'"):
        ReachClient("reach_min", node_name=NODE)


def test_probability_reads_the_values_topic(client, table):
    for x, y in [(5.5, 13.5), (15.2, 2.7), (1.0, 18.0), (8.5, 3.0)]:
        expected = float(table.value_at(np.array([[x, y]]), H)[0])
        assert client.probability(x, y) == pytest.approx(expected, abs=1e-7)
        assert client.probability(x, y, horizon=H) == pytest.approx(expected, abs=1e-7)
    assert client.probability(-3.0, 5.0) == 0.0  # off the grid
    with pytest.raises(ValueError, match="horizon 20, not 7"):
        client.probability(5.5, 13.5, horizon=7)
    with pytest.raises(ValueError, match="not finite"):
        client.probability(math.nan, 1.0)


def test_action_and_plan_go_through_get_plan(client, table, model):
    planner = Planner(table, model.system, yaw_actions=True)
    for x, y, h in [(5.5, 13.5, None), (6.5, 14.2, 5), (15.2, 2.7, 12), (5.5, 13.5, 0)]:
        horizon = H if h is None else h
        expected = planner.plan(x, y, horizon)
        plan = client.plan(x, y, h)
        assert np.allclose(plan.points, [(px, py) for px, py, _ in expected])
        assert np.allclose(plan.stamps, np.arange(len(expected)))
        a = int(table.action_index_at(np.array([[x, y]]), horizon)[0]) if horizon else -1
        action = client.action(x, y, h)
        if a < 0:
            assert action is None and plan.action is None
        else:
            assert action == pytest.approx(table.actions[a, 0], abs=1e-9)
    with pytest.raises(ReachClientError, match="no plan"):
        client.plan(8.5, 5.5)  # inside the wall
    with pytest.raises(ReachClientError, match="no plan"):
        client.action(5.5, 13.5, horizon=21)  # above N


def test_safe_set_goes_through_query_map(client, table):
    for p, h in [(0.9, 20), (0.5, 3), (None, None)]:
        safe = client.safe_set(p, h)
        expected = table.level_set(0.9 if p is None else p, H if h is None else h)
        assert np.array_equal(safe.mask, expected) and safe.frame_id == "map"
        ii, jj = np.nonzero(expected)
        assert safe.contains(jj[0] + 0.5, ii[0] + 0.5)
        assert not safe.contains(-1.0, 0.0)
    with pytest.raises(ReachClientError, match="bad arguments"):
        client.safe_set(1.5)
    with pytest.raises(ReachClientError, match="bad arguments"):
        client.safe_set(0.5, horizon=99)


def test_missing_node_is_reported(node):
    with pytest.raises(ReachClientError, match="not available"):
        ReachClient(node_name="/nobody/reach_node", timeout=1.0)
