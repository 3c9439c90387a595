"""Solving on the continue set's box gives the table of the whole grid (issue 12, item 7)."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.core.grid import Grid
from reach_ros.core.solvers.crop import crop_to_continue_set
from reach_ros.experiments.bench_maps import bordered_map, map_config
from reach_ros.model import build_model, problem_crop, solve


@pytest.fixture(scope="module")
def occupancy():
    """120 x 120 cells of 0.05 m, of which a 36 x 36 room is known; the rest is unknown."""
    return bordered_map(120, 36)


@pytest.mark.slow
@pytest.mark.parametrize("path", ["landing", "swept"])
@pytest.mark.parametrize("method", ["dp", "lp", "lp-joint", "rbf"])
def test_cropped_solve_has_the_values_and_policies_of_the_whole_grid(occupancy, path, method):
    changes = {"horizon": 4 if method == "lp-joint" else 8, "kernel.samples": 200,
               "rbf.centres": [6, 6], "rbf.epsilon": 2.0, "rbf.states": 150,
               "rbf.noise_samples": 4, "rbf.inputs": 18}
    model = build_model(map_config(occupancy, path, **changes), occupancy)
    # one arithmetic for both: a CSR mat-vec gives the same sums on any box (an FFT's
    # round-off depends on its size and can decide between exactly tied actions)
    (model.kernel.landing if path == "swept" else model.kernel).backend = "sparse"
    box = problem_crop(model, "reach_avoid_max")
    assert box is not None and box.grid.n_cells < model.grid.n_cells / 4
    whole = solve(model, "reach_avoid_max", method=method, crop=False)
    cropped = solve(model, "reach_avoid_max", method=method)
    assert cropped.values.shape == whole.values.shape
    np.testing.assert_allclose(cropped.values, whole.values, atol=1e-12, rtol=0)
    np.testing.assert_array_equal(cropped.policy, whole.policy)
    assert cropped.metadata["grid"] == whole.metadata["grid"]
    assert cropped.metadata["crop"]["counts"] == list(box.grid.counts)


def test_no_crop_where_the_continue_set_spans_the_grid(occupancy):
    model = build_model(map_config(occupancy, "landing", problems=["reach_max"]), occupancy)
    assert problem_crop(model, "reach_max") is None  # reach: every non-target cell continues


def test_crop_box_is_the_bounding_box_grown_by_the_reach_and_clipped_to_the_grid():
    grid = Grid((1.0, 2.0), (0.5, 0.5), (20, 10))  # 10 rows, 20 columns
    cont = np.zeros(grid.shape, bool)
    cont[4:6, 1:8] = True
    box = crop_to_continue_set(grid, cont, 2)
    assert box.start == (0, 2) and box.grid.counts == (10, 6)
    assert box.grid.origin == (1.0, 3.0)
    assert np.array_equal(box.cut(cont), cont[2:8, 0:10])
    assert crop_to_continue_set(grid, np.zeros(grid.shape, bool), 2) is None
