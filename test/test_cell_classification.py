"""The gridded safe set's rule (docs/design.md, "Footprint"): under swept semantics a cell is
safe only if all of it is collision-free; the paper's landing semantics keep its centre rule."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.config import load_params_file
from reach_ros.core.regions import Box, Planar
from reach_ros.experiments.common import paper_params_file
from reach_ros.experiments.unicycle_truth import Geometry
from reach_ros.model import build_grid, build_regions, gridded_safe_set


def _safe_cells(cfg):
    grid = build_grid(cfg)
    safe, _ = build_regions(cfg, None, grid)
    return grid, safe, gridded_safe_set(safe, grid, cfg["safety.path"])


def _points_in_safe_cells(grid, mask, per_cell: int, rng) -> np.ndarray:
    planar = grid.planar()
    flat = mask.reshape(-1, planar.n_cells).any(axis=0) if mask.ndim == 3 else mask.ravel()
    j, i = np.unravel_index(np.flatnonzero(flat), planar.shape)
    corner = np.asarray(planar.origin) + np.stack([i, j], axis=1) * np.asarray(planar.resolution)
    u = rng.uniform(0.0, 1.0, (len(corner), per_cell, 2))
    return (corner[:, None] + u * np.asarray(planar.resolution)).reshape(-1, 2)


@pytest.mark.parametrize("file, changes", [
    ("unicycle_room.yaml", {"grid.resolution": 1.0, "grid.yaw_bins": 16}),
    ("unicycle_room.yaml", {"grid.resolution": 0.75, "grid.yaw_bins": 8}),
    ("paper_room.yaml", {}),
    ("paper_room.yaml", {"grid.resolution": 0.7}),
])
def test_no_start_in_a_safe_cell_is_in_collision(file, changes):
    cfg = load_params_file(paper_params_file(file)).replace(**changes)
    grid, _, mask = _safe_cells(cfg)
    assert mask.any()
    points = _points_in_safe_cells(grid, mask, 200, np.random.default_rng(0))
    free = Geometry.from_config(cfg).free(points)
    assert free.all(), f"{int((~free).sum())} start points of safe cells collide"


def test_coarse_unicycle_drops_the_cells_an_inflated_wall_cuts():
    cfg = load_params_file(paper_params_file("unicycle_room.yaml")).replace(
        **{"grid.resolution": 1.0, "grid.yaw_bins": 16})
    grid, safe, mask = _safe_cells(cfg)
    assert mask[0].sum() == 2094 and safe.mask(grid)[0].sum() == 2430
    assert (mask == mask[:1]).all()  # the same (x, y) cells in every yaw bin
    # the cell [33, 34] below the wall y in [34, 35]: its centre is 0.5 m away, its top 0
    assert not mask[0, 33, 5] and mask[0, 32, 5]


def test_shipped_grids_classify_alike_under_both_rules():
    """Walls on whole metres and 0.25 m cells with r = 0.25 m: inflated walls on cell edges."""
    cfg = load_params_file(paper_params_file("unicycle_room.yaml")).replace(
        **{"grid.yaw_bins": 1})
    grid, safe, mask = _safe_cells(cfg)
    np.testing.assert_array_equal(mask, safe.mask(grid))


def test_paper_semantics_keep_the_centre_rule():
    cfg = load_params_file(paper_params_file("paper_room.yaml"))
    served_grid, served_safe, served = _safe_cells(cfg)
    _, paper_safe, paper = _safe_cells(cfg.with_paper_semantics())
    np.testing.assert_array_equal(paper, paper_safe.mask(served_grid))
    assert served.sum() == 2094 and served_safe.mask(served_grid).sum() == 2100
    assert not (served & ~served_safe.mask(served_grid)).any()


def test_planar_regions_classify_on_the_cells_xy_extent():
    cfg = load_params_file(paper_params_file("unicycle_room.yaml")).replace(
        **{"grid.resolution": 1.0, "grid.yaw_bins": 4})
    grid = build_grid(cfg)
    mask = gridded_safe_set(Planar(Box((0.5, 0.0), (3.0, 2.0))), grid, "swept")
    assert mask.shape == grid.shape
    assert mask[:, :2, 1:3].all() and not mask[:, :, 0].any() and not mask[:, 2:, :].any()


def test_whole_cell_map_inflation_is_the_square_to_square_distance():
    from reach_ros.core.grid import Grid
    from reach_ros.core.regions import OccupancyRegion

    rng = np.random.default_rng(4)
    rows, cols, res_y, res_x, radius = 9, 11, 0.2, 0.3, 0.45
    occ = np.where(rng.uniform(size=(rows, cols)) < 0.08, 100, 0).astype(np.int8)
    region = OccupancyRegion(occ, Grid((0.0, 0.0), (res_x, res_y), (cols, rows)), 50.0)
    kept = region.inflated(radius, whole_cells=True).free.reshape(rows, cols)
    blocked_cells = np.argwhere(occ >= 50)
    expected = np.ones((rows, cols), bool)
    for i in range(rows):
        for j in range(cols):
            # the outside of the map is blocked: the gap to the array's edge
            edge = min(i * res_y, (rows - 1 - i) * res_y, j * res_x, (cols - 1 - j) * res_x)
            gaps = [np.hypot(max(abs(i - a) - 1, 0) * res_y, max(abs(j - b) - 1, 0) * res_x)
                    for a, b in blocked_cells]
            expected[i, j] = edge >= radius and min(gaps, default=np.inf) >= radius
    np.testing.assert_array_equal(kept, expected)
    centre_rule = region.inflated(radius).free.reshape(rows, cols)
    assert (centre_rule & ~kept).any() and not (kept & ~centre_rule).any()
