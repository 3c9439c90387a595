"""Reproduction of the paper's room example and a side-by-side with Storm (``reach-ros reproduce``).

Schmid & Lygeros, "Probabilistic Reachability and Invariance Computation of Stochastic Systems
using Linear Programming", section 5: a robot turns to a commanded heading and drives 3 m with
N(0, pi/5) heading noise in a 50 m x 50 m room with interior walls and a target in the top-left
corner (``config/paper_room.yaml``). The paper reports

1. reach-avoid value maps at k = N-3, N-20, N-30, N-40, N-100 (N = 100) for gridding (1 m
   cells) and for the RBF approximation (15 x 15 centres, eps = 15/50, 800 states, 30 inputs,
   15 noise samples);
2. the two-norm distance, evaluated at 100 x 100 points, of Grid25, Grid50, Grid75 and
   RBF5..RBF20 to Grid100 over 20 steps;
3. the time of 20 steps: Grid100 90 s, Grid25 4 s, RBF5 27 s, RBF20 5355 s (laptop i7).

This module recomputes all three, plus (4) a check of the gridded MDP against the Storm model
checker (:mod:`reach_ros.experiments.storm`). It only computes and returns data structures;
``reach_ros.cli.reproduce`` writes the files and figures.

Naming: ``GridN`` is N x N cells on the room (Grid25 = 2 m cells ... Grid100 = 0.5 m cells);
``RBFn`` is an n x n lattice of Gaussian RBF centres with eps = n / 50 1/m, i.e. the paper's
eps = 15/50 for 15 x 15 centres scaled so that the basis overlap stays the same (our reading:
the paper gives eps only for 15 x 15). "Evaluated at 100 x 100 points" means the cell centres
of Grid100: a gridded table is looked up there (value of the containing cell), an RBF table is
evaluated there directly. Time: V at horizon h = N - k is ``values[N - h]``
(docs/design.md, section 3).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import ConfigError, ReachConfig, load_params_file
from ..core.grid import Grid
from ..core.kernels import monte_carlo_kernel
from ..core.problems import PROBLEMS
from ..core.solvers.dp import solve_dp
from ..core.solvers.instance import ProblemInstance
from ..core.tables import ValueTable
from ..model import Model, build_model, solve
from .common import PAPER_SECONDS, cold_and_warm, paper_params_file, two_norm_errors

Log = Callable[[str], None]

#: the steps-to-go N - k of the paper's value-map figure
PAPER_MAP_STEPS: tuple[int, ...] = (3, 20, 30, 40, 100)


@dataclass(frozen=True)
class RbfSampling:
    """Scenario sizes of the RBF LP per stage (the paper: 800 states, 30 inputs, 15 noises)."""

    states: int = 800
    inputs: int = 30
    noise_samples: int = 15
    seed: int = 0


@dataclass(frozen=True)
class ReproSettings:
    """What ``reach-ros reproduce`` computes; :meth:`full` is the paper's setting."""

    params_file: str
    problem: str = "reach_avoid_max"
    map_horizon: int = 100
    map_steps: tuple[int, ...] = PAPER_MAP_STEPS
    map_cells: int = 50
    map_rbf_centres: int = 15
    map_rbf_sampling: RbfSampling = RbfSampling()
    error_horizon: int = 20
    reference_cells: int = 100
    grid_cells: tuple[int, ...] = (25, 50, 75)
    rbf_centres: tuple[int, ...] = (5, 10, 15, 20)
    rbf_sampling: RbfSampling = RbfSampling()
    paper_kernel_timing: bool = True
    cold_timing: bool = True
    storm_cells: tuple[int, ...] = (50, 100)
    storm_horizon: int = 100
    storm_problems: tuple[str, ...] = PROBLEMS
    storm: bool = True
    quick: bool = False

    @classmethod
    def full(cls, params_file: str | os.PathLike | None = None) -> ReproSettings:
        """The paper's sizes (about 5-10 minutes on a 2-core machine)."""
        return cls(str(params_file or paper_params_file()))

    @classmethod
    def quick_settings(cls, params_file: str | os.PathLike | None = None) -> ReproSettings:
        """A reduced run (well under a minute): same figures and tables, smaller samples.

        The grids are the paper's (they are cheap). The RBF LPs use 300 states, 18 inputs (all
        headings) and 5 noise samples per stage; the value maps are N = 20 with 10 x 10 centres
        (15 x 15 needs more sampled states than 300 to be a fair fit), the error figure stops
        at 10 steps with RBF5 and RBF10; the per-cell Monte Carlo kernel timing is skipped;
        Storm checks Grid25 and Grid50 at N = 20.
        """
        small = RbfSampling(states=300, inputs=18, noise_samples=5)
        return cls(
            str(params_file or paper_params_file()),
            map_horizon=20,
            map_steps=(3, 20),
            map_rbf_centres=10,
            map_rbf_sampling=small,
            error_horizon=10,
            rbf_centres=(5, 10),
            rbf_sampling=small,
            paper_kernel_timing=False,
            storm_cells=(25, 50),
            storm_horizon=20,
            quick=True,
        )

    def to_dict(self) -> dict:
        return asdict(self)


# -- results ------------------------------------------------------------------------------


@dataclass
class ValueMaps:
    """The value-map figure: one row per method, one column per steps-to-go."""

    horizon: int
    steps: tuple[int, ...]
    grid: Grid
    rows: dict[str, np.ndarray]  # row title -> (len(steps), ny, nx) values at those steps
    seconds: dict[str, float]
    walls: list[tuple[float, float, float, float]]
    target: list[tuple[float, float, float, float]]
    room: tuple[float, float, float, float]


@dataclass
class ErrorCurves:
    """Two-norm distance to the reference at its cell centres, per steps-to-go 0..H."""

    reference: str
    horizons: np.ndarray
    errors: dict[str, np.ndarray]
    n_points: int


@dataclass
class MethodTiming:
    """Seconds of the 20-step computation of one method on this machine.

    ``cold_seconds`` and ``warm_seconds`` come from a fresh process (build + first solve, then a
    second solve); the in-run numbers below may profit from earlier runs of the same sizes.
    For a grid, ``kernel_seconds`` + ``solve_seconds`` is our configured path (stencil kernel,
    FFT DP) and ``paper_path_*`` the paper's construction (1000 Monte Carlo samples for every
    state-action pair, CSR mat-vec DP), when measured. For an RBF, the kernel is 0 (the LP
    samples the dynamics itself) and the solve is the stage-wise LP, evaluation included.
    """

    name: str
    family: str
    size: int
    steps: int
    kernel_seconds: float
    solve_seconds: float
    paper_path_kernel_seconds: float | None = None
    paper_path_solve_seconds: float | None = None
    paper_seconds: float | None = None
    #: model build + first solve in a fresh process (every lazy kernel preparation included)
    cold_seconds: float | None = None
    #: a second solve on the same model in that process
    warm_seconds: float | None = None

    @property
    def total_seconds(self) -> float:
        return self.kernel_seconds + self.solve_seconds

    @property
    def paper_path_seconds(self) -> float | None:
        if self.paper_path_kernel_seconds is None or self.paper_path_solve_seconds is None:
            return None
        return self.paper_path_kernel_seconds + self.paper_path_solve_seconds

    @property
    def like_for_like_seconds(self) -> float:
        """Ours by the paper's construction where measured, else our configured path."""
        pp = self.paper_path_seconds
        return self.total_seconds if pp is None else pp

    @property
    def ratio(self) -> float | None:
        """Paper's reported seconds / ours (like for like): > 1 means faster here."""
        if self.paper_seconds is None or self.like_for_like_seconds <= 0:
            return None
        return self.paper_seconds / self.like_for_like_seconds

    @property
    def ratio_cold(self) -> float | None:
        """Paper's reported seconds / our cold seconds (fresh process, build + first solve)."""
        if self.paper_seconds is None or not self.cold_seconds:
            return None
        return self.paper_seconds / self.cold_seconds

    @property
    def ratio_configured(self) -> float | None:
        """Paper's reported seconds / our configured path (stencil kernel for the grids)."""
        if self.paper_seconds is None or self.total_seconds <= 0:
            return None
        return self.paper_seconds / self.total_seconds

    def to_dict(self) -> dict:
        return {**asdict(self), "total_seconds": self.total_seconds,
                "paper_path_seconds": self.paper_path_seconds,
                "like_for_like_seconds": self.like_for_like_seconds, "ratio": self.ratio,
                "ratio_cold": self.ratio_cold,
                "ratio_configured": self.ratio_configured}


@dataclass
class Findings:
    """The paper's qualitative claims about the error figure, evaluated on our numbers.

    ``mean_errors`` is each method's two-norm error averaged over steps 1..H (the area under its
    curve over H): our curves rise and then fall again once the values saturate towards 1, so
    a single step is a poor summary. A family's *spread* is max - min of its members' mean
    errors (its sensitivity to the density of cells or centres), the *ratio* max / min.
    """

    mean_errors: dict[str, float]
    peak_step: dict[str, int]  # the N - k with the largest error
    errors_grow: dict[str, bool]  # error after min(10, H) steps exceeds the error after one
    errors_monotone: dict[str, bool]  # non-decreasing over steps 1..H
    finer_grids_closer: bool  # at every step >= 1, a finer grid is closer to the reference
    grid_spread: float
    rbf_spread: float
    grid_ratio: float
    rbf_ratio: float
    grid_spread_last: float  # max - min of the errors at the last step, grids
    rbf_spread_last: float  # the same for the RBFs
    grid_less_sensitive: bool  # grid_spread < rbf_spread (the paper's claim)
    rbf_density_helps: bool  # the most centres have a smaller mean error than the fewest
    best_grid: str  # smallest mean error
    best_rbf: str

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ReproResult:
    settings: ReproSettings
    value_maps: ValueMaps
    errors: ErrorCurves
    timings: list[MethodTiming]
    findings: Findings
    aligned_errors: ErrorCurves | None = None
    aligned_findings: Findings | None = None
    aligned_walls: list[float] = field(default_factory=list)
    storm: list = field(default_factory=list)  # list[reach_ros.experiments.storm.StormComparison]
    storm_skipped: str | None = None
    storm_kernel_seconds: dict[str, float] = field(default_factory=dict)
    machine: dict = field(default_factory=dict)
    seconds: float = 0.0


# -- building blocks ----------------------------------------------------------------------


def room_size(cfg: ReachConfig) -> float:
    """Side of the (square) room in metres, from ``grid.size``."""
    sx, sy = cfg["grid.size"]
    if abs(sx - sy) > 1e-9:
        raise ConfigError(cfg.source, "grid.size", "a square room for the reproduction",
                          cfg["grid.size"])
    return float(sx)


def grid_config(cfg: ReachConfig, cells: int) -> ReachConfig:
    """``cfg`` with ``cells`` x ``cells`` cells on the room (GridN)."""
    return cfg.replace(**{"grid.resolution": room_size(cfg) / cells})


def rbf_config(
    cfg: ReachConfig, centres: int, eval_cells: int, sampling: RbfSampling
) -> ReachConfig:
    """``cfg`` for RBFn: n x n centres, eps = n / room size, evaluated on an eval_cells grid."""
    size = room_size(cfg)
    return cfg.replace(**{
        "grid.resolution": size / eval_cells,
        "rbf.centres": [int(centres), int(centres)],
        "rbf.epsilon": centres / size,
        "rbf.states": sampling.states,
        "rbf.inputs": sampling.inputs,
        "rbf.noise_samples": sampling.noise_samples,
        "rbf.seed": sampling.seed,
    })


def _boxes(flat: list[float]) -> list[tuple[float, float, float, float]]:
    return [tuple(float(v) for v in flat[i:i + 4]) for i in range(0, len(flat), 4)]


def solve_grid(
    cfg: ReachConfig, cells: int, problem: str, horizon: int
) -> tuple[Model, ValueTable]:
    """GridN solved by DP with the configured kernel; times in the table's metadata."""
    model = build_model(grid_config(cfg, cells))
    return model, solve(model, problem, horizon, "dp")


def solve_rbf_table(cfg: ReachConfig, centres: int, eval_cells: int, sampling: RbfSampling,
                    problem: str, horizon: int) -> ValueTable:
    """RBFn solved by the stage-wise RBF LP (``reach_ros.core.solvers.rbf``), evaluated on a
    grid."""
    model = build_model(rbf_config(cfg, centres, eval_cells, sampling))
    return solve(model, problem, horizon, "rbf")


def paper_path_seconds(model: Model, problem: str, horizon: int) -> tuple[float, float]:
    """Time of the paper's construction on ``model``'s grid: per-cell MC kernel, CSR DP.

    ``kernel.samples`` independent draws for every state-action pair (the paper's 1000), then
    ``horizon`` DP steps as sparse mat-vecs. Single run each, ``time.perf_counter``.
    """
    cfg = model.config
    t0 = time.perf_counter()
    kernel = monte_carlo_kernel(model.system, model.grid, cfg["kernel.samples"], cfg["kernel.seed"])
    k_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    solve_dp(ProblemInstance.of(problem, kernel, model.safe_mask, model.target_mask, horizon))
    return k_s, time.perf_counter() - t0


def compute_findings(errors: ErrorCurves) -> Findings:
    """Evaluate the paper's qualitative claims (see :class:`Findings`) on ``errors``."""
    grids = sorted((n for n in errors.errors if n.startswith("Grid")), key=lambda n: int(n[4:]))
    rbfs = sorted((n for n in errors.errors if n.startswith("RBF")), key=lambda n: int(n[3:]))
    curves = errors.errors
    mean = {n: float(np.mean(e[1:])) if len(e) > 1 else 0.0 for n, e in curves.items()}
    peak = {n: int(np.argmax(e)) for n, e in curves.items()}
    grow, mono = {}, {}
    for name, e in curves.items():
        tol = 1e-12 * max(1.0, float(np.max(e)))
        grow[name] = bool(len(e) > 2 and e[min(10, len(e) - 1)] > e[1] + tol)
        mono[name] = bool(np.all(np.diff(e[1:]) >= -tol))
    finer = True
    for coarse, fine in zip(grids, grids[1:]):
        finer &= bool(np.all(curves[fine][1:] < curves[coarse][1:]))

    def spread(values: list[float]) -> tuple[float, float]:
        v = np.asarray(values) if values else np.zeros(1)
        lo = float(v.min())
        return float(v.max() - lo), (float(v.max() / lo) if lo > 0 else float("inf"))

    g_spread, g_ratio = spread([mean[n] for n in grids])
    r_spread, r_ratio = spread([mean[n] for n in rbfs])
    g_last = spread([curves[n][-1] for n in grids])[0]
    r_last = spread([curves[n][-1] for n in rbfs])[0]
    best = lambda names: min(names, key=lambda n: mean[n]) if names else ""
    helps = bool(len(rbfs) > 1 and mean[rbfs[-1]] < mean[rbfs[0]])
    return Findings(mean, peak, grow, mono, finer, g_spread, r_spread, g_ratio, r_ratio, g_last,
                    r_last, bool(g_spread < r_spread), helps, best(grids), best(rbfs))


def machine_info() -> dict:
    """Where the timings were taken."""
    import numpy
    import scipy

    info = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
    }
    try:
        from importlib.metadata import version

        info["highspy"] = version("highspy")
    except Exception:  # noqa: BLE001 - informational only
        pass
    return info


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


# -- the reproduction ---------------------------------------------------------------------


def value_maps(settings: ReproSettings, cfg: ReachConfig, log: Log) -> ValueMaps:
    """Part 1: gridding (1 m cells) and RBF value maps at the paper's steps-to-go."""
    n = settings.map_horizon
    steps = tuple(h for h in settings.map_steps if h <= n)
    log(f"value maps: Grid{settings.map_cells} DP, N = {n}")
    _, grid_table = solve_grid(cfg, settings.map_cells, settings.problem, n)
    nc = settings.map_rbf_centres
    log(f"value maps: RBF{nc} LP, N = {n} (the slow part)")
    rbf_table = solve_rbf_table(cfg, nc, settings.map_cells, settings.map_rbf_sampling,
                                settings.problem, n)
    res = room_size(cfg) / settings.map_cells
    grid_title = f"discretisation ({res:g} m cells)"
    rbf_title = f"RBFs ({nc} x {nc} centres)"
    rows = {
        grid_title: np.stack([grid_table.values_at(h) for h in steps]),
        rbf_title: np.stack([rbf_table.values_at(h) for h in steps]),
    }
    seconds = {grid_title: float(grid_table.metadata["compute_seconds"]),
               rbf_title: float(rbf_table.metadata["compute_seconds"])}
    gx0, gy0 = cfg["grid.origin"]
    size = room_size(cfg)
    return ValueMaps(n, steps, grid_table.grid, rows, seconds, _boxes(cfg["obstacles.boxes"]),
                     _boxes(cfg["target.boxes"]), (gx0, gy0, gx0 + size, gy0 + size))


def error_curves(settings: ReproSettings, cfg: ReachConfig,
                 log: Log) -> tuple[ErrorCurves, list[MethodTiming]]:
    """Parts 2 and 3: distances to Grid100 over 0..H steps and each method's H-step time."""
    h = settings.error_horizon
    ref_name = f"Grid{settings.reference_cells}"
    tables: dict[str, ValueTable] = {}
    timings: list[MethodTiming] = []
    for cells in (*settings.grid_cells, settings.reference_cells):
        name = f"Grid{cells}"
        log(f"errors: {name} DP, N = {h}")
        model, table = solve_grid(cfg, cells, settings.problem, h)
        tables[name] = table
        t = MethodTiming(name, "grid", cells, h, model.kernel_seconds,
                         float(table.metadata["compute_seconds"]),
                         paper_seconds=PAPER_SECONDS.get(name))
        _cold_warm(t, settings, {"grid.resolution": room_size(cfg) / cells}, "dp", h, log)
        if settings.paper_kernel_timing and name in PAPER_SECONDS:
            log(f"timing: {name} with the paper's per-cell Monte Carlo kernel")
            t.paper_path_kernel_seconds, t.paper_path_solve_seconds = paper_path_seconds(
                model, settings.problem, h)
        timings.append(t)
    for centres in settings.rbf_centres:
        name = f"RBF{centres}"
        log(f"errors: {name} LP, N = {h}")
        table = solve_rbf_table(cfg, centres, settings.reference_cells, settings.rbf_sampling,
                                settings.problem, h)
        tables[name] = table
        t = MethodTiming(name, "rbf", centres, h, 0.0, float(table.metadata["compute_seconds"]),
                         paper_seconds=PAPER_SECONDS.get(name))
        changes = {k: v for k, v in rbf_config(cfg, centres, settings.reference_cells,
                                               settings.rbf_sampling).params.items()
                   if k.startswith(("rbf.", "grid.resolution"))}
        _cold_warm(t, settings, changes, "rbf", h, log)
        timings.append(t)
    reference = tables[ref_name]
    errors = {name: two_norm_errors(t, reference, h) for name, t in tables.items()
              if name != ref_name}
    curves = ErrorCurves(ref_name, np.arange(h + 1), errors, reference.grid.n_cells)
    return curves, timings


def _cold_warm(timing: MethodTiming, settings: ReproSettings, changes: dict, method: str,
               horizon: int, log: Log) -> None:
    """Fill in ``timing``'s cold and warm seconds from a fresh process."""
    if not settings.cold_timing:
        return
    log(f"timing: {timing.name} cold and warm in a fresh process")
    out = cold_and_warm(settings.params_file, changes, settings.problem, horizon, method)
    # the RBF LP samples the dynamics itself: the model's kernel is not part of its time
    timing.cold_seconds = out["first_solve_s"] if method == "rbf" else out["cold_s"]
    timing.warm_seconds = out["warm_s"]


def snapped_walls(cfg: ReachConfig, lattice: float) -> list[float]:
    """``obstacles.boxes`` grown outwards to the ``lattice`` (metres), flat."""
    out = []
    for x0, y0, x1, y1 in _boxes(cfg["obstacles.boxes"]):
        out += [np.floor(x0 / lattice) * lattice, np.floor(y0 / lattice) * lattice,
                np.ceil(x1 / lattice) * lattice, np.ceil(y1 / lattice) * lattice]
    return [float(v) for v in out]


def aligned_error_curves(settings: ReproSettings, cfg: ReachConfig, log: Log) -> ErrorCurves:
    """The grids' error curves with the walls snapped outwards to the coarsest grid's cells.

    On the configured room a 1 m wall is represented differently by each grid (cells are
    represented by their centres: Grid25 loses two of the three walls, Grid75 makes them 2/3 m
    or 4/3 m thick). Snapping the walls to the coarsest cell lattice gives every grid of the
    figure the same geometry, so the remaining distance is the discretisation of the dynamics
    alone. Grids only (cheap); the RBFs see the continuous walls anyway.
    """
    cells = (*settings.grid_cells, settings.reference_cells)
    lattice = room_size(cfg) / min(cells)
    snapped = cfg.replace(**{"obstacles.boxes": snapped_walls(cfg, lattice)})
    h = settings.error_horizon
    log(f"errors: grids with the walls snapped to the {lattice:g} m lattice")
    tables = {f"Grid{c}": solve_grid(snapped, c, settings.problem, h)[1] for c in cells}
    ref_name = f"Grid{settings.reference_cells}"
    ref = tables.pop(ref_name)
    errors = {name: two_norm_errors(t, ref, h) for name, t in tables.items()}
    return ErrorCurves(ref_name, np.arange(h + 1), errors, ref.grid.n_cells)


def storm_side_by_side(settings: ReproSettings, cfg: ReachConfig, log: Log):
    """Part 4: our kernel + DP against Storm's model build + check on each GridN."""
    from .storm import compare_with_storm

    out, kernel_seconds = [], {}
    n = settings.storm_horizon
    check_h = tuple(sorted({1, min(20, n), n}))
    for cells in settings.storm_cells:
        name = f"Grid{cells}"
        log(f"storm: {name}, N = {n}, {len(settings.storm_problems)} problems")
        model = build_model(grid_config(cfg, cells))
        kernel_seconds[name] = model.kernel_seconds
        out.append(compare_with_storm(model.kernel, model.safe_mask, model.target_mask, n,
                                      settings.storm_problems, check_h))
    return out, kernel_seconds


def run_reproduction(settings: ReproSettings, log: Log | None = None) -> ReproResult:
    """Everything of ``reach-ros reproduce``; see the module docstring."""
    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    cfg = load_params_file(settings.params_file).with_paper_semantics()
    maps = value_maps(settings, cfg, log)
    errors, timings = error_curves(settings, cfg, log)
    findings = compute_findings(errors)
    result = ReproResult(settings, maps, errors, timings, findings, machine=machine_info())
    result.aligned_errors = aligned_error_curves(settings, cfg, log)
    result.aligned_findings = compute_findings(result.aligned_errors)
    cells = (*settings.grid_cells, settings.reference_cells)
    result.aligned_walls = snapped_walls(cfg, room_size(cfg) / min(cells))
    if settings.storm:
        from .storm import StormUnavailable, stormpy_version

        try:
            result.machine["stormpy"] = stormpy_version()
            result.storm, result.storm_kernel_seconds = storm_side_by_side(settings, cfg, log)
        except StormUnavailable as exc:
            result.storm_skipped = str(exc)
            log(f"storm: skipped: {exc}")
    else:
        result.storm_skipped = "disabled (--no-storm)"
    if hasattr(os, "getloadavg"):  # other work on the machine skews the timings
        result.machine["load_average_1_5_15_min"] = [round(v, 2) for v in os.getloadavg()]
    result.seconds = time.perf_counter() - t0
    return result


def with_overrides(settings: ReproSettings, **changes) -> ReproSettings:
    """A copy of ``settings`` with some fields changed."""
    return replace(settings, **changes)
