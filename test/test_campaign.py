"""The hardening campaign (issue 22): its oracle tells a doctored answer from the node's, its
counts add up, and a tiny run against a real node finds every answer right."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from ros_helpers import small_params, start_node, wait_ready

from reach_ros.experiments.campaign import (
    Run,
    Tally,
    check_batch,
    corrupt,
    run_campaign,
)
from reach_ros.experiments.campaign_check import Ask, Reference, Settings, expected, matches
from reach_ros.ros.spinner import SpinningNode


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Reference:
    return Reference(small_params(tmp_path_factory.mktemp("campaign_ref")))


def _settings(ref: Reference) -> Settings:
    return Settings(ref.config["default_horizon"], ref.config["threshold"])


def test_a_plan_off_by_one_ulp_in_one_pose_is_not_the_reference(reference):
    ask = Ask("plan", "reach_avoid_max", 5.5, 13.5, 20, 10**9)
    right = expected(ask, reference, _settings(reference))
    assert right[0] == "plan" and len(right[1]) > 2
    poses = list(right[1])
    x = poses[2][0]
    poses[2] = (math.nextafter(x, math.inf), *poses[2][1:])
    states = [(reference, _settings(reference))]
    assert matches(right, ask, states)
    assert not matches(("plan", tuple(poses)), ask, states)
    assert not matches(("plan", tuple(right[1][:-1])), ask, states)  # one pose short


def test_a_map_with_one_cell_changed_is_not_the_reference(reference):
    ask = Ask("query", "invariance_max", url="risk?horizon=7")
    right = expected(ask, reference, _settings(reference))
    kind, code, meta, data = right
    assert code == 0 and meta == (20, 20, 1.0, 0.0, 0.0)
    cells = bytearray(data)
    cells[137] = (cells[137] + 1) % 100
    states = [(reference, _settings(reference))]
    assert not matches((kind, code, meta, bytes(cells)), ask, states)
    assert not matches((kind, 255, 0, b""), ask, states)  # a failed answer is not right either


def test_a_storm_answer_is_right_when_it_is_one_of_the_states(reference):
    ask = Ask("safe_set", "reach_avoid_max")
    low = replace(_settings(reference), threshold=0.2)
    of_low = expected(ask, reference, low)
    assert of_low != expected(ask, reference, _settings(reference))
    assert not matches(of_low, ask, [(reference, _settings(reference))])
    assert matches(of_low, ask, [(reference, _settings(reference)), (reference, low)])


def test_a_chunked_reference_refuses_horizons_it_does_not_keep_and_rounds_down(tmp_path):
    ref = Reference(small_params(tmp_path), chunked=True, kept=[0, 3])
    s = _settings(ref)
    assert expected(Ask("query", "reach_avoid_max", url="risk?horizon=4"), ref, s)[1] == 1
    assert expected(Ask("query", "reach_avoid_max", url="risk?horizon=3"), ref, s)[1] == 0
    v = ref.values("reach_avoid_max", 3)
    assert v.dtype == np.float32
    assert np.all(v <= ref.tables["reach_avoid_max"].values_at(3))


def test_refused_requests_are_expected_as_their_defined_failures(reference):
    s = _settings(reference)
    assert expected(Ask("plan", "reach_avoid_max", math.nan, 3.0), reference, s) == ("plan", ())
    assert expected(Ask("plan", "reach_avoid_max", 5.5, 13.5, frame="odom"), reference,
                    s) == ("plan", ())
    # a deadline 1 ns short of 20 steps gives 19 steps (issue 22 item 10)
    short = expected(Ask("plan", "reach_avoid_max", 2.5, 2.5, 20, 10**9, 1), reference, s)
    assert short == expected(Ask("plan", "reach_avoid_max", 2.5, 2.5, 19, 10**9), reference, s)
    assert expected(Ask("query", "reach_avoid_max", url="../../etc/passwd"), reference,
                    s)[1] == 1
    assert expected(Ask("query", "reach_avoid_max", url="risk?horizon=1e308"), reference,
                    s)[1] == 3


def test_a_tally_counts_each_answer_once():
    tally = Tally()
    for ok in (True, True, False, None):
        tally.record(ok, "x")
    other = Tally()
    other.record(False, "y")
    tally.merge(other, "p: ")
    assert tally.summary() == {"checked": 4, "wrong": 2, "lost": 1,
                               "wrong_examples": ["x", "p: y"], "lost_examples": ["x"]}


@pytest.mark.parametrize("mode", ["truncate", "flip", "delete"])
def test_a_corrupted_file_differs_from_what_was_written(tmp_path, mode):
    path = tmp_path / "f.bin"
    data = bytes(range(256)) * 4
    path.write_bytes(data)
    corrupt(path, mode, np.random.default_rng(1))
    assert not path.exists() or path.read_bytes() != data


@pytest.mark.ros
def test_answers_of_a_node_serving_another_table_are_counted_wrong(tmp_path):
    """The whole path (DDS, answer, comparison) notices a node whose tables are not the
    reference's: the node's wall is the small room's, the reference's is moved."""
    proc = start_node(tmp_path)
    ros = SpinningNode("reach_campaign_test")
    try:
        wait_ready(proc)
        other = Reference(small_params(tmp_path, obstacles={"boxes": [11.0, 8.0, 12.0, 20.0]}))
        run = Run(True, 10.0, np.random.default_rng(0), tmp_path, ros)
        tally = check_batch(run, other, 40)
        assert tally.lost == 0 and tally.checked == 40 + 2  # 40 queries and 2 values topics
        assert tally.wrong > 0
        same = check_batch(run, Reference(small_params(tmp_path)), 40)
        assert same.summary() == {"checked": 42, "wrong": 0, "lost": 0}
    finally:
        ros.close()
        assert proc.stop() == 0, proc.log()


@pytest.mark.ros
def test_a_tiny_campaign_checks_every_answer_and_finds_none_wrong():
    summary = run_campaign(["a"], quick=True)
    a = summary["phases"]["a_clients"]
    levels = [a[f"clients_{n}"] for n in (1, 8, 32)]
    assert summary["totals"]["checked"] == sum(d["checked"] for d in levels)
    assert all(d["checked"] >= 120 for d in levels)
    assert summary["totals"]["wrong"] == 0 and summary["totals"]["lost"] == 0
    assert a["handler_errors"] == 0 and summary["main_exit_status"] == 0
