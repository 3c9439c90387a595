"""Size limits checked before anything large is allocated (the ``max_cells`` parameter).

A grid's cell count follows from ``grid.size`` / ``grid.resolution`` alone, and a map's from its
header (an OccupancyGrid's ``info``, a PGM's header), so both are checked before any array is
made. The refusal says how many cells were asked for and what the tables would take
(:func:`table_bytes`: values and policy of every problem, plus the per-action working arrays of
one DP stage), so that a parameters file with tiny cells fails at once with the estimate
instead of with a MemoryError minutes later.
"""

from __future__ import annotations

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


def choose_engine(engine: str, cells: int, horizon: int, n_actions: int,
                  memory: int | None = None) -> str:
    """``memory`` or ``blocked`` for the ``compute.engine`` setting.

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
    str
        ``blocked`` under ``auto`` when :func:`in_memory_bytes` exceeds half the available
        memory, else ``memory``.
    """
    if engine not in ("auto", "memory", "blocked"):
        raise ValueError(f"compute.engine must be auto, memory or blocked, got {engine!r}")
    if engine != "auto":
        return engine
    from .core.resources import available_memory

    avail = available_memory() if memory is None else memory
    if avail is None:
        return "memory"
    return "blocked" if in_memory_bytes(cells, horizon, n_actions) > avail / 2 else "memory"


def configured_engine(cfg: ReachConfig, cells: int, memory: int | None = None) -> str:
    """The engine of a configuration: ``blocked`` only for ``method: dp`` on an (x, y) grid and,
    under ``auto``, only without sound bounds (``bounds.mode``: they are computed in memory).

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
    str
        ``memory`` or ``blocked``.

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
        return "memory"
    if cfg["method"] != "dp" or (engine == "auto" and cfg["bounds.mode"] != "none"):
        return "memory"
    return choose_engine(engine, cells, cfg["horizon"], _actions(cfg), memory)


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
