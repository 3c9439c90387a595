"""Grid layout (OccupancyGrid conventions) and regions evaluated on cell centres."""

import numpy as np
import pytest

from reach_ros.core.grid import Grid
from reach_ros.core.regions import Box, Everything, Nothing, OccupancyRegion, Polygon


def test_flat_cell_index_is_row_major_like_occupancy_grid_data():
    grid = Grid((-1.0, 2.0), (0.5, 0.5), (4, 3))  # width 4 (x), height 3 (y)
    assert grid.shape == (3, 4)
    # cell (row i = 2, column j = 1) covers [ox + j h, ...) x [oy + i h, ...)
    point = np.array([[-1.0 + 1 * 0.5 + 0.1, 2.0 + 2 * 0.5 + 0.1]])
    assert grid.cell_index(point)[0] == 2 * 4 + 1


def test_centres_are_in_flat_order():
    grid = Grid((0.0, 0.0), (1.0, 2.0), (5, 3))
    centres = grid.centres()
    assert centres.shape == (15, 2)
    np.testing.assert_array_equal(grid.cell_index(centres), np.arange(15))
    np.testing.assert_allclose(centres[1], [1.5, 1.0])
    np.testing.assert_allclose(centres[5], [0.5, 3.0])


def test_points_off_the_grid_or_not_finite_have_no_cell():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (3, 3))
    pts = np.array([[3.0, 0.5], [-1e-9, 0.5], [0.5, np.nan], [np.inf, 1.0], [2.999, 2.999]])
    np.testing.assert_array_equal(grid.cell_index(pts), [-1, -1, -1, -1, 8])


def test_grid_rejects_non_positive_resolution():
    with pytest.raises(ValueError, match="resolution"):
        Grid((0.0, 0.0), (0.0, 1.0), (2, 2))


def test_box_is_half_open_and_set_algebra_combines_masks():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (4, 4))
    room = Box((0.0, 0.0), (4.0, 4.0))
    wall = Box((1.0, 0.0), (2.0, 3.0))
    safe = (room - wall).mask(grid)
    assert safe.sum() == 16 - 3
    assert not safe[0, 1] and not safe[2, 1] and safe[3, 1]
    assert (room | wall).mask(grid).all()
    assert (~room).mask(grid).sum() == 0
    assert Everything().mask(grid).all() and not Nothing().mask(grid).any()


def test_polygon_contains_its_interior_only():
    tri = Polygon(((0.0, 0.0), (4.0, 0.0), (0.0, 4.0)))
    inside = tri.contains(np.array([[0.5, 0.5], [1.0, 2.0], [3.0, 3.0], [-0.1, 1.0]]))
    np.testing.assert_array_equal(inside, [True, True, False, False])


def test_occupancy_region_treats_unknown_and_occupied_as_unsafe():
    grid = Grid((0.0, 0.0), (1.0, 1.0), (3, 2))
    occ = np.array([[0, 49, 50], [-1, 100, 10]])
    free = OccupancyRegion(occ, grid, free_threshold=50).mask(grid)
    np.testing.assert_array_equal(free, [[True, True, False], [False, False, True]])
