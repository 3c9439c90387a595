"""Size limits checked before anything large is allocated (the ``max_cells`` parameter).

A grid's cell count follows from ``grid.size`` / ``grid.resolution`` alone, and a map's from its
header (an OccupancyGrid's ``info``, a PGM's header), so both are checked before any array is
made. The refusal says how many cells were asked for and what the tables would take
(:func:`table_bytes`: values and policy of every problem, plus the per-action working arrays of
one DP stage), so that a parameters file with tiny cells fails at once with the estimate
instead of with a MemoryError minutes later.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

from .config import ConfigError, ReachConfig
from .core.systems import system_spec

#: refuse tables whose estimate exceeds this fraction of the machine's memory
MEMORY_FRACTION = 0.7


class SizeError(ValueError):
    """A grid or map larger than the configured limit; the message gives the numbers."""


def grid_counts(cfg: ReachConfig) -> tuple[int, ...]:
    """Cells per axis of the configured grid (as :func:`reach_ros.model.build_grid`)."""
    res = cfg["grid.resolution"]
    counts = tuple(max(1, int(round(s / res))) for s in cfg["grid.size"])
    if system_spec(cfg["system.type"]).capabilities.heading_axis:
        counts += (int(cfg["grid.yaw_bins"]),)
    return counts


def table_bytes(cells: int, horizon: int, n_actions: int, n_problems: int) -> int:
    """Estimated peak bytes of the tables: per problem, values float64 (N + 1 stages) and policy
    int16 (N stages); plus float64 Q values of every action and two value arrays (one stage)."""
    per_problem = cells * ((horizon + 1) * 8 + horizon * 2)
    working = cells * 8 * (n_actions + 2)
    return n_problems * per_problem + working


def _actions(cfg: ReachConfig) -> int:
    return system_spec(cfg["system.type"]).count_actions(cfg)


def physical_memory() -> int | None:
    """Bytes of physical memory, or None where unknown."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def _mib(n: float) -> str:
    if n < 2**20:
        return f"{n / 2**10:,.0f} KiB"
    return f"{n / 2**20:,.0f} MiB" if n < 2**30 else f"{n / 2**30:,.1f} GiB"


def in_memory_bytes(cells: int, horizon: int, n_actions: int) -> int:
    """Estimated peak bytes of the in-memory DP and its ``.npz`` table.

    Parameters
    ----------
    cells : int
        Grid cells.
    horizon : int
        N.
    n_actions : int
        m.

    Returns
    -------
    int
        float64 values of every stage, int16 policies, and three (m x cells) float64
        Q-functions (this stage's, the pending one and the tie-break sum).
    """
    return int(cells) * (8 * (horizon + 1) + 2 * horizon + 3 * 8 * n_actions)


#: under ``compute.engine: auto``, the blocked DP from this in-memory estimate on
#: (:func:`in_memory_bytes`): the measured crossover above which it is both faster and smaller
#: than the in-memory DP (docs/benchmarks.md, "The default engine")
BLOCKED_FROM_BYTES = 2**30


def engine_decision(engine: str, cells: int, horizon: int, n_actions: int,
                    memory: int | None = None) -> tuple[str, str]:
    """The engine for the ``compute.engine`` setting, and why, in words for the log and the
    table's metadata.

    Parameters
    ----------
    engine : str
        ``auto``, ``memory`` or ``blocked``.
    cells, horizon, n_actions : int
        The problem's size.
    memory : int or None
        Available bytes (default: :func:`reach_ros.core.resources.available_memory`).

    Returns
    -------
    tuple of str
        ``memory`` or ``blocked``, and the reason. Under ``auto``: ``blocked`` when
        :func:`in_memory_bytes` reaches :data:`BLOCKED_FROM_BYTES` (where the blocked DP was
        measured faster, with a fraction of the memory and of the table's bytes) or half the
        available memory, else ``memory``.
    """
    if engine not in ("auto", "memory", "blocked"):
        raise ValueError(f"compute.engine must be auto, memory or blocked, got {engine!r}")
    if engine != "auto":
        return engine, f"compute.engine is {engine}"
    from .core.resources import available_memory

    need = in_memory_bytes(cells, horizon, n_actions)
    avail = available_memory() if memory is None else memory
    size = f"the in-memory DP would hold {_mib(need)} ({cells:,} cells, N = {horizon})"
    if need >= BLOCKED_FROM_BYTES:
        return "blocked", (f"auto: {size}, at least {_mib(BLOCKED_FROM_BYTES)}, where the "
                           "blocked DP is faster and smaller")
    if avail is not None and need > avail / 2:
        return "blocked", f"auto: {size}, more than half the {_mib(avail)} available"
    return "memory", (f"auto: {size}, below {_mib(BLOCKED_FROM_BYTES)}, where the in-memory DP "
                      "is as fast")


def choose_engine(engine: str, cells: int, horizon: int, n_actions: int,
                  memory: int | None = None) -> str:
    """``memory`` or ``blocked`` for the ``compute.engine`` setting (:func:`engine_decision`
    without the reason)."""
    return engine_decision(engine, cells, horizon, n_actions, memory)[0]


def _stencil_kernel(cfg: ReachConfig) -> bool:
    """Whether the configured kernel is a stencil (finite reach), which the blocked DP needs:
    the heading robot's ``auto`` kernel, or ``stencil`` / ``quadrature`` asked for by name."""
    method = cfg["kernel.method"]
    return method in ("stencil", "quadrature") or (
        method == "auto" and cfg["system.type"] == "heading_robot")


def configured_decision(cfg: ReachConfig, cells: int,
                        memory: int | None = None) -> tuple[str, str]:
    """The engine of a configuration and why: ``blocked`` only for ``method: dp`` on an (x, y)
    grid and, under ``auto``, only for a stencil kernel and without sound bounds
    (``bounds.mode``: they are computed in memory).

    Parameters
    ----------
    cfg : ReachConfig
        The configuration.
    cells : int
        Grid cells.
    memory : int or None
        Available bytes (default: measured).

    Returns
    -------
    tuple of str
        ``memory`` or ``blocked``, and the reason.

    Raises
    ------
    ConfigError
        ``compute.engine: blocked`` for a system without the blocked DP (the unicycle).
    """
    engine = cfg["compute.engine"]
    why = system_spec(cfg["system.type"]).capabilities.refusal("blocked_dp")
    if why is not None:
        if engine == "blocked":
            raise ConfigError(cfg.source, "compute.engine",
                              f"auto or memory for system.type {cfg['system.type']} ({why})")
        return "memory", f"{cfg['system.type']} tables are computed in memory ({why})"
    if cfg["method"] != "dp":
        return "memory", f"method {cfg['method']} has no blocked form"
    if engine == "auto" and cfg["bounds.mode"] != "none":
        return "memory", "auto: sound bounds (bounds.mode) are computed in memory"
    if engine == "auto" and not _stencil_kernel(cfg):
        return "memory", "auto: the blocked DP needs a stencil kernel"
    return engine_decision(engine, cells, cfg["horizon"], _actions(cfg), memory)


def configured_engine(cfg: ReachConfig, cells: int, memory: int | None = None) -> str:
    """``memory`` or ``blocked`` for a configuration (:func:`configured_decision` without the
    reason)."""
    return configured_decision(cfg, cells, memory)[0]


#: bytes per cell the blocked DP holds besides the later stages' sum (measured, see below)
BLOCKED_CELL_BYTES = 170
#: bytes the blocked DP holds whatever the grid: the blocks in flight (Q of a block of the
#: default side and its temporaries, per thread), the kernel build and the interpreter
BLOCKED_FIXED_BYTES = 2**30


def blocked_bytes(cells: int, n_actions: int) -> int:
    """Estimated peak bytes of the blocked DP of one problem
    (:mod:`reach_ros.core.solvers.blocked`).

    Parameters
    ----------
    cells : int
        Grid cells.
    n_actions : int
        m.

    Returns
    -------
    int
        The later stages' sum of the tie rule, m float64 per cell (the worst case: every
        block reached by V), plus :data:`BLOCKED_CELL_BYTES` per cell (the driver's V_{k+1},
        its padded copy, V_k and mu; the candidates; the masks and the blocks' kernels) and
        :data:`BLOCKED_FIXED_BYTES`: 4.2 GB at 1e7 cells and m = 18, the peak measured where
        every block holds the sum (``invariance_max``; a reach-avoid site where V reaches a
        corner peaked at 2.2 GB); docs/benchmarks.md, "Large sites".
    """
    return int(cells) * (8 * n_actions + BLOCKED_CELL_BYTES) + BLOCKED_FIXED_BYTES


def check_grid(cfg: ReachConfig, memory: int | None = None) -> int:
    """The configured grid's cell count; :class:`ConfigError` (naming ``grid.resolution``) when
    it exceeds ``max_cells`` or the tables' estimate exceeds 70 % of the memory (for the
    blocked engine, :func:`blocked_bytes`: its tables are on disk)."""
    counts = grid_counts(cfg)
    cells = 1
    for c in counts:
        cells *= c
    m = _actions(cfg)
    blocked = configured_engine(cfg, cells, memory) == "blocked"
    # the blocked DP writes its tables to disk and solves one problem at a time
    est = blocked_bytes(cells, m) if blocked else table_bytes(cells, cfg["horizon"], m,
                                                                len(cfg["problems"]))
    shape = " x ".join(str(c) for c in counts)
    what = (f"a grid of at most max_cells = {cfg['max_cells']:,} cells; grid.size "
            f"{list(cfg['grid.size'])} at resolution {cfg['grid.resolution']:g} m is {shape} = "
            f"{cells:,} cells (tables estimated at {_mib(est)})")
    if cells > cfg["max_cells"]:
        raise ConfigError(cfg.source, "grid.resolution", what)
    memory = physical_memory() if memory is None else memory
    if memory and est > MEMORY_FRACTION * memory:
        raise ConfigError(cfg.source, "grid.resolution",
                          f"tables that fit in memory: {shape} = {cells:,} cells with N = "
                          f"{cfg['horizon']} are estimated at {_mib(est)}, more than "
                          f"{MEMORY_FRACTION:.0%} of the {_mib(memory)} of this machine"
                          + ("" if blocked else
                             " (compute.engine blocked keeps the tables on disk)"))
    return cells


def check_map_size(counts: Sequence[int], max_cells: int, what: str = "map") -> int:
    """``width x height`` of a map; :class:`SizeError` if above ``max_cells`` (nothing read)."""
    cells = 1
    for c in counts:
        cells *= int(c)
    if cells > max_cells:
        shape = " x ".join(str(int(c)) for c in counts)
        raise SizeError(f"{what} of {shape} = {cells:,} cells is larger than max_cells = "
                        f"{max_cells:,} (about {_mib(cells)} as int8; raise max_cells to "
                        "accept it)")
    return cells


#: row passes per cell of ``max_cells`` that inflating a map may cost (a map of max_cells cells
#: inflated by up to 31 rows each way: well under a second or two of numpy)
INFLATION_PASSES = 64


def check_inflation(counts: Sequence[int], resolution: Sequence[float], radius: float,
                    max_cells: int, what: str = "map") -> int:
    """The work of inflating a map of ``counts`` cells per (x, y) axis by ``radius``
    (:func:`reach_ros.core.regions.inflation_work`); :class:`SizeError` before any of it is
    done when it exceeds ``INFLATION_PASSES x max_cells``, or when the footprint of the
    robot's disc on the map's raster alone exceeds ``max_cells`` cells."""
    from .core.regions import inflation_reach, inflation_work

    if radius == 0:
        return 0
    kx, ky = (inflation_reach(float(r), radius) for r in resolution[:2])
    footprint = (2 * kx + 1) * (2 * ky + 1)
    if footprint > max_cells:
        raise SizeError(f"{what}: robot.radius {radius:g} m covers {2 * kx + 1} x {2 * ky + 1}"
                        f" = {footprint:,} cells at the map's resolution "
                        f"{float(resolution[0]):g} m, more than max_cells = {max_cells:,} "
                        "(a map this fine for this robot: coarsen it or raise max_cells)")
    work = inflation_work(tuple(counts), tuple(resolution), radius)
    if work > INFLATION_PASSES * max_cells:
        cells = int(math.prod(int(c) for c in counts))
        raise SizeError(f"{what}: inflating {cells:,} cells by robot.radius {radius:g} m at "
                        f"{float(resolution[0]):g} m takes {2 * ky + 1} row passes per cell "
                        f"({work:,} operations), more than {INFLATION_PASSES} x max_cells = "
                        f"{INFLATION_PASSES * max_cells:,} (coarsen the map or raise "
                        "max_cells)")
    return work
