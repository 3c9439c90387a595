"""What a sound-bound solve is asked for and whether it can be certified.

:class:`BoundSettings` (the lattice, the heading intervals, the screened candidates), the
rounding margins every operator applies, and the checks run before any work:
:func:`check_bounds_system` (which systems have a certificate), :func:`bound_memory_bytes` and
:func:`check_bounds` (the memory a solve needs against what is available).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..grid import Grid
from ..resources import available_memory
from ..systems import DoubleIntegrator, HeadingRobot, LinearGaussian, System, Unicycle
from .linear import noise_boxes
from .noise import interval_counts

__all__ = [
    "BOUND_MODES",
    "BoundError",
    "BoundSettings",
    "bound_memory_bytes",
    "check_bounds",
    "check_bounds_system",
]

#: the unicycle's window shapes whose extremes are held at once (one float32 array of the
#: padded lattice each; :meth:`reach_ros.core.bounds.UnicycleBoundOperator.window_extremes`):
#: the product sums every entry of a plane within such a group in one pass
HELD_SHAPES = 24


#: the ``bounds`` parameter: none, the lower bound only, or both bounds
BOUND_MODES = ("none", "lower", "both")
#: relative outward rounding of every displacement (sin/cos within 1 ulp, two products)
ROUND_REL = 8 * np.finfo(float).eps
#: relative margin applied to every stencil product (k eps for k <= 10^4 terms is ~1e-12)
PRODUCT_MARGIN = 1e-11
#: absolute margin on each interval's normal mass (ndtr is accurate to ~1e-16)
MASS_MARGIN = 1e-14


class BoundError(ValueError):
    """Bounds cannot be certified for this system, or would not fit in memory."""


@dataclass(frozen=True)
class BoundSettings:
    """``subboxes`` s (each cell split into s x s sub-boxes: the lattice the bounds are
    computed on), ``intervals`` n_I (of the heading; for the unicycle the most equal
    intervals per noise axis), ``candidates`` k (the actions per cell computed on the
    lattice after screening on the half lattice; 0: every action; the unicycle adds the
    cell's choice of the step after) and ``yaw_subboxes`` (an (x, y, yaw) cell is split into s x s x
    yaw_subboxes sub-boxes)."""

    subboxes: int = 4
    intervals: int = 2880
    candidates: int = 1
    yaw_subboxes: int = 1

    def __post_init__(self) -> None:
        for name in ("subboxes", "intervals", "candidates", "yaw_subboxes"):
            v = getattr(self, name)
            low = 0 if name == "candidates" else 1
            if isinstance(v, bool) or int(v) != v or v < low:
                kind = "non-negative" if low == 0 else "positive"
                raise ValueError(f"bounds.{name} must be a {kind} integer, got {v!r}")

    def lattice(self, grid: Grid) -> Grid:
        """The sub-box lattice of ``grid``: same origin, ``subboxes`` times finer in x and y
        (and ``yaw_subboxes`` times in the yaw of an (x, y, yaw) grid)."""
        f = self.factors(grid)
        return Grid(grid.origin, tuple(r / s for r, s in zip(grid.resolution, f)),
                    tuple(c * s for c, s in zip(grid.counts, f)), grid.periodic)

    def factors(self, grid: Grid) -> tuple[int, ...]:
        """Sub-boxes per cell along each state axis of ``grid`` (x, y[, yaw])."""
        return (self.subboxes,) * 2 + (self.yaw_subboxes,) * (grid.ndim - 2)


def check_bounds_system(system: System, path: str = "landing"
                        ) -> HeadingRobot | LinearGaussian | Unicycle:
    """The system, or :class:`BoundError` where no certificate exists here: a system whose
    capabilities refuse bounds (user callables: no model to certify), and swept semantics for
    a linear-Gaussian system whose motion within the step is not known (only the double
    integrator's is).

    Parameters
    ----------
    system : System
        The system a bound is asked for.
    path : str
        ``landing`` or ``swept``.

    Returns
    -------
    HeadingRobot, LinearGaussian or Unicycle
        The same object, when it can be certified.
    """
    why = system.capabilities.refusal("bounds")
    if why is not None:
        raise BoundError(f"bounds cannot be certified for {type(system).__name__} ({why}); "
                         "set bounds.mode: none")
    if isinstance(system, LinearGaussian):
        if path == "swept" and not isinstance(system, DoubleIntegrator):
            raise BoundError("swept bounds need the motion within a step, which a generic "
                             "linear-Gaussian system does not define (the double integrator "
                             "does); use safety.path: landing or bounds.mode: none")
        if system.state_dim != 2:
            raise BoundError(f"linear-Gaussian bounds need a 2-D state, got {system.state_dim}")
        return system
    if isinstance(system, (HeadingRobot, Unicycle)):
        return system
    raise BoundError(f"sound bounds have no operator for {type(system).__name__}, which "
                     "declares them available; set bounds.mode: none")


def bound_memory_bytes(grid: Grid, n_actions: int, horizon: int, settings: BoundSettings,
                       swept: bool, both: bool = True, reach: int = 0, pairs: int = 0,
                       every_action: bool = False) -> int:
    """Estimated peak bytes of :func:`solve_bounds`: both value tables and the policy, the
    blocked mass (swept), the Q arrays of a step on the lattice and the operators' tables.

    Parameters
    ----------
    grid : Grid
        The grid of the tables.
    n_actions : int
        Number of actions.
    horizon : int
        N.
    settings : BoundSettings
        Sub-boxes and heading intervals.
    swept : bool
        Whether the blocked mass of swept semantics is stored.
    both : bool
        Whether V_up is computed too.
    reach : int
        The stencil's reach in lattice cells (the heading robot's step), 0 where unknown.
    pairs : int
        The unicycle: the most noise pairs of an action on the lattice.
    every_action : bool
        The unicycle: the policy's bound needs every action on the lattice (a min problem
        with ``mode: lower``, or ``candidates`` 0), not only the candidates.

    Returns
    -------
    int
        Estimated bytes.
    """
    n = grid.n_cells
    n_lattice = int(np.prod(settings.factors(grid))) * n
    if grid.ndim == 3:
        return _unicycle_bytes(grid, n_actions, horizon, settings, swept, both, reach, pairs,
                               every_action)
    tables = (2 if both else 1) * (horizon + 1) * n * 8 + horizon * n * 2
    blocked = n_actions * n_lattice * 8 * (1 if swept else 0)
    # every action's Q on the lattice (the last step's tie-break pass; a screened step holds
    # fewer), the screen's and the companion's Q on the half lattice, the window extremes
    # (float32, a few shapes) and the lattice values and sets
    work = 2 * n_actions * n_lattice * 8 + 16 * n_lattice * 8
    # the stencil weights and the footprint bit sets of the blocked mass (one bit per interval
    # and offset within reach, and their boolean build array)
    ops = 2 * n_actions * settings.intervals * 8 + settings.intervals * (2 * reach + 1) ** 2
    return int(tables + blocked + work + ops)


def _unicycle_bytes(grid: Grid, m: int, horizon: int, settings: BoundSettings, swept: bool,
                    both: bool, reach: int, pairs: int, every_action: bool) -> int:
    """:func:`bound_memory_bytes` of the unicycle (module unicycle, robust.solve_bounds), an
    upper bound: every array the solve holds counted as if all were alive at once, plus 25 %
    and 64 MiB (measured against tracemalloc's peak of small solves in
    test/test_unicycle_bounds.py)."""
    n = grid.n_cells
    fx, _, fz = settings.factors(grid)
    hx = fx // 2 if fx % 2 == 0 else 1
    hz = fz // 2 if fz % 2 == 0 else 1
    screened = (fx, fz) != (1, 1) and 0 < settings.candidates < m and not every_action
    k = min(settings.candidates + 1, m) if screened else m  # the screen's k and the previous

    def padded(f: int, g: int) -> int:  # a lattice padded by the reach in x and y
        return (grid.counts[0] * f + 2 * reach) * (grid.counts[1] * f + 2 * reach) * (
            grid.counts[2] * g)

    lat, lat_p = n * fx * fx * fz, padded(fx, fz)
    half, half_p = (n * hx * hx * hz, padded(hx, hz)) if (fx, fz) != (1, 1) else (0, 0)
    tables = (2 if both else 1) * (horizon + 1) * n * 8 + horizon * n * 2
    # the policy pass: the step's cell Q, the one before (pending), the running sum of the
    # later stages and the rule's temporaries, (m, cells) float64 each
    policy = 6 * m * n * 8 + 8 * n * 8
    # the lattice: V (float64) and its update's temporaries, best (float32), the sets of both
    # bounds, the sums of every action and the candidates' Q (float32), the candidates and
    # their spans, the window extremes of a group of HELD_SHAPES shapes with the x and (x, y)
    # extremes, the padded V and copies
    fine = (40 * lat + (m + k) * lat * 4 + k * n * 8 + 2 * m * n * 8
            + (HELD_SHAPES + 5) * lat_p * 4)
    # the half lattice: the screen's Q of every action (float32), the ranking's copies, V,
    # the sets and the companion's Q, the window extremes
    coarse = (m * half * 4 * 2 + 2 * m * n * 8 + 40 * half + 6 * half_p * 4) if half else 0
    # swept: the blocked mass (float32) of every action on both lattices, and its build's
    # dead-window bits (one bit per padded cell and window shape, tens of shapes) and padded
    # masks
    blocked = (m * (lat + half) * 4 + 4 * 2 * lat_p * 4) if swept else 0
    # the operators (the lattice's and the half lattice's): landing windows (int32, 6 per
    # pair and yaw plane), the stencil entries (at most one per pair and yaw plane, 4 int64
    # and 2 float64) and one action's build keys (7 int64) with np.unique's copies
    planes = m * grid.counts[2] * (fz + hz)
    ops = planes * max(pairs, 1) * (6 * 4 + 6 * 8) + grid.counts[2] * fz * max(pairs, 1) * 168
    need = tables + policy + fine + coarse + blocked + ops
    return int(1.25 * need) + 64 * 2 ** 20


def check_bounds(system: System, grid: Grid, horizon: int, settings: BoundSettings,
                 path: str, mode: str, memory: int | None = None, maximise: bool = True
                 ) -> tuple[HeadingRobot | LinearGaussian | Unicycle, int]:
    """Every refusal of :func:`solve_bounds`, before any work (docs/bounds.md).

    Raises :class:`BoundError` for a system that cannot be certified, a bad mode or path, or
    a need above 70 % of ``memory`` (default: the available memory).

    Parameters
    ----------
    system : System
        The system to certify.
    grid : Grid
        The grid of the tables.
    horizon : int
        N.
    settings : BoundSettings
        Sub-boxes and heading intervals.
    path : str
        ``landing`` or ``swept``.
    mode : str
        ``lower`` or ``both``.
    memory : int, optional
        Bytes available (default: measured).
    maximise : bool
        Whether the problem maximises (a min problem with ``mode: lower`` computes every
        action of the unicycle on the lattice).

    Returns
    -------
    robot : HeadingRobot or LinearGaussian
        The system, certified.
    need : int
        Estimated peak bytes.
    """
    if path not in ("landing", "swept"):
        raise BoundError(f"path must be 'landing' or 'swept', got {path!r}")
    robot = check_bounds_system(system, path)
    if mode not in ("lower", "both"):
        raise BoundError(f"bounds mode must be 'lower' or 'both' to solve, got {mode!r}")
    if isinstance(robot, Unicycle):
        if grid.ndim != 3 or not grid.periodic[2]:
            raise BoundError("the unicycle's bounds need an (x, y, yaw) grid with periodic yaw, "
                             f"got {grid.ndim} axes")
    elif grid.ndim != 2:
        raise BoundError(f"sound bounds need a 2-D grid for {type(robot).__name__}, got "
                         f"{grid.ndim} axes")
    reach, pairs, every_action = 0, 0, False
    if isinstance(robot, Unicycle):
        std = robot.noise_std(robot.actions)
        v_max = float((np.abs(robot.actions[:, 0]) + 8 * std[:, 0]).max())
        reach = int(np.ceil(v_max * robot.dt / min(settings.lattice(grid).resolution[:2]))) + 3
        pairs = max(((kv + 2) if sv > 0 else 1) * ((kw + 2) if sw > 0 else 1)
                    for (kv, kw), (sv, sw) in zip(interval_counts(robot, settings.lattice(grid),
                                                                  settings.intervals), std))
        every_action = settings.candidates == 0 or (not maximise and mode == "lower")
    elif isinstance(robot, HeadingRobot):
        reach = int(np.ceil(robot.step_length / min(settings.lattice(grid).resolution))) + 2
    if isinstance(robot, Unicycle):
        f = settings.factors(grid)
        padded = 2 * (grid.counts[0] * f[0] + 2 * reach) * (grid.counts[1] * f[1] + 2 * reach) * (
            grid.counts[2] * f[2] + 1)
        if padded >= 2 ** 31:  # 2^30 padded cells: 4 GiB per float32 array, refused outright
            raise BoundError(f"the unicycle's bound lattice of {padded // 2:,} padded cells is "
                             "too large; use larger cells or fewer bounds.subboxes")
    need = bound_memory_bytes(grid, robot.n_actions, horizon, settings, path == "swept",
                              mode == "both", reach, pairs, every_action)
    if isinstance(robot, LinearGaussian):
        # the two sparse operators: at most one entry per (cell, action, noise box)
        n_z = len(noise_boxes(robot, settings.lattice(grid), settings.intervals)[2])
        need += 2 * 16 * robot.n_actions * settings.subboxes ** 2 * grid.n_cells * n_z
    avail = available_memory() if memory is None else memory
    if avail is not None and need > 0.7 * avail:
        raise BoundError(f"the bound computation needs about {need / 2**20:,.0f} MiB, more than "
                         f"70 % of the {avail / 2**20:,.0f} MiB available; use larger cells, "
                         "fewer bounds.subboxes or bounds.mode: none")
    return robot, need
