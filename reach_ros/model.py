"""From validated parameters to core objects and solved tables (no ROS imports).

``build_model`` makes the grid, system, regions, masks, kernel and solver settings once;
``solve`` computes one problem's :class:`ValueTable` by the configured method, reusing the
model's kernel. Where the problem's continue set (grown by the kernel's reach) covers only
part of the grid, ``solve`` works on that box alone and embeds the table back
(:mod:`reach_ros.core.solvers.crop`): the same values and policies, for every solver and both path
semantics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .config import ConfigError, ReachConfig, parse_polygon
from .core.grid import Grid, heading_grid
from .core.kernels import (
    SPARSE_BACKEND_MAX_CELLS,
    Kernel,
    StencilKernel,
    SweptStencilKernel,
    build_kernel,
)
from .core.problems import Problem
from .core.regions import (
    Box,
    HeadingWindow,
    Nothing,
    OccupancyRegion,
    Planar,
    Polygon,
    Region,
    Union,
    cell_classes,
    erode,
    inflate,
)
from .core.solvers.crop import Crop, crop_to_continue_set, describe_crop
from .core.solvers.dp import solve_dp
from .core.solvers.instance import ContinuousInstance, ProblemInstance, Progress
from .core.solvers.lp import LPSettings
from .core.solvers.rbf import RBFSettings
from .core.systems import System, system_spec
from .core.tables import ValueTable
from .frames import interface_actions
from .limits import SizeError, check_grid, check_inflation, configured_decision, grid_counts
from .mapio import OccupancyMap, load_map_yaml


@dataclass
class Model:
    """Everything the solvers need, built once per configuration/environment."""

    config: ReachConfig
    grid: Grid
    system: System
    safe_region: Region
    target_region: Region
    safe_mask: np.ndarray
    target_mask: np.ndarray
    kernel: Kernel
    kernel_seconds: float
    environment_key: str = ""
    lp_settings: LPSettings = field(default_factory=LPSettings)
    rbf_settings: RBFSettings = field(default_factory=RBFSettings)
    #: kernels on the boxes of :func:`solve`'s crops, by box
    cropped_kernels: dict = field(default_factory=dict, repr=False)
    #: what makes the problem trivial (:func:`environment_warnings`), logged and in diagnostics
    warnings: tuple[str, ...] = ()

    def instance(self, problem: str | Problem, horizon: int) -> ProblemInstance:
        """``problem`` over ``horizon`` steps on the whole grid: what every grid solver takes
        (:func:`problem_instance` adds the crop that :func:`solve` uses)."""
        return ProblemInstance.of(problem, self.kernel, self.safe_mask, self.target_mask, horizon)

    def continuous_instance(self, problem: str | Problem, horizon: int) -> ContinuousInstance:
        """``problem`` over ``horizon`` steps on the continuous system and regions, tabled on
        the whole grid: what the RBF approximation and the sound bounds take."""
        return ContinuousInstance.of(
            problem, self.system, self.safe_region, self.target_region, self.grid, horizon
        )


def lp_settings(cfg: ReachConfig) -> LPSettings:
    """The LP solver's settings from the ``lp.*`` parameters (stage-wise; ``solve`` picks joint)."""
    return LPSettings(weights=cfg["lp.weights"], max_nonzeros=cfg["lp.max_nonzeros"],
                      time_limit=cfg["lp.time_limit"])


def rbf_settings(cfg: ReachConfig) -> RBFSettings:
    """The RBF approximation's settings from the ``rbf.*``, path and substeps parameters."""
    return RBFSettings(centres=tuple(cfg["rbf.centres"]), epsilon=cfg["rbf.epsilon"],
                       states=cfg["rbf.states"], inputs=cfg["rbf.inputs"],
                       noise_samples=cfg["rbf.noise_samples"], seed=cfg["rbf.seed"],
                       form=cfg["rbf.form"], path=cfg["safety.path"],
                       substeps=cfg["system.substeps"])


def build_grid(cfg: ReachConfig) -> Grid:
    """The (x, y) grid, or the (x, y, yaw) grid of a system with a heading axis
    (``grid.yaw_bins``); the cell counts are :func:`reach_ros.limits.grid_counts`'s."""
    res = cfg["grid.resolution"]
    planar = Grid(tuple(cfg["grid.origin"]), (res, res), grid_counts(cfg)[:2])
    if system_spec(cfg["system.type"]).capabilities.heading_axis:
        return heading_grid(planar, cfg["grid.yaw_bins"])
    return planar


def build_system(cfg: ReachConfig) -> System:
    """The configured model, built by its :class:`reach_ros.core.systems.SystemSpec`."""
    return system_spec(cfg["system.type"]).build(cfg)


def _boxes(flat: list[float], source: str, name: str) -> list[Region]:
    out: list[Region] = []
    for i in range(0, len(flat), 4):
        x0, y0, x1, y1 = flat[i : i + 4]
        try:
            out.append(Box((x0, y0), (x1, y1)))
        except ValueError as exc:
            raise ConfigError(source, name, f"boxes with xmin < xmax and ymin < ymax ({exc})",
                              flat[i : i + 4]) from None
    return out


def _region(cfg: ReachConfig, prefix: str) -> list[Region]:
    parts = _boxes(cfg[f"{prefix}.boxes"], cfg.source, f"{prefix}.boxes")
    parts += [Polygon(tuple(parse_polygon(t))) for t in cfg[f"{prefix}.polygons"]]
    return parts


def resolve_path(cfg: ReachConfig, text: str) -> Path:
    """A file named in the parameters: absolute, relative to the cwd, or to the params file."""
    path = Path(text).expanduser()
    if path.is_absolute() or path.exists():
        return path
    return cfg.base_dir / path


def load_environment_map(cfg: ReachConfig) -> OccupancyMap | None:
    """The map_server map named by ``map.yaml_file``, or None."""
    if not cfg["map.yaml_file"]:
        return None
    return load_map_yaml(resolve_path(cfg, cfg["map.yaml_file"]), cfg["max_cells"])


def map_defines_grid(cfg: ReachConfig) -> bool:
    """Whether the environment map sets the grid: a map source (``map.yaml_file`` or
    ``map.topic``) and neither ``grid.origin`` nor ``grid.size`` given by the user."""
    return bool(cfg["map.yaml_file"] or cfg["map.topic"]) and not (
        cfg.is_given("grid.origin") or cfg.is_given("grid.size"))


def environment_config(cfg: ReachConfig, occupancy: OccupancyMap | None) -> ReachConfig:
    """``cfg`` with the grid of the map where the map defines it (:func:`map_defines_grid`):
    the map's origin and extent, at the map's resolution or at ``grid.resolution`` where
    that is given (a coarser grid over the same extent, rounded to whole cells)."""
    if occupancy is None or not map_defines_grid(cfg):
        return cfg
    g = occupancy.grid
    res = cfg["grid.resolution"] if cfg.is_given("grid.resolution") else float(g.resolution[0])
    size = [float(c * r) for c, r in zip(g.counts, g.resolution)]
    return cfg.replace(**{"grid.origin": [float(o) for o in g.origin], "grid.size": size,
                          "grid.resolution": res}).with_given(cfg.given)


def _extent(grid: Grid) -> str:
    (x0, y0), (x1, y1) = grid.origin[:2], grid.upper[:2]
    return f"x {x0:g}..{x1:g}, y {y0:g}..{y1:g}"


def overlap_hint(grid: Grid, occupancy: OccupancyMap) -> str:
    """Where the map and the grid lie, when they do not overlap ("" where they do)."""
    g, m = grid.planar(), occupancy.grid
    apart = any(hi <= mlo or mhi <= lo for lo, hi, mlo, mhi in
                zip(g.origin, g.upper, m.origin, m.upper))
    if not apart:
        return ""
    return (f"the map ({_extent(m)}) and the grid ({_extent(g)}) do not overlap: set the grid "
            "from the map (leave grid.origin / grid.size unset) or move grid.origin")


def environment_warnings(cfg: ReachConfig, grid: Grid, occupancy: OccupancyMap | None,
                         safe_mask: np.ndarray, target_mask: np.ndarray) -> tuple[str, ...]:
    """What makes the problem silently trivial: an empty target for a problem that needs
    one, a target wholly outside the safe set, a map that misses the grid."""
    out: list[str] = []
    if occupancy is not None:
        hint = overlap_hint(grid, occupancy)
        if hint:
            out.append(hint)
    reaching = [p for p in cfg["problems"] if Problem(p).kind != "invariance"]
    if reaching and not target_mask.any():
        out.append(f"the target set is empty on the grid ({_extent(grid.planar())}): "
                   f"{', '.join(reaching)} are 0 everywhere; check target.* against the grid")
    elif reaching and not (target_mask & safe_mask).any() and safe_mask.any():
        out.append("the target set lies wholly outside the safe set (no target cell is free "
                   "on the map / safe_set): check target.* against the map")
    return tuple(out)


def build_regions(cfg: ReachConfig, occupancy: OccupancyMap | None = None,
                  grid: Grid | None = None) -> tuple[Region, Region]:
    """Safe set A and target T as continuous regions, with the robot's footprint applied.

    A = (safe_set boxes/polygons, or the grid's box) & map free space - obstacles. With
    ``robot.radius`` r > 0 the robot is a disc: the safe_set (and the grid's edge, which is the
    room's outer boundary where no safe_set is given) shrinks by r, the map's non-free cells
    grow by r on the map raster, and obstacles grow by r (docs/design.md, "Footprint"). Under
    swept semantics T is cut to A, since the robot cannot stand where it would collide.
    For a system with a heading axis both are :class:`Planar` (evaluated on x, y) and T also
    asks for ``target.yaw`` within ``target.yaw_tolerance`` where that is below pi.
    """
    grid = (grid or build_grid(cfg)).planar()
    radius = cfg["robot.radius"]
    safe_parts = _region(cfg, "safe_set")
    room = Box(grid.origin, grid.upper)
    safe: Region = erode(Union(tuple(safe_parts)) if safe_parts else room, radius)
    if safe_parts and radius > 0:
        safe = safe & erode(room, radius)
    if occupancy is not None:
        free = OccupancyRegion(occupancy.data, occupancy.grid, cfg["map.free_below"])
        whole_cells = cfg["safety.path"] == "swept"  # the rule of gridded_safe_set
        # whole cells reach half a map cell further: the work is that of the larger radius
        reach = radius + (0.5 * max(occupancy.grid.resolution[:2])
                          if whole_cells and radius > 0 else 0.0)
        try:
            check_inflation(occupancy.grid.counts, occupancy.grid.resolution, reach,
                            cfg["max_cells"])
        except SizeError as exc:
            raise ConfigError(cfg.source, "robot.radius", f"a footprint that the map's raster "
                              f"can inflate within max_cells ({exc})", radius) from None
        safe = safe & free.inflated(radius, whole_cells)
    obstacles = _region(cfg, "obstacles")
    if obstacles:
        safe = safe - inflate(Union(tuple(obstacles)), radius)
    target_parts = _region(cfg, "target")
    target: Region = Union(tuple(target_parts)) if target_parts else Nothing()
    if cfg["safety.path"] == "swept" and target_parts:
        target = target & safe
    if system_spec(cfg["system.type"]).capabilities.heading_axis:
        safe, target = Planar(safe), Planar(target)
        if target_parts and cfg["target.yaw_tolerance"] < np.pi:
            target = target & HeadingWindow(cfg["target.yaw"], cfg["target.yaw_tolerance"])
    return safe, target


def gridded_safe_set(safe: Region, grid: Grid, path: str) -> np.ndarray:
    """The safe set A on the grid, by the rule of docs/design.md, "Footprint".

    Under swept semantics (the physical model served by default) a cell is safe only if the
    whole open cell lies in A, so that the robot's footprint is collision-free from every start
    point of a safe cell (boxes exactly, other shapes by a sufficient test; a map's raster by
    its own inflated cells). Under the paper's landing semantics a cell is safe when its centre
    is in A, the paper's gridding, which the reproduction keeps.
    """
    if path == "swept":
        return cell_classes(safe, grid)[0]
    return safe.mask(grid)


def _reusable(kernel: Kernel | None, grid: Grid, path: str, safe_mask: np.ndarray
              ) -> Kernel | None:
    """``kernel`` adapted to this map, or None where it must be rebuilt."""
    if kernel is None or kernel.grid != grid or kernel.path != path:
        return None
    if path == "landing":
        return kernel
    if isinstance(kernel, SweptStencilKernel):
        return kernel.with_traversable(safe_mask)
    same = np.array_equal(getattr(kernel, "traversable", None), safe_mask)
    return kernel if same else None


def build_model(
    cfg: ReachConfig, occupancy: OccupancyMap | None = None, kernel: Kernel | None = None
) -> Model:
    """Grid, system, regions, masks and kernel (a given ``kernel`` on the same grid is reused)."""
    if occupancy is None:
        occupancy = load_environment_map(cfg)
    cfg = environment_config(cfg, occupancy)
    check_grid(cfg)
    grid = build_grid(cfg)
    system = build_system(cfg)
    safe, target = build_regions(cfg, occupancy, grid)
    path = cfg["safety.path"]
    safe_mask = gridded_safe_set(safe, grid, path)
    target_mask = target.mask(grid)
    needs_safe = path == "swept" or any(Problem(p).uses_safe_set for p in cfg["problems"])
    if not safe_mask.any() and cfg["problems"] and needs_safe:
        if cfg["robot.radius"] > 0:
            bare = build_regions(cfg.replace(**{"robot.radius": 0.0}), occupancy, grid)[0]
            if gridded_safe_set(bare, grid, path).any():
                raise ConfigError(cfg.source, "robot.radius",
                                  "a radius that leaves at least one free cell after inflating "
                                  "the obstacles", cfg["robot.radius"])
        hint = "" if occupancy is None else overlap_hint(grid, occupancy)
        raise ConfigError(cfg.source, "safe_set", "a safe set with at least one free cell"
                          + (f" ({hint})" if hint else ""))
    for problem in cfg["problems"]:  # bounds that cannot be had: refused before the kernel
        _bounds_request(cfg, system, grid, cfg["horizon"], Problem(problem).maximise)
    t0 = time.perf_counter()
    kernel = _reusable(kernel, grid, path, safe_mask)
    if kernel is None:
        kernel = build_kernel(system, grid, cfg["kernel.method"], cfg["kernel.samples"],
                              cfg["kernel.seed"], path, safe_mask if path == "swept" else None,
                              cfg["system.substeps"], cfg["kernel.start"],
                              cfg["kernel.start_points"])
    env_key = ""
    if occupancy is not None:
        import hashlib

        env_key = hashlib.sha256(
            occupancy.data.tobytes() + repr(occupancy.grid.to_dict()).encode()
        ).hexdigest()
    return Model(cfg, grid, system, safe, target, safe_mask, target_mask, kernel,
                 time.perf_counter() - t0, env_key, lp_settings(cfg), rbf_settings(cfg),
                 warnings=environment_warnings(cfg, grid, occupancy, safe_mask, target_mask))


def table_metadata(model: Model, problem: str) -> dict:
    """The metadata every table of the model carries: system, kernel, frame, cache key,
    semantics, and ``engine_rule``, what ``compute.engine`` chooses for this configuration and
    why (the solver adds ``engine``, the engine that ran)."""
    cfg = model.config
    return {
        "engine_rule": configured_decision(cfg, model.grid.n_cells)[1],
        "system": model.system.to_dict(),
        "kernel": model.kernel.to_dict(),
        "frame_id": cfg["frame_id"],
        "config_hash": table_key(model, problem),
        "config_source": cfg.source,
        "action_units": interface_actions(model.system)[1].value,
        "safety": {"path": cfg["safety.path"], "robot_radius": cfg["robot.radius"],
                   "substeps": cfg["system.substeps"]},
    }


def table_key(model: Model, problem: str) -> str:
    """Cache key: the configuration's table hash plus the environment map's hash."""
    return model.config.table_key(problem, {"environment": model.environment_key})


def kernel_reach(kernel: Kernel) -> int | None:
    """Cells a transition (or a swept motion) can move along any axis; None where unknown.

    A stencil kernel knows it (its offsets, and the crossed cells of its motions); a per-pair
    Monte Carlo kernel does not (and its draws depend on the order of the cells), so it is
    never cropped.
    """
    landing = kernel.landing if isinstance(kernel, SweptStencilKernel) else kernel
    if not isinstance(landing, StencilKernel):
        return None
    lo, hi = landing.window()
    reach = int(max(np.abs(lo).max(initial=0), np.abs(hi).max(initial=0)))
    if isinstance(kernel, SweptStencilKernel):
        reach = max(reach, kernel.motion.reach)
    return reach


def problem_crop(model: Model, problem: str) -> Crop | None:
    """The box :func:`solve` works on for ``problem``: the continue set grown by the reach.

    None where that box is the whole grid or the kernel's reach is unknown. One more cell
    than the reach is kept, so that a sampled RBF state (anywhere in a continue cell's
    neighbour) also starts inside the box.
    """
    reach = kernel_reach(model.kernel)
    if reach is None:
        return None
    _, _, cont = Problem(problem).sets(model.safe_mask, model.target_mask)
    return crop_to_continue_set(model.grid, cont, reach + 1)


def describe_problem_crop(model: Model, problem: str) -> str:
    """The cells a solve of ``problem`` works on, in words (:func:`describe_crop`)."""
    box = problem_crop(model, problem)
    if box is None:
        return describe_crop(model.grid.counts)
    return describe_crop(model.grid.counts, box.start, box.grid.counts)


def _cropped_kernel(model: Model, crop: Crop) -> Kernel:
    """The model's stencil on the box (the swept correction rebuilt on the box's map)."""
    key = (crop.start, crop.grid.counts)
    kernel = model.cropped_kernels.get(key)
    if kernel is None:
        full = model.kernel
        landing = full.landing if isinstance(full, SweptStencilKernel) else full
        # the backend the whole grid uses (an FFT and a CSR mat-vec differ in round-off, which
        # can decide between actions whose values tie exactly)
        backend = landing.backend
        if backend == "auto":
            backend = "sparse" if model.grid.n_cells <= SPARSE_BACKEND_MAX_CELLS else "fft"
        kernel = StencilKernel(crop.grid, landing.offsets, landing.weights, landing.method,
                               landing.info, landing.tile_size, landing.tiles_per_batch,
                               backend)
        if isinstance(full, SweptStencilKernel):
            kernel = SweptStencilKernel(kernel, full.motion, crop.cut(model.safe_mask))
        model.cropped_kernels = {key: kernel}  # one box at a time: problems alternate rarely
    return kernel


def problem_instance(model: Model, problem: str, horizon: int, crop: bool = True
                     ) -> tuple[ProblemInstance, Crop | None]:
    """What the solvers work on for ``problem``: the whole grid, or (with ``crop``)
    :func:`problem_crop`'s box with the model's kernel on it and the masks cut to it.

    The one place both solve paths (:func:`solve` in memory,
    :func:`reach_ros.large.solve_chunked` blocked) take their instance from; the crop is
    returned to embed the result back into the whole grid (None: no crop).
    """
    box = problem_crop(model, problem) if crop else None
    if box is None:
        return model.instance(problem, horizon), None
    return ProblemInstance.of(problem, _cropped_kernel(model, box), box.cut(model.safe_mask),
                              box.cut(model.target_mask), horizon), box


def solve(
    model: Model,
    problem: str,
    horizon: int | None = None,
    method: str | None = None,
    progress: Progress | None = None,
    crop: bool = True,
) -> ValueTable:
    """Solve ``problem`` by the configured (or given) method on the model.

    With ``crop`` the work is restricted to :func:`problem_crop`'s box and the table embedded
    back into the whole grid (the same values and policies as without).
    """
    cfg = model.config
    n = cfg["horizon"] if horizon is None else int(horizon)
    method = method or cfg["method"]
    if method not in ("dp", "lp", "lp-joint", "rbf"):
        raise ConfigError(cfg.source, "method", "one of dp, lp, lp-joint, rbf", method)
    actions, _ = interface_actions(model.system)
    bounds = _bounds_request(cfg, model.system, model.grid, n, Problem(problem).maximise)
    meta = table_metadata(model, problem)
    inst, box = problem_instance(model, problem, n, crop)
    t0 = time.perf_counter()
    if method == "dp":
        table = solve_dp(inst, actions=actions, metadata=meta, progress=progress)
    elif method in ("lp", "lp-joint"):
        from .core.solvers.lp import solve_lp

        settings = replace(model.lp_settings, joint=(method == "lp-joint"))
        table = solve_lp(inst, settings, actions=actions, metadata=meta, progress=progress)
    else:
        from .core.solvers.rbf import solve_rbf

        table = solve_rbf(
            ContinuousInstance.of(
                problem,
                model.system,
                model.safe_region,
                model.target_region,
                inst.grid,
                inst.horizon,
            ),
            model.rbf_settings,
            actions=actions,
            metadata=meta,
            progress=progress,
            box=(model.grid.origin, model.grid.upper),
        )
    if box is not None:
        table = box.embed(table, Problem(problem), model.safe_mask, model.target_mask)
    table.metadata["compute_seconds"] = time.perf_counter() - t0
    table.metadata["kernel_seconds"] = model.kernel_seconds
    table.metadata["engine"] = "memory"
    if bounds is not None:
        _attach_bounds(model, problem, n, table, bounds)
    return table


def _bounds_request(cfg: ReachConfig, system, grid: Grid, horizon: int,
                    maximise: bool = True):
    """The bound settings where ``bounds.mode`` asks for bounds (checked: system, memory)."""
    if cfg["bounds.mode"] == "none":
        return None
    from .core.bounds import BoundError, BoundSettings, check_bounds

    settings = BoundSettings(cfg["bounds.subboxes"], cfg["bounds.intervals"],
                             cfg["bounds.candidates"], cfg["bounds.yaw_subboxes"])
    try:
        check_bounds(system, grid, horizon, settings, cfg["safety.path"],
                     cfg["bounds.mode"], maximise=maximise)
    except BoundError as exc:
        raise ConfigError(cfg.source, "bounds.mode", f"bounds that can be certified ({exc})",
                          cfg["bounds.mode"]) from None
    return settings


def _attach_bounds(model: Model, problem: str, horizon: int, table: ValueTable,
                   settings) -> None:
    """Solve the sound bounds (:func:`reach_ros.core.bounds.solve_bounds`, on the whole grid
    with the continuous regions) and keep them on ``table`` with the robust policy."""
    from .core.bounds import solve_bounds

    cfg = model.config
    t0 = time.perf_counter()
    bt = solve_bounds(
        model.continuous_instance(problem, horizon),
        path=cfg["safety.path"],
        settings=settings,
        mode=cfg["bounds.mode"],
    )
    # The certified bounds bracket the continuous system; the nominal table is an estimate
    # that can be pessimistic (the cell abstraction re-spreads the robot over each landing
    # cell, the centre rule classifies boundary cells) and then lie below V_low (or above
    # V_up). Serve V_low <= V <= V_up on every cell anyway: min(V_low, V) is still sound.
    above = bt.values_lower > table.values
    table.values_lower = np.minimum(bt.values_lower, table.values)
    below = None
    if bt.values_upper is not None:
        below = bt.values_upper < table.values
        table.values_upper = np.maximum(bt.values_upper, table.values)
    table.policy_robust = bt.policy.astype(np.int16)
    table.__post_init__()
    table.metadata["bounds"] = {
        **bt.info, "seconds": time.perf_counter() - t0,
        "lower_above_nominal_cells": int(np.count_nonzero(above[0])),
        "upper_below_nominal_cells": int(np.count_nonzero(below[0])) if below is not None else 0,
    }
