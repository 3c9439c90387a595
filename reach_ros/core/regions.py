"""Regions of the state space evaluated on cell centres: boxes, polygons, set algebra, maps.

A region answers ``contains(points) -> bool[n]``; ``mask(grid)`` evaluates it on the cell
centres (the gridding approximation represents a cell by its centre) and returns a boolean
array shaped ``grid.shape``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .grid import Grid


class Region:
    """Base class: a measurable subset of the state space."""

    def contains(self, points: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def mask(self, grid: Grid) -> np.ndarray:
        """Boolean array shaped ``grid.shape``: True on cells whose centre is in the region."""
        return self.contains(grid.centres()).reshape(grid.shape)

    def __or__(self, other: Region) -> Region:
        return Union((self, other))

    def __and__(self, other: Region) -> Region:
        return Intersection((self, other))

    def __sub__(self, other: Region) -> Region:
        return Intersection((self, Complement(other)))

    def __invert__(self) -> Region:
        return Complement(self)


@dataclass(frozen=True)
class Box(Region):
    """Axis-aligned box ``lower <= x < upper`` (half-open like the grid cells)."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def __post_init__(self) -> None:
        lo = tuple(float(v) for v in self.lower)
        hi = tuple(float(v) for v in self.upper)
        if len(lo) != len(hi):
            raise ValueError(f"box bounds differ in dimension: {lo} vs {hi}")
        if any(h <= low for low, h in zip(lo, hi)):
            raise ValueError(f"box upper bound must exceed lower bound, got {lo} .. {hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def contains(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float).reshape(-1, len(self.lower))
        # column by column: several times faster than np.all(..., axis=1) over (n, 2) arrays
        inside = np.ones(len(pts), bool)
        for d, (lo, hi) in enumerate(zip(self.lower, self.upper)):
            col = pts[:, d]
            inside &= (col >= lo) & (col < hi)
        return inside


@dataclass(frozen=True)
class Polygon(Region):
    """Simple 2-D polygon given by its vertices (even-odd rule, vectorised ray casting)."""

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
            raise ValueError(f"a polygon needs at least 3 finite (x, y) vertices, got {v.tolist()}")
        object.__setattr__(self, "vertices", tuple(map(tuple, v.tolist())))

    def contains(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float).reshape(-1, 2)
        x, y = pts[:, 0:1], pts[:, 1:2]
        v = np.asarray(self.vertices)
        x0, y0 = v[:, 0], v[:, 1]
        x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
        straddles = (y0 <= y) != (y1 <= y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        crossings = straddles & (x < x_cross)
        return (np.count_nonzero(crossings, axis=1) % 2) == 1


@dataclass(frozen=True)
class Union(Region):
    parts: tuple[Region, ...]

    def contains(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float)
        out = np.zeros(len(pts.reshape(len(pts), -1)), bool)
        for part in self.parts:
            out |= part.contains(pts)
        return out


@dataclass(frozen=True)
class Intersection(Region):
    parts: tuple[Region, ...]

    def contains(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float)
        out = np.ones(len(pts.reshape(len(pts), -1)), bool)
        for part in self.parts:
            out &= part.contains(pts)
        return out


@dataclass(frozen=True)
class Complement(Region):
    inner: Region

    def contains(self, points: np.ndarray) -> np.ndarray:
        return ~self.inner.contains(points)


@dataclass(frozen=True)
class Everything(Region):
    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.ones(len(np.asarray(points).reshape(len(points), -1)), bool)


@dataclass(frozen=True)
class Nothing(Region):
    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.zeros(len(np.asarray(points).reshape(len(points), -1)), bool)


@dataclass(frozen=True, eq=False)
class OccupancyRegion(Region):
    """Free space of an occupancy array laid out like ``nav_msgs/OccupancyGrid``.

    ``occupancy`` is shaped (rows, cols) with values 0..100 and -1 for unknown. A point is free
    when its map cell holds a known value strictly below ``free_threshold`` (percent); unknown
    cells and points off the map are unsafe.
    """

    occupancy: np.ndarray
    grid: Grid
    free_threshold: float = 50.0
    free: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupancy)
        if occ.shape != self.grid.shape:
            raise ValueError(
                f"occupancy shape {occ.shape} does not match map grid {self.grid.shape}"
            )
        object.__setattr__(self, "free", ((occ >= 0) & (occ < self.free_threshold)).ravel())

    def contains(self, points: np.ndarray) -> np.ndarray:
        idx = self.grid.cell_index(points)
        return np.where(idx >= 0, self.free[np.maximum(idx, 0)], False)
