"""Regular n-dimensional grids with the nav_msgs/OccupancyGrid layout (docs/design.md, 3).

State coordinates are ordered (x, y, ...). Arrays over the grid are shaped with the axes
reversed, ``(..., n_y, n_x)`` in 2-D, so that the flat C-order index of cell (row i, column j)
is ``i * width + j`` exactly as in ``OccupancyGrid.data``. Cell ``(i, j)`` covers
``[ox + j h, ox + (j + 1) h) x [oy + i h, oy + (i + 1) h)`` and is represented by its centre
(the gridding approximation of the paper, section 4.1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Grid"]


@dataclass(frozen=True)
class Grid:
    """A regular grid: ``origin`` (lower corner), ``resolution`` and ``counts`` per state axis."""

    origin: tuple[float, ...]
    resolution: tuple[float, ...]
    counts: tuple[int, ...]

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

    def cell_index(self, points: np.ndarray) -> np.ndarray:
        """Flat cell index of each point, ``-1`` where the point is off the grid or not finite."""
        pts = np.asarray(points, float).reshape(-1, self.ndim)
        flat = np.zeros(len(pts), np.int64)
        inside = np.ones(len(pts), bool)
        stride = 1
        for axis in range(self.ndim):
            scaled = (pts[:, axis] - self.origin[axis]) / self.resolution[axis]
            ok = np.isfinite(scaled) & (scaled >= 0) & (scaled < self.counts[axis])
            inside &= ok
            flat += np.where(ok, scaled, 0).astype(np.int64) * stride
            stride *= self.counts[axis]
        return np.where(inside, flat, -1)

    def to_dict(self) -> dict:
        return {
            "origin": list(self.origin),
            "resolution": list(self.resolution),
            "counts": list(self.counts),
        }

    @classmethod
    def from_dict(cls, data: dict) -> Grid:
        return cls(tuple(data["origin"]), tuple(data["resolution"]), tuple(data["counts"]))
