"""Regular n-dimensional grids with the nav_msgs/OccupancyGrid layout (docs/design.md, 3).

State coordinates are ordered (x, y, ...). Arrays over the grid are shaped with the axes
reversed, ``(..., n_y, n_x)`` in 2-D, so that the flat C-order index of cell (row i, column j)
is ``i * width + j`` exactly as in ``OccupancyGrid.data``. Cell ``(i, j)`` covers
``[ox + j h, ox + (j + 1) h) x [oy + i h, oy + (i + 1) h)`` and is represented by its centre
(the gridding approximation of the paper, section 4.1).

Axes may be periodic (``periodic``): a heading robot's yaw, axis 2 of an (x, y, yaw) grid
laid out ``(n_yaw, n_y, n_x)``, covers [-pi, pi) and a point's yaw wraps onto it
(docs/design.md, "Heading tables"). Obstacles and targets live on the (x, y) projection,
:meth:`Grid.planar`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Grid", "axis_description", "heading_grid", "reduce_turns"]


#: beyond this magnitude an angle is reduced through sin and cos (see :func:`reduce_turns`)
DIRECT_ANGLE = 64 * np.pi


def reduce_turns(angle: np.ndarray) -> np.ndarray:
    """Angles (radians, any finite magnitude) as the same headings: within
    :data:`DIRECT_ANGLE` unchanged, beyond it ``atan2(sin a, cos a)`` in [-pi, pi].

    ``a mod 2 pi`` in floating point is off by whole bins for a large ``a`` (the float 2 pi is
    not 2 pi, and the error grows with the number of turns), while sin and cos reduce their
    argument exactly, so even 1e308 lands in its true heading. NaN and inf stay non-finite.

    Parameters
    ----------
    angle : numpy.ndarray
        Angles in radians (any shape; a scalar works too).

    Returns
    -------
    numpy.ndarray
        The same headings, float, of the input's shape.
    """
    a = np.asarray(angle, float)
    far = np.isfinite(a) & (np.abs(a) > DIRECT_ANGLE)
    if not far.any():
        return a
    return np.where(far, np.arctan2(np.sin(a), np.cos(a)), a)


@dataclass(frozen=True)
class Grid:
    """A regular grid: ``origin`` (lower corner), ``resolution`` and ``counts`` per state axis;
    ``periodic`` says which axes wrap (default none)."""

    origin: tuple[float, ...]
    resolution: tuple[float, ...]
    counts: tuple[int, ...]
    periodic: tuple[bool, ...] = ()

    def __post_init__(self) -> None:
        origin = tuple(float(v) for v in np.atleast_1d(self.origin))
        resolution = tuple(float(v) for v in np.atleast_1d(self.resolution))
        counts = tuple(int(v) for v in np.atleast_1d(self.counts))
        if len(resolution) == 1 and len(origin) > 1:
            resolution = resolution * len(origin)
        if not (len(origin) == len(resolution) == len(counts)):
            raise ValueError(
                f"grid origin, resolution and counts must have one entry per axis, got "
                f"{len(origin)}, {len(resolution)}, {len(counts)}"
            )
        if not all(np.isfinite(origin)):
            raise ValueError(f"grid origin must be finite, got {origin}")
        if not all(r > 0 and np.isfinite(r) for r in resolution):
            raise ValueError(f"grid resolution must be positive, got {resolution}")
        if not all(c >= 1 for c in counts):
            raise ValueError(f"grid counts must be at least 1, got {counts}")
        periodic = tuple(bool(p) for p in self.periodic) or (False,) * len(counts)
        if len(periodic) != len(counts):
            raise ValueError(f"grid periodic must have one entry per axis, got {periodic}")
        object.__setattr__(self, "periodic", periodic)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "resolution", resolution)
        object.__setattr__(self, "counts", counts)

    @property
    def ndim(self) -> int:
        return len(self.counts)

    @property
    def shape(self) -> tuple[int, ...]:
        """Array shape over the grid: the counts with the axes reversed (rows = y in 2-D)."""
        return tuple(reversed(self.counts))

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.counts))

    @property
    def upper(self) -> tuple[float, ...]:
        return tuple(o + r * c for o, r, c in zip(self.origin, self.resolution, self.counts))

    @property
    def cell_volume(self) -> float:
        return float(np.prod(self.resolution))

    def axis_centres(self, axis: int) -> np.ndarray:
        """Cell-centre coordinates along state axis ``axis``."""
        return self.origin[axis] + (np.arange(self.counts[axis]) + 0.5) * self.resolution[axis]

    def centres(self) -> np.ndarray:
        """All cell centres as ``(n_cells, ndim)`` in flat (C-order over ``shape``) order."""
        axes = [self.axis_centres(a) for a in reversed(range(self.ndim))]
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.ravel() for m in reversed(mesh)], axis=1)

    def strides(self) -> np.ndarray:
        """Flat-index stride of each state axis (x is the fastest-varying axis)."""
        return np.concatenate([[1], np.cumprod(self.counts[:-1])]).astype(np.int64)

    def planar(self) -> Grid:
        """The (x, y) projection: the first two axes (the grid itself in 2-D)."""
        if self.ndim == 2:
            return self
        return Grid(self.origin[:2], self.resolution[:2], self.counts[:2], self.periodic[:2])

    def cell_index(self, points: np.ndarray) -> np.ndarray:
        """Flat cell index of each point, ``-1`` where the point is off the grid or not finite;
        a periodic axis wraps the point onto the grid."""
        pts = np.asarray(points, float).reshape(-1, self.ndim)
        flat = np.zeros(len(pts), np.int64)
        inside = np.ones(len(pts), bool)
        stride = 1
        for axis in range(self.ndim):
            coord = pts[:, axis]
            if self.periodic[axis] and self._is_turn(axis):
                coord = reduce_turns(coord)
            scaled = (coord - self.origin[axis]) / self.resolution[axis]
            if self.periodic[axis]:
                scaled = np.mod(scaled, self.counts[axis])
                # round-off of mod can give exactly counts for a tiny negative input
                scaled = np.where(scaled >= self.counts[axis], 0.0, scaled)
            ok = np.isfinite(scaled) & (scaled >= 0) & (scaled < self.counts[axis])
            inside &= ok
            flat += np.where(ok, scaled, 0).astype(np.int64) * stride
            stride *= self.counts[axis]
        return np.where(inside, flat, -1)

    def _is_turn(self, axis: int) -> bool:
        """Whether periodic ``axis`` spans one full turn (2 pi: a heading)."""
        return abs(self.counts[axis] * self.resolution[axis] - 2 * np.pi) <= 1e-9

    def to_dict(self) -> dict:
        return {
            "origin": list(self.origin),
            "resolution": list(self.resolution),
            "counts": list(self.counts),
            "periodic": list(self.periodic),
        }

    @classmethod
    def from_dict(cls, data: dict) -> Grid:
        """The grid of :meth:`to_dict` (tables written before periodic axes have none)."""
        return cls(tuple(data["origin"]), tuple(data["resolution"]), tuple(data["counts"]),
                   tuple(data.get("periodic", ())))


def heading_grid(planar: Grid, yaw_bins: int) -> Grid:
    """The (x, y, yaw) grid over ``planar`` with ``yaw_bins`` equal bins of [-pi, pi).

    Parameters
    ----------
    planar : Grid
        The 2-D (x, y) grid.
    yaw_bins : int
        Number of yaw bins (at least 1); bin k covers [-pi + k d, -pi + (k + 1) d), d = 2 pi /
        yaw_bins.

    Returns
    -------
    Grid
        Counts ``(n_x, n_y, yaw_bins)``, array shape ``(yaw_bins, n_y, n_x)``, yaw periodic.
    """
    if planar.ndim != 2:
        raise ValueError(f"heading_grid needs a 2-D (x, y) grid, got {planar.ndim} axes")
    if isinstance(yaw_bins, bool) or int(yaw_bins) != yaw_bins or yaw_bins < 1:
        raise ValueError(f"yaw_bins must be a positive integer, got {yaw_bins!r}")
    return Grid((*planar.origin, -np.pi), (*planar.resolution, 2 * np.pi / int(yaw_bins)),
                (*planar.counts, int(yaw_bins)), (False, False, True))


def axis_description(grid: Grid) -> list[dict]:
    """Name, unit and periodicity of each state axis, as table metadata records them.

    Parameters
    ----------
    grid : Grid
        The table's grid.

    Returns
    -------
    list of dict
        One ``{"name", "unit", "periodic"}`` per state axis, in state-axis order (x first;
        the array axes are the reverse). An (x, y, yaw) grid is ``x``/``y`` in ``m`` and
        ``yaw`` in ``rad`` (REP 103); other axes are ``x0``, ``x1``, ... without units.
    """
    if grid.ndim <= 2 or (grid.ndim == 3 and grid.periodic == (False, False, True)):
        names = ["x", "y", "yaw"][: grid.ndim]
        units = ["m", "m", "rad"][: grid.ndim]
    else:
        names = [f"x{a}" for a in range(grid.ndim)]
        units = [""] * grid.ndim
    return [{"name": n, "unit": u, "periodic": bool(p)}
            for n, u, p in zip(names, units, grid.periodic)]
