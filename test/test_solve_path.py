"""One solve path: the in-memory solve and the blocked DP take their problem instance (crop,
kernel on the box, cut masks, horizon) from :func:`reach_ros.model.problem_instance`."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.config import load_params_file
from reach_ros.core.solvers.dp import solve_dp
from reach_ros.core.solvers.instance import ProblemInstance
from reach_ros.large import solve_chunked
from reach_ros.model import build_model, problem_crop, problem_instance, solve


@pytest.fixture(scope="module")
def room():
    # the paper's room at 2 m cells, the safe set its upper-left part: reach-avoid is cropped
    cfg = load_params_file("config/paper_room.yaml").replace(
        **{"grid.resolution": 2.0, "safe_set.boxes": [0.0, 20.0, 30.0, 50.0]})
    return build_model(cfg)


def test_instance_checks_its_problem_masks_and_horizon(room):
    safe, target = room.safe_mask, room.target_mask
    inst = ProblemInstance.of("reach_avoid_max", room.kernel, safe, target, 5)
    assert inst.grid == room.grid and inst.horizon == 5 and inst.problem.name == "reach_avoid_max"
    assert np.array_equal(inst.sets()[0], target)  # reach-avoid: V_N = 1_T (core/problems.py)
    with pytest.raises(ValueError, match="safe_mask has shape"):
        ProblemInstance.of("reach_avoid_max", room.kernel, safe[:-1], target, 5)
    with pytest.raises(ValueError):
        ProblemInstance.of("reach_avoid_max", room.kernel, safe, target, -1)
    with pytest.raises(ValueError):
        ProblemInstance.of("reach_somewhere", room.kernel, safe, target, 5)


def test_the_instance_is_the_problems_crop_with_the_kernel_on_the_box(room):
    box = problem_crop(room, "reach_avoid_max")
    assert box is not None and box.grid.n_cells < room.grid.n_cells
    inst, crop = problem_instance(room, "reach_avoid_max", 5)
    assert crop == box and inst.grid == box.grid and inst.kernel.grid == box.grid
    assert np.array_equal(inst.safe_mask, box.cut(room.safe_mask))
    whole, none = problem_instance(room, "reach_avoid_max", 5, crop=False)
    assert none is None and whole.kernel is room.kernel


def test_in_memory_and_blocked_solves_of_one_instance_agree(room, tmp_path):
    n = 6
    inst, box = problem_instance(room, "reach_avoid_max", n)
    boxed = solve_dp(inst)
    direct = box.embed(boxed, inst.problem, room.safe_mask, room.target_mask)
    table = solve(room, "reach_avoid_max", n)
    assert np.array_equal(table.values, direct.values)
    assert np.array_equal(table.policy, direct.policy)
    chunked = solve_chunked(room, "reach_avoid_max", tmp_path / "t.zarr", horizon=n, block=8,
                            chunk=16, value_dtype="float64", workers=1)
    assert np.array_equal(chunked.values_at(n), table.values_at(n))
    assert np.array_equal(chunked.policy_at(n), table.policy_at(n))
