"""Regions of the state space evaluated on cell centres: boxes, polygons, set algebra, maps.

A region answers ``contains(points) -> bool[n]``; ``mask(grid)`` evaluates it on the cell
centres (the gridding approximation represents a cell by its centre) and returns a boolean
array shaped ``grid.shape``.

The robot's footprint (a disc of radius r, docs/design.md "Footprint") enters through
:func:`inflate` (obstacles grow by r: points within r of them) and :func:`erode` (the safe set
shrinks by r: points at least r inside it), both exact for boxes and polygons
(:meth:`Region.distance`, :meth:`Region.depth`); occupancy maps are inflated on their own
raster the way Nav2's inflation layer marks lethal cells (:meth:`OccupancyRegion.inflated`).

On an (x, y, yaw) grid obstacles and targets live on the (x, y) projection: :class:`Planar`
evaluates a planar region on the first two coordinates (its mask is the planar mask broadcast
over yaw), and :class:`HeadingWindow` constrains yaw alone (a target "facing +x within 20
deg" is ``Planar(dock) & HeadingWindow(0, radians(20))``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .grid import Grid

__all__ = [
    "Box",
    "Complement",
    "Eroded",
    "Everything",
    "HeadingWindow",
    "Inflated",
    "Intersection",
    "Nothing",
    "OccupancyRegion",
    "Planar",
    "Polygon",
    "Region",
    "Union",
    "cell_classes",
    "erode",
    "inflate",
    "inflation_work",
]



class Region:
    """Base class: a measurable subset of the state space."""

    def contains(self, points: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def mask(self, grid: Grid) -> np.ndarray:
        """Boolean array shaped ``grid.shape``: True on cells whose centre is in the region."""
        return self.contains(grid.centres()).reshape(grid.shape)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance from each point to the region (0 inside)."""
        raise NotImplementedError(f"{type(self).__name__} cannot be inflated")

    def depth(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point to the region's complement (0 outside); a lower bound
        where only that is known (unions), so that erosion stays on the safe side."""
        raise NotImplementedError(f"{type(self).__name__} cannot be eroded")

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

    def distance(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float).reshape(-1, len(self.lower))
        gap = np.maximum(np.maximum(np.asarray(self.lower) - pts, pts - np.asarray(self.upper)),
                         0.0)
        return np.sqrt((gap * gap).sum(axis=1))

    def depth(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float).reshape(-1, len(self.lower))
        inner = np.minimum(pts - np.asarray(self.lower), np.asarray(self.upper) - pts).min(axis=1)
        return np.where(self.contains(pts), np.maximum(inner, 0.0), 0.0)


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

    def edge_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point to the polygon's boundary."""
        pts = np.asarray(points, float).reshape(-1, 2)
        v = np.asarray(self.vertices)
        a, b = v, np.roll(v, -1, axis=0)
        ab = b - a
        ap = pts[:, None, :] - a[None]
        t = np.clip((ap * ab).sum(axis=2) / np.maximum((ab * ab).sum(axis=1), 1e-300), 0.0, 1.0)
        closest = a[None] + t[:, :, None] * ab[None]
        return np.sqrt(((pts[:, None, :] - closest) ** 2).sum(axis=2)).min(axis=1)

    def distance(self, points: np.ndarray) -> np.ndarray:
        return np.where(self.contains(points), 0.0, self.edge_distance(points))

    def depth(self, points: np.ndarray) -> np.ndarray:
        return np.where(self.contains(points), self.edge_distance(points), 0.0)


@dataclass(frozen=True)
class Union(Region):
    parts: tuple[Region, ...]

    def contains(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float)
        out = np.zeros(len(pts), bool)
        for part in self.parts:
            out |= part.contains(pts)
        return out

    def distance(self, points: np.ndarray) -> np.ndarray:
        return np.min([part.distance(points) for part in self.parts], axis=0)

    def depth(self, points: np.ndarray) -> np.ndarray:
        # a disc inside one part lies inside the union: a lower bound (exact for one part)
        return np.max([part.depth(points) for part in self.parts], axis=0)


@dataclass(frozen=True)
class Intersection(Region):
    parts: tuple[Region, ...]

    def contains(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float)
        out = np.ones(len(pts), bool)
        for part in self.parts:
            out &= part.contains(pts)
        return out


@dataclass(frozen=True)
class Complement(Region):
    inner: Region

    def contains(self, points: np.ndarray) -> np.ndarray:
        return ~self.inner.contains(points)


@dataclass(frozen=True)
class Inflated(Region):
    """Points within ``radius`` of ``inner`` (closed): an obstacle grown by the robot's radius."""

    inner: Region
    radius: float

    def contains(self, points: np.ndarray) -> np.ndarray:
        return self.inner.distance(points) <= self.radius

    def distance(self, points: np.ndarray) -> np.ndarray:
        return np.maximum(self.inner.distance(points) - self.radius, 0.0)


@dataclass(frozen=True)
class Eroded(Region):
    """Points of ``inner`` farther than ``radius`` from its complement: where a disc of that
    radius centred at the point fits inside ``inner`` (conservative for unions)."""

    inner: Region
    radius: float

    def contains(self, points: np.ndarray) -> np.ndarray:
        return self.inner.depth(points) > self.radius


def inflate(region: Region, radius: float) -> Region:
    """``region`` grown by ``radius`` (itself for radius 0).

    Parameters
    ----------
    region : Region
        A geometric region (not an occupancy map: use ``OccupancyRegion.inflated``).
    radius : float
        The robot's radius, state units.

    Returns
    -------
    Region
        The points within ``radius`` of the region.
    """
    if radius == 0:
        return region
    if isinstance(region, OccupancyRegion):
        raise TypeError("inflate an occupancy map with OccupancyRegion.inflated")
    return Inflated(region, float(radius))


def erode(region: Region, radius: float) -> Region:
    """``region`` shrunk by ``radius`` (itself for radius 0).

    Parameters
    ----------
    region : Region
        The region.
    radius : float
        The robot's radius, state units.

    Returns
    -------
    Region
        The points whose ``radius``-disc lies in the region.
    """
    return region if radius == 0 else Eroded(region, float(radius))


@dataclass(frozen=True)
class Planar(Region):
    """A planar region of (x, y) seen in a state space with more axes: only x, y count."""

    inner: Region

    def contains(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float)
        return self.inner.contains(pts.reshape(len(pts), -1)[:, :2])

    def mask(self, grid: Grid) -> np.ndarray:
        """The inner region's mask on ``grid.planar()``, broadcast over the other axes."""
        planar = self.inner.mask(grid.planar())
        return np.ascontiguousarray(np.broadcast_to(planar, grid.shape))

    def distance(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float)
        return self.inner.distance(pts.reshape(len(pts), -1)[:, :2])

    def depth(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float)
        return self.inner.depth(pts.reshape(len(pts), -1)[:, :2])


@dataclass(frozen=True)
class HeadingWindow(Region):
    """States whose yaw (coordinate 2, REP 103) lies within ``tolerance`` of ``centre``
    (wrapped, closed); a tolerance of pi or more admits every heading."""

    centre: float
    tolerance: float

    def contains(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float)
        yaw = pts.reshape(len(pts), -1)[:, 2]
        gap = np.abs(np.mod(yaw - self.centre + np.pi, 2 * np.pi) - np.pi)
        return gap <= self.tolerance


@dataclass(frozen=True)
class Everything(Region):
    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.ones(len(np.asarray(points)), bool)


@dataclass(frozen=True)
class Nothing(Region):
    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.zeros(len(np.asarray(points)), bool)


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

    def inflated(self, radius: float, whole_cells: bool = False) -> OccupancyRegion:
        """The free space left when every non-free map cell (and the outside of the map) grows
        by ``radius``: a map cell stays free only if its centre is farther than ``radius``
        from every non-free cell, each taken as the square it covers. This is Nav2's
        inflation of lethal cells with the cell's extent counted, so that a map and the same
        walls given as boxes inflate alike on a grid aligned with the map. With
        ``whole_cells`` a map cell stays free only if all of its open square is farther than
        ``radius`` (square-to-square distance at least ``radius``): the swept model's
        whole-cell rule (:func:`reach_ros.model.gridded_safe_set`) on the map's raster; its
        reach is one half cell more (:func:`inflation_reach` of ``radius`` + half a cell).

        Separable, O(cells x (2 k + 1)) for k = ceil(radius / row resolution + 1/2) rows: the
        distance from a centre to the square of cell (a, b) grows with |b - j| in each row,
        so the nearest non-free column per row decides, and only the rows within k matter
        (:func:`inflation_work` is the count that callers check before asking)."""
        if radius == 0:
            return self
        keep = ~_blocked_within(~self.free.reshape(self.grid.shape),
                                tuple(reversed(self.grid.resolution)), float(radius),
                                whole_cells)
        return OccupancyRegion(np.where(keep, 0, 100).astype(np.int8), self.grid, 50.0)


def inflation_reach(resolution: float, radius: float) -> int:
    """Cells along one axis whose square can come within ``radius`` of a cell's centre."""
    return int(np.ceil(radius / resolution + 0.5))


def inflation_work(counts: tuple[int, ...], resolution: tuple[float, ...],
                   radius: float) -> int:
    """Element operations of :meth:`OccupancyRegion.inflated`: every map cell once per row
    offset within the reach.

    Parameters
    ----------
    counts : tuple of int
        The map's cells per (x, y) axis.
    resolution : tuple of float
        The map's cell sides (x, y), state units.
    radius : float
        The robot's radius, state units.

    Returns
    -------
    int
        cells x (2 k + 1) for k = ceil(radius / y resolution + 1/2); 0 for radius 0.
    """
    if radius == 0:
        return 0
    cells = int(np.prod([int(c) for c in counts]))
    return cells * (2 * inflation_reach(float(resolution[1]), radius) + 1)


def _nearest_blocked_column(blocked: np.ndarray) -> np.ndarray:
    """Per cell, |j - b| to the nearest blocked column b of its row; the columns -1 and
    ``width`` (the outside of the map) are blocked."""
    rows, width = blocked.shape
    cols = np.broadcast_to(np.arange(width), blocked.shape)
    left = np.maximum.accumulate(np.where(blocked, cols, -1), axis=1)
    right = np.where(blocked, cols, width)[:, ::-1]
    right = np.minimum.accumulate(right, axis=1)[:, ::-1]
    return np.minimum(cols - left, right - cols)


def _blocked_within(blocked: np.ndarray, res: tuple[float, float], radius: float,
                    whole_cells: bool = False) -> np.ndarray:
    """Cells whose centre lies within ``radius`` of a blocked cell's square or of the outside
    of the array (``res`` in array-axis order: rows, columns); with ``whole_cells``, cells
    whose open square comes closer than ``radius`` to one.

    For each row offset o the widest admissible column distance D(o) is found on the
    scalars, with the very expression of the rule (sqrt(gap_y^2 + gap_x^2) <= radius, each
    gap max(|offset| - 1/2, 0) x resolution; whole cells: < radius, gaps max(|offset| - 1,
    0) x resolution), so that the integer test dx <= D(o) over the rows gives the rule's
    result bit for bit."""
    row_res, col_res = float(res[0]), float(res[1])
    side = 1.0 if whole_cells else 0.5
    k = inflation_reach(row_res, radius + (side - 0.5) * row_res)
    kx = inflation_reach(col_res, radius + (side - 0.5) * col_res)
    rows = blocked.shape[0]
    small = np.uint8 if kx + 1 <= np.iinfo(np.uint8).max else np.int32  # less to stream
    nearest = np.minimum(_nearest_blocked_column(blocked), kx + 1).astype(small)
    # the rows beyond the map are the outside: blocked at every column (distance 0)
    padded = np.pad(nearest, [(k, k), (0, 0)], constant_values=0)
    gap_x = np.maximum(np.arange(kx + 2) - side, 0.0) * col_res
    out = np.zeros(blocked.shape, bool)
    for offset in range(-k, k + 1):
        gap_y = max(abs(offset) - side, 0.0) * row_res
        dist = np.sqrt(gap_y * gap_y + gap_x * gap_x)
        within = np.flatnonzero(dist < radius if whole_cells else dist <= radius)
        if within.size:
            out |= padded[k + offset : k + offset + rows] <= int(within[-1])
    return out


# -- conservative cell classification (issue 9, "Sound bounds") ------------------------------
# ``cell_classes(region, grid)`` returns two boolean grid arrays: ``inner`` (the open cell lies
# wholly in the region, certainly) and ``outer`` (the open cell may meet the region: a
# superset of the cells that do). Open cells, because a sound bound needs V_low(D) <= W(x')
# only for almost every landing point x' (cell boundaries carry no probability). Boxes are
# classified exactly; other regions by 1-Lipschitz distance/depth at the centre against the
# half-diagonal (sufficient tests); set algebra composes them (complement swaps the two). On
# an (x, y, yaw) grid the planar and heading parts are classified on their own axes and
# broadcast (``_product_classes``): the same booleans as cell by cell, at planar cost.


def _cell_boxes(grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners ``(n_cells, d)`` of every cell, flat order."""
    res = np.asarray(grid.resolution)
    lo = grid.centres() - 0.5 * res
    return lo, lo + res


def _squared_norm(gap: np.ndarray) -> np.ndarray:
    """Row sums of ``gap * gap``, column by column in order (the very sums of
    ``(gap * gap).sum(axis=1)`` for the few columns of a state, without a row reduction)."""
    out = gap[:, 0] * gap[:, 0]
    for k in range(1, gap.shape[1]):
        out += gap[:, k] * gap[:, k]
    return out


def _box_box_distance(lo: np.ndarray, hi: np.ndarray, box: Box) -> np.ndarray:
    gap = np.maximum(np.maximum(np.asarray(box.lower) - hi, lo - np.asarray(box.upper)), 0.0)
    return np.sqrt(_squared_norm(gap))


def _box_far_distance(lo: np.ndarray, hi: np.ndarray, box: Box) -> np.ndarray:
    """Largest distance from a point of the cell to ``box`` (convex: at a corner)."""
    blo, bhi = np.asarray(box.lower), np.asarray(box.upper)
    gap_lo = np.maximum(np.maximum(blo - lo, lo - bhi), 0.0)
    gap_hi = np.maximum(np.maximum(blo - hi, hi - bhi), 0.0)
    gap = np.maximum(gap_lo, gap_hi)
    return np.sqrt(_squared_norm(gap))


def _box_classes(lo: np.ndarray, hi: np.ndarray, box_lo, box_hi
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Cells inside the box ``[box_lo, box_hi]`` and cells whose open extent meets its
    interior, axis by axis."""
    inner, outer = np.ones(len(lo), bool), np.ones(len(lo), bool)
    for k, (b_lo, b_hi) in enumerate(zip(box_lo, box_hi)):
        inner &= (lo[:, k] >= b_lo) & (hi[:, k] <= b_hi)
        outer &= (lo[:, k] < b_hi) & (hi[:, k] > b_lo)
    return inner, outer


def _centre_half(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, float]:
    """The cells' centres and the largest half-diagonal among them."""
    return 0.5 * (lo + hi), 0.5 * float(np.sqrt(((hi - lo) ** 2).sum(axis=1)).max(initial=0.0))


def _any_part(parts: list[tuple[np.ndarray, np.ndarray]], join=np.logical_or
              ) -> tuple[np.ndarray, np.ndarray]:
    """The parts' classes joined (``logical_or``: a union; ``logical_and``: an
    intersection)."""
    return (functools.reduce(join, [p[0] for p in parts]),
            functools.reduce(join, [p[1] for p in parts]))


def _classes(region: Region, lo: np.ndarray, hi: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell classes (flat ``inner``, ``outer``) of the cells with corners ``lo``, ``hi``
    ``(n_cells, d)``."""
    n = len(lo)
    if isinstance(region, Everything):
        return np.ones(n, bool), np.ones(n, bool)
    if isinstance(region, Nothing):
        return np.zeros(n, bool), np.zeros(n, bool)
    if isinstance(region, Box):
        return _box_classes(lo, hi, region.lower, region.upper)
    if isinstance(region, Complement):
        inner, outer = _classes(region.inner, lo, hi)
        return ~outer, ~inner
    if isinstance(region, Planar):  # only the cells' (x, y) extent counts
        return _classes(region.inner, lo[:, :2], hi[:, :2])
    if isinstance(region, HeadingWindow):
        return _heading_classes(region, lo[:, 2], hi[:, 2])
    if isinstance(region, (Union, Intersection)):
        join = np.logical_or if isinstance(region, Union) else np.logical_and
        return _any_part([_classes(p, lo, hi) for p in region.parts], join)
    if isinstance(region, Inflated):
        inner_region, r = region.inner, region.radius
        if isinstance(inner_region, Union):  # distance to a union: the parts' minimum
            return _any_part([_classes(Inflated(p, r), lo, hi) for p in inner_region.parts])
        if isinstance(inner_region, Box):
            # interior points of a cell are strictly farther than its nearest point (r > 0)
            return (_box_far_distance(lo, hi, inner_region) <= r,
                    _box_box_distance(lo, hi, inner_region) < r)
        centre, half = _centre_half(lo, hi)
        d = inner_region.distance(centre)
        return d + half <= r, d - half < r
    if isinstance(region, Eroded):
        inner_region, r = region.inner, region.radius
        if isinstance(inner_region, Union):  # Union.depth is the parts' maximum
            return _any_part([_classes(Eroded(p, r), lo, hi) for p in inner_region.parts])
        if isinstance(inner_region, Box):  # the open box shrunk by r
            return _box_classes(lo, hi, np.asarray(inner_region.lower) + r,
                                np.asarray(inner_region.upper) - r)
        centre, half = _centre_half(lo, hi)
        depth = inner_region.depth(centre)
        return depth - half >= r, depth + half > r
    if isinstance(region, Polygon):
        centre, half = _centre_half(lo, hi)
        inside = region.contains(centre)
        edge = region.edge_distance(centre)
        return inside & (edge >= half), inside | (edge < half)
    if isinstance(region, OccupancyRegion):
        return _occupancy_classes(region, lo, hi)
    raise TypeError(f"{type(region).__name__} has no conservative cell classification")


def _heading_classes(region: HeadingWindow, lo: np.ndarray, hi: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Yaw intervals (lo, hi) against the closed window [c - tol, c + tol] (wrapped): inner
    where the interval lies in it, outer where it may meet it; 1e-12 rad of slack against
    the round-off of the reduction, always on the cautious side."""
    n = len(lo)
    tol = region.tolerance
    if tol >= np.pi:
        return np.ones(n, bool), np.ones(n, bool)
    turn = 2 * np.pi
    width = hi - lo
    start = np.mod(lo - (region.centre - tol), turn)
    inner = start + width <= 2 * tol - 1e-12
    after = np.mod(lo - (region.centre + tol), turn)
    misses = after + width <= turn - 2 * tol - 1e-12
    return inner, ~misses


def _occupancy_classes(region: OccupancyRegion, lo: np.ndarray, hi: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Map cells met by each open cell, by summed-area tables of the free raster; cell edges
    within 1e-9 map cells of a map line are snapped to it (aligned rasters)."""
    mgrid = region.grid
    origin, res = np.asarray(mgrid.origin), np.asarray(mgrid.resolution)
    counts = np.asarray(mgrid.counts)
    t_lo, t_hi = (lo - origin) / res, (hi - origin) / res
    t_lo = np.where(np.abs(t_lo - np.round(t_lo)) < 1e-9, np.round(t_lo), t_lo)
    t_hi = np.where(np.abs(t_hi - np.round(t_hi)) < 1e-9, np.round(t_hi), t_hi)
    first = np.floor(t_lo).astype(np.int64)
    last = np.ceil(t_hi).astype(np.int64) - 1
    on_map = np.all((first >= 0) & (last < counts), axis=1)
    f = np.clip(first, 0, counts - 1)
    g = np.clip(last, 0, counts - 1)
    meets_map = np.all((last >= 0) & (first < counts), axis=1)
    free = region.free.reshape(mgrid.shape).astype(np.int64)
    table = np.pad(free, [(1, 0)] * free.ndim)
    for axis in range(free.ndim):
        table = np.cumsum(table, axis=axis)
    from .motion import box_counts as _box_counts

    n_free = _box_counts(table, f, g)
    size = np.prod(g - f + 1, axis=1)
    return on_map & (n_free == size), meets_map & (n_free > 0)


def _product_classes(region: Region, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_classes` on the grid's product structure (a grid of 3 or more axes): a
    :class:`Planar` subtree on the (x, y) lattice only, a :class:`HeadingWindow` on the yaw
    axis only, each shaped to broadcast over ``grid.shape``, and set algebra combines them
    by broadcasting; any other region per cell. The same booleans as per cell: a planar
    cell's corners are its cells' (x, y) corners, and their largest half-diagonal is theirs."""
    ones = (1,) * grid.ndim
    if isinstance(region, (Everything, Nothing)):
        every = isinstance(region, Everything)
        return np.full(ones, every), np.full(ones, every)
    if isinstance(region, Complement):
        inner, outer = _product_classes(region.inner, grid)
        return ~outer, ~inner
    if isinstance(region, (Union, Intersection)):
        join = np.logical_or if isinstance(region, Union) else np.logical_and
        return _any_part([_product_classes(p, grid) for p in region.parts], join)
    if isinstance(region, Planar):
        planar = grid.planar()
        inner, outer = _classes(region.inner, *_cell_boxes(planar))
        shape = ones[:-2] + planar.shape
        return inner.reshape(shape), outer.reshape(shape)
    if isinstance(region, HeadingWindow):
        res = grid.resolution[2]
        lo = grid.axis_centres(2) - 0.5 * res
        inner, outer = _heading_classes(region, lo, lo + res)
        shape = list(ones)
        shape[grid.ndim - 3] = grid.counts[2]  # array axes are the state axes reversed
        return inner.reshape(shape), outer.reshape(shape)
    inner, outer = _classes(region, *_cell_boxes(grid))
    return inner.reshape(grid.shape), outer.reshape(grid.shape)


def cell_classes(region: Region, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Conservative classification of the grid's cells against ``region`` (issue 9).

    On a grid of 3 or more axes (x, y, yaw) the planar and heading parts of ``region`` are
    classified on their own axes and broadcast (:func:`_product_classes`), with the very
    result of the per-cell classification.

    Parameters
    ----------
    region : Region
        The region.
    grid : Grid
        The grid.

    Returns
    -------
    inner, outer : numpy.ndarray
        Boolean, shaped ``grid.shape``: ``inner`` where the whole open cell certainly lies in
        the region, ``outer`` where it may meet it (every cell that meets it is marked).

    Raises
    ------
    TypeError
        For a region type with no such test.
    """
    if grid.ndim >= 3:
        inner, outer = _product_classes(region, grid)
        return (np.ascontiguousarray(np.broadcast_to(inner, grid.shape)),
                np.ascontiguousarray(np.broadcast_to(outer, grid.shape)))
    inner, outer = _classes(region, *_cell_boxes(grid))
    return inner.reshape(grid.shape), outer.reshape(grid.shape)
