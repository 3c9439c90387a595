"""Monte-Carlo rollouts of the continuous robot under the served policy land on V_0."""

import numpy as np
import pytest

from reach_ros.config import load_params_file
from reach_ros.core.simulate import rollout, wilson_interval
from reach_ros.model import build_model, solve

#: The gridded value assumes every state of a cell behaves like its centre; the continuous
#: robot does not, and with 1 m cells and 3 m steps the grid is optimistic by up to about 0.05
#: (measured: 0.015-0.046 at 20 steps). The rollout must land within CI + this tolerance.
DISCRETISATION_TOLERANCE = 0.07


@pytest.fixture(scope="module")
def paper_room(repo_root):
    cfg = load_params_file(repo_root / "config" / "paper_room.yaml")
    cfg = cfg.replace(**{"kernel.method": "quadrature"})
    model = build_model(cfg)
    return model, solve(model, "reach_avoid_max", horizon=20)


@pytest.mark.slow
def test_rollouts_of_the_continuous_system_match_the_reach_avoid_value(paper_room):
    model, table = paper_room
    starts = np.array([[25.5, 25.5], [5.5, 5.5], [45.5, 45.5], [10.5, 30.5], [16.5, 2.5],
                       [30.5, 40.5], [40.5, 10.5], [2.5, 36.5]])
    result = rollout(table, model.system, starts, n_rollouts=2000, seed=11,
                     safe_region=model.safe_region, target_region=model.target_region, z=3.0)
    v0 = table.value_at(starts, table.horizon)
    assert np.ptp(v0) > 0.5  # the starts cover easy and hard cases
    low = result.ci_low - DISCRETISATION_TOLERANCE
    high = result.ci_high + DISCRETISATION_TOLERANCE
    assert np.all((v0 >= low) & (v0 <= high)), np.c_[v0, result.success_rate]


@pytest.mark.slow
def test_a_bad_policy_does_much_worse_than_the_served_one(paper_room):
    model, table = paper_room
    worst = solve(model, "reach_avoid_min", horizon=20)
    start = np.array([[25.5, 25.5]])
    good = rollout(table, model.system, start, 2000, seed=2, safe_region=model.safe_region,
                   target_region=model.target_region)
    bad = rollout(worst, model.system, start, 2000, seed=2, safe_region=model.safe_region,
                  target_region=model.target_region)
    served = table.value_at(start, 20)[0]  # 0.70 under the whole-cell rule
    se = np.sqrt(served * (1 - served) / 2000)
    assert good.success_rate[0] >= served - 3 * se
    assert good.success_rate[0] > 0.6 > 0.2 > bad.success_rate[0]


def test_wilson_interval_contains_the_estimate_and_shrinks_with_n():
    lo, hi = wilson_interval(np.array([50]), 100)
    lo2, hi2 = wilson_interval(np.array([500]), 1000)
    assert lo[0] < 0.5 < hi[0] and hi2[0] - lo2[0] < hi[0] - lo[0]
