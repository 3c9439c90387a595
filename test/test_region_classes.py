"""The conservative cell classification on the product structure of (x, y, yaw) grids gives
the very booleans of the per-cell classification (``reach_ros.core.regions.cell_classes``)."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.core.grid import Grid, heading_grid
from reach_ros.core.regions import (
    Box,
    Everything,
    HeadingWindow,
    Nothing,
    OccupancyRegion,
    Planar,
    Polygon,
    _cell_boxes,
    _classes,
    cell_classes,
    erode,
    inflate,
)

PLANAR = Grid((0.1, -0.3), (0.37, 0.29), (23, 19))
WALLS = Box((1.0, 1.0), (2.2, 3.3)) | Polygon(((4.0, 0.5), (7.5, 1.0), (5.0, 4.5)))
ROOM = erode(Box((0.1, -0.3), (8.6, 5.2)), 0.2) - inflate(WALLS, 0.3)
OCCUPANCY = OccupancyRegion(np.where(np.arange(12 * 10).reshape(12, 10) % 7 == 0, 100, 0),
                            Grid((0.0, 0.0), (0.5, 0.5), (10, 12)))
REGIONS = [
    Planar(ROOM),
    Planar(ROOM) & HeadingWindow(0.3, 0.7),
    ~(Planar(inflate(Box((3.0, 2.0), (4.0, 3.0)), 0.4)) | HeadingWindow(-3.0, 0.5)),
    Planar(Box((2.0, 1.0), (5.0, 4.0))) - (Planar(WALLS) & ~HeadingWindow(np.pi, 0.2)),
    Planar(OCCUPANCY.inflated(0.3)) | Planar(erode(WALLS, 0.1)),
    HeadingWindow(1.0, np.pi) & Planar(Planar(Everything())) | Nothing(),
    Box((1.0, 0.0, -1.0), (5.0, 3.0, 2.0)) | Planar(WALLS),  # per cell: a box in (x, y, yaw)
]


def _per_cell(region, grid):
    inner, outer = _classes(region, *_cell_boxes(grid))
    return inner.reshape(grid.shape), outer.reshape(grid.shape)


@pytest.mark.parametrize("region", REGIONS, ids=range(len(REGIONS)))
@pytest.mark.parametrize("yaw_bins", [1, 12])
def test_product_classes_are_the_per_cell_classes_on_a_heading_grid(region, yaw_bins):
    grid = heading_grid(PLANAR, yaw_bins)
    for fast, slow in zip(cell_classes(region, grid), _per_cell(region, grid)):
        assert fast.shape == grid.shape and fast.dtype == bool and fast.flags.c_contiguous
        np.testing.assert_array_equal(fast, slow)


@pytest.mark.parametrize("region", [ROOM, WALLS, inflate(WALLS, 0.3), OCCUPANCY.inflated(0.3)],
                         ids=range(4))
def test_planar_classes_on_a_2d_grid_are_the_yaw_slices_of_the_heading_grid(region):
    heading = cell_classes(Planar(region), heading_grid(PLANAR, 5))
    for flat, planar, lifted in zip(cell_classes(region, PLANAR),
                                    cell_classes(Planar(region), PLANAR), heading):
        assert flat.shape == PLANAR.shape
        np.testing.assert_array_equal(flat, planar)
        np.testing.assert_array_equal(np.broadcast_to(flat, lifted.shape), lifted)
        assert flat.any() and not flat.all()
