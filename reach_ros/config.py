"""Parameters: one schema for the ROS node and the ``reach-ros`` CLI (docs/design.md, section 4).

A parameters file is a ROS 2 parameters file::

    reach_node:
      ros__parameters:
        grid:
          resolution: 1.0
        ...

Nested keys become dotted parameter names (``grid.resolution``). :data:`PARAMETERS` is the
schema (type, default, description, range, whether changing it needs a recompute); the node
declares exactly these with descriptors, and :func:`validate` turns a flat ``{name: value}``
dict into a :class:`ReachConfig` or raises :class:`ConfigError` naming the source, the
parameter and what was expected.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .core.kernels import KERNEL_METHODS, PATH_SEMANTICS, START_RULES
from .core.problems import PROBLEMS
from .core.systems import SYSTEMS, system_spec

METHODS = ("dp", "lp", "lp-joint", "rbf")
SYSTEM_TYPES = tuple(SYSTEMS)
NODE_NAME = "reach_node"
#: beyond this many intermediate states per step the path check costs more than it resolves
MAX_SUBSTEPS = 1000
#: the paper's own model (Schmid & Lygeros, section 5): a point robot whose transitions are
#: judged by their landing point alone, each cell represented by its centre. ``reach-ros
#: reproduce`` and the paper benches set it explicitly (docs/paper_reproduction.md).
PAPER_SEMANTICS = {"safety.path": "landing", "robot.radius": 0.0, "kernel.start": "centre"}


class ConfigError(ValueError):
    """A parameter is missing, mistyped or out of range; the message names it."""

    def __init__(self, source: str, name: str, expected: str, got: Any = None):
        self.source, self.name, self.expected, self.got = source, name, expected, got
        got_txt = "" if got is None else f", got {got!r}"
        super().__init__(f"{source}: parameter '{name}': expected {expected}{got_txt}")


class SectionError(ConfigError):
    """A parameters file has no section that applies to this node (name or namespace)."""

    def __init__(self, source: str, node: str, name: str, sections: Sequence[str],
                 applies: bool = True):
        ValueError.__init__(self, _section_message(source, node, name, sections, applies))
        self.source, self.name, self.expected, self.got = source, node, "a section", None


def _section_message(source: str, node: str, name: str, sections: Sequence[str],
                     applies: bool) -> str:
    found = ", ".join(repr(str(k)) for k in sections) or "none"
    if applies:
        return (f"{source}: no section for node '{name}' (the file's sections: {found}); rcl "
                f"applies a section only to the node it names: write '/**:' (any node), "
                f"'{name}:' or '/**/{name}:' (e.g. after -r __node:={name})")
    return (f"{source}: section {found} does not apply to node '{node}' (rcl matches sections "
            f"by fully qualified name): write '{node}:', '/**/{name}:' or '/**:'")


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter. ``kind`` is a ROS parameter type name."""

    name: str
    kind: str  # bool | int | double | string | int_array | double_array | string_array
    default: Any
    description: str
    read_only: bool = True
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None  # exact array length, or None
    multiple_of: int | None = None  # array length must be a multiple of this

    def expected(self) -> str:
        words = {
            "bool": "a boolean",
            "int": "an integer",
            "double": "a number",
            "string": "a string",
            "int_array": "a list of integers",
            "double_array": "a list of numbers",
            "string_array": "a list of strings",
        }[self.kind]
        if self.choices:
            words += " in {" + ", ".join(self.choices) + "}"
        if self.minimum is not None or self.maximum is not None:
            lo = "-inf" if self.minimum is None else f"{self.minimum:g}"
            hi = "inf" if self.maximum is None else f"{self.maximum:g}"
            words += f" in [{lo}, {hi}]"
        if self.length is not None:
            words += f" of length {self.length}"
        if self.multiple_of is not None:
            words += f" with a length that is a multiple of {self.multiple_of}"
        return words


def _p(*args, **kwargs) -> ParamSpec:
    return ParamSpec(*args, **kwargs)


PARAMETERS: tuple[ParamSpec, ...] = (
    _p("frame_id", "string", "map", "Frame of the grid, maps and poses (REP 105)."),
    _p("problems", "string_array", ["reach_avoid_max"],
       "Problems to compute and serve, each under ~/<problem>/.", choices=PROBLEMS),
    _p("horizon", "int", 100, "N: number of steps of every problem.", minimum=1, maximum=100000),
    _p("default_horizon", "int", 100,
       "Steps remaining (h = N - k) shown on the published maps; at most horizon.",
       read_only=False, minimum=0, maximum=100000),  # maximum: BOUNDED_BY below
    _p("threshold", "double", 0.9,
       "p of the published safe set Omega(p) = {x : V(x) >= p}.",
       read_only=False, minimum=0.0, maximum=1.0),
    _p("method", "string", "dp", "Solver: dynamic programming, stage-wise LP, joint LP or RBF LP.",
       choices=METHODS),
    _p("cache_dir", "string", "",
       "Directory of cached tables (empty: $XDG_CACHE_HOME/reach_ros or ~/.cache/reach_ros)."),
    _p("grid.origin", "double_array", [0.0, 0.0], "Lower-left corner of cell (0, 0), metres.",
       length=2),
    _p("grid.size", "double_array", [50.0, 50.0], "Extent of the grid per axis, metres.", length=2),
    _p("grid.resolution", "double", 1.0, "Cell side, metres.", minimum=1e-6),
    _p("grid.yaw_bins", "int", 72,
       "Unicycle: equal yaw bins of [-pi, pi) (the third, periodic grid axis).",
       minimum=1, maximum=3600),
    _p("system.type", "string", "heading_robot", "Dynamics model.", choices=SYSTEM_TYPES),
    _p("system.step_length", "double", 3.0, "Heading robot: distance driven per step, metres.",
       minimum=1e-9),
    _p("system.heading_noise_std", "double", math.pi / 5,
       "Heading robot: standard deviation of the heading noise, radians.", minimum=0.0),
    _p("system.num_actions", "int", 18, "Heading robot: number of evenly spaced headings.",
       minimum=1, maximum=3600),
    _p("system.dt", "double", 0.5,
       "Double integrator, unicycle and point robot: time step, seconds.",
       minimum=1e-9),
    _p("system.speeds", "double_array", [0.0, 0.25, 0.5],
       "Unicycle: forward speeds of the action set, m/s (actions: speeds x turn_rates)."),
    _p("system.turn_rates", "double_array", [-1.0, -0.5, 0.0, 0.5, 1.0],
       "Unicycle: turn rates of the action set, rad/s (counter-clockwise positive)."),
    _p("system.speed_noise_std", "double", 0.0,
       "Unicycle: floor of the speed noise's standard deviation (held over a step), m/s; the "
       "std is this + speed_noise_per_speed |v|, so 0 (the default) means no drift at rest.",
       minimum=0.0, maximum=10.0),
    _p("system.speed_noise_per_speed", "double", 0.1,
       "Unicycle: growth of the speed noise's std with the commanded |speed| (m/s per m/s).",
       minimum=0.0, maximum=10.0),
    _p("system.turn_rate_noise_std", "double", 0.0,
       "Unicycle: floor of the turn-rate noise's standard deviation (held over a step), "
       "rad/s; the std is this + turn_rate_noise_per_turn_rate |omega| + "
       "turn_rate_noise_per_speed |v|.", minimum=0.0, maximum=10.0),
    _p("system.turn_rate_noise_per_turn_rate", "double", 0.1,
       "Unicycle: growth of the turn-rate noise's std with the commanded |turn rate| (rad/s "
       "per rad/s).", minimum=0.0, maximum=10.0),
    _p("system.turn_rate_noise_per_speed", "double", 0.2,
       "Unicycle: growth of the turn-rate noise's std with the commanded |speed| (rad/s per "
       "m/s: heading drift while driving).", minimum=0.0, maximum=100.0),
    _p("system.accelerations", "double_array", [-1.0, 0.0, 1.0],
       "Double integrator: the finite set of accelerations, m/s^2."),
    _p("system.noise_std", "double", 0.1, "Double integrator: acceleration noise std, m/s^2.",
       minimum=0.0),
    _p("system.velocities", "double_array", [0.5, 0.0, 0.0, 0.5, -0.5, 0.0, 0.0, -0.5, 0.0, 0.0],
       "Point robot: the velocity actions, flat [vx, vy, ...] in m/s (map frame), each held for "
       "system.dt.", multiple_of=2),
    _p("system.velocity_noise_std", "double", 0.1,
       "Point robot: standard deviation of each velocity component's noise (held over a "
       "step), m/s.", minimum=0.0),
    _p("kernel.method", "string", "auto",
       "Kernel: auto (stencil where translation invariant), stencil, monte_carlo, quadrature.",
       choices=KERNEL_METHODS),
    _p("kernel.samples", "int", 1000, "Monte Carlo samples per state-action pair.", minimum=1),
    _p("kernel.seed", "int", 0, "Seed of the kernel's random draws.", minimum=0),
    _p("kernel.start", "string", "cell",
       "Where in its cell a transition starts: uniform over the cell (the kernel is the cell "
       "average, so a pose anywhere in the cell is served fairly) or the cell's centre (the "
       "paper's gridding).", choices=START_RULES),
    _p("kernel.start_points", "int", 8,
       "Quadrature kernel with start 'cell': midpoint-rule start points per axis.",
       minimum=1, maximum=64),
    _p("safety.path", "string", "swept",
       "Path semantics: swept (a transition fails when the motion between two steps meets an "
       "(inflated) obstacle, leaves the safe set or the grid) or landing (the paper's: only "
       "the landing point counts).", choices=PATH_SEMANTICS),
    _p("bounds.mode", "string", "none",
       "Sound bounds on the continuous robot's probability (docs/bounds.md): none, lower "
       "(certified V_low and the robust policy) or both (also V_up). Heading robot, double "
       "integrator and unicycle.",
       choices=("none", "lower", "both")),
    _p("bounds.subboxes", "int", 4,
       "Sound bounds: each cell is split into subboxes x subboxes sub-boxes, the lattice "
       "the bound the robust policy follows is computed on (finer: tighter and slower); an "
       "even value also puts the other bound (bounds.mode both) on the half lattice.",
       minimum=1, maximum=16),
    _p("bounds.intervals", "int", 2880,
       "Sound bounds: equal heading-noise intervals of [0, 2 pi) (the unicycle: at most that "
       "many equal intervals per noise axis, fewer where half a lattice cell each suffices).",
       minimum=8, maximum=8192),
    _p("bounds.yaw_subboxes", "int", 1,
       "Sound bounds on an (x, y, yaw) grid (the unicycle): each cell's yaw bin is split into "
       "this many sub-boxes (with bounds.subboxes in x and y).", minimum=1, maximum=16),
    _p("bounds.candidates", "int", 1,
       "Sound bounds: actions per cell computed on the lattice after every action is "
       "bounded on the half lattice (even bounds.subboxes); 0: every action on the lattice.",
       minimum=0, maximum=64),
    _p("robot.radius", "double", 0.0,
       "Robot footprint radius, metres: obstacles (boxes, polygons, maps) grow and the safe "
       "set shrinks by it before gridding, as Nav2 inflates lethal cells.", minimum=0.0),
    _p("system.substeps", "int", 8,
       "Swept semantics: intermediate states of the dynamics checked per step (systems whose "
       "motion is a straight segment, the heading robot, are checked exactly).",
       minimum=1, maximum=MAX_SUBSTEPS),
    _p("safe_set.boxes", "double_array", [],
       "Safe set A as a union of boxes, flat [xmin, ymin, xmax, ymax, ...]; empty: whole grid.",
       multiple_of=4),
    _p("safe_set.polygons", "string_array", [],
       "More of A as polygons, each 'x1 y1; x2 y2; x3 y3; ...'."),
    _p("obstacles.boxes", "double_array", [], "Walls removed from A, flat boxes.", multiple_of=4),
    _p("obstacles.polygons", "string_array", [], "Walls removed from A, polygons."),
    _p("target.boxes", "double_array", [], "Target set T, flat boxes.", multiple_of=4),
    _p("target.polygons", "string_array", [], "Target set T, polygons."),
    _p("target.yaw", "double", 0.0,
       "Unicycle: heading the target asks for, radians (REP 103 yaw); see yaw_tolerance.",
       minimum=-math.pi, maximum=math.pi),
    _p("target.yaw_tolerance", "double", math.pi,
       "Unicycle: the target holds yaw bins whose centre is within this of target.yaw, "
       "radians; pi (the default) admits every heading.", minimum=0.0, maximum=math.pi),
    _p("map.yaml_file", "string", "",
       "map_server map (YAML + PGM) whose free cells form A (intersected with safe_set.*)."),
    _p("map.topic", "string", "",
       "nav_msgs/OccupancyGrid topic (transient_local) whose free cells form A."),
    _p("map.free_below", "double", 50.0,
       "Occupancy values (0..100) strictly below this are free; -1 (unknown) is unsafe.",
       minimum=0.0, maximum=101.0),
    _p("lp.weights", "string", "uniform",
       "Weighting measure c of the LP objective (positive on every cell of A).",
       choices=("uniform", "cell_area")),
    _p("lp.max_nonzeros", "int", 60_000_000,
       "Refuse a joint LP whose constraint matrix would have more nonzeros than this.", minimum=1),
    _p("lp.time_limit", "double", 600.0, "HiGHS time limit per LP, seconds.", minimum=0.0),
    _p("rbf.centres", "int_array", [15, 15], "RBF centres per axis (m x m lattice).", length=2),
    _p("rbf.epsilon", "double", 0.3, "RBF shape parameter eps in exp(-eps^2 |x - c|^2), 1/m.",
       minimum=1e-9),
    _p("rbf.states", "int", 800, "Sampled states per stage (scenario constraints).", minimum=1),
    _p("rbf.inputs", "int", 30, "Sampled inputs per state.", minimum=1),
    _p("rbf.noise_samples", "int", 15, "Noise draws per state-input pair.", minimum=1),
    _p("rbf.seed", "int", 0, "Seed of the RBF sampling.", minimum=0),
    _p("rbf.form", "string", "q", "RBF LP form: value function or Q-function.",
       choices=("value", "q")),
    _p("diagnostics_period", "double", 1.0, "Seconds between /diagnostics messages.",
       read_only=False, minimum=0.05, maximum=3600.0),
    _p("plan.step_period", "double", 1.0,
       "Seconds between consecutive poses of a get_plan path (one system step).",
       read_only=False, minimum=1e-6, maximum=3600.0),
    _p("plan.policy", "string", "nominal",
       "Policy that get_plan follows: nominal (the table's optimal policy, for its estimate V) "
       "or robust (the policy the certified V_low is for; needs bounds.mode lower or both).",
       read_only=False, choices=("nominal", "robust")),
    _p("marker_yaw", "double", 0.0,
       "Unicycle: the heading (REP 103 yaw, radians; it wraps) whose yaw bin policy_markers "
       "draws; ignored by (x, y) tables.",
       read_only=False, minimum=-2 * math.pi, maximum=2 * math.pi),
)

PARAMETERS += (
    _p("service_queue_depth", "int", 1000,
       "Request queue of every service (requests that arrive at once beyond it are lost).",
       minimum=1, maximum=100000),
    _p("max_cells", "int", 4_000_000,
       "Largest grid (grid.*) and largest environment map (map.yaml_file, map.topic, "
       "set_map), in cells; larger ones are refused before anything is allocated.",
       minimum=1),
    _p("cache_max_mb", "double", 4096.0,
       "Size bound of the table cache in MiB (least recently used files are evicted); 0: none.",
       minimum=0.0),
    # large sites (docs/design.md, "Chunked tables and the blocked DP")
    _p("compute.engine", "string", "auto",
       "DP engine: in memory into a .npz table, blocked on Dask into a chunked .zarr table, or "
       "auto (blocked when the in-memory DP would need more than half the available memory).",
       choices=("auto", "memory", "blocked")),
    _p("compute.scheduler", "string", "",
       "Blocked DP: address of a Dask distributed scheduler (tcp://host:8786); empty: Dask's "
       "threaded scheduler in this process; 'local': a local cluster, a process per core."),
    _p("compute.block", "int", 0,
       "Blocked DP: block side in cells (a block's task holds two actions x block^2 float64 "
       "arrays); 0: 1024, 512 or 256 less twice the halo, the largest that gives every "
       "thread two blocks.",
       minimum=0, maximum=65536),
    _p("table.chunk", "int", 512, "Chunked tables: chunk side in cells.", minimum=8,
       maximum=65536),
    _p("table.values_dtype", "string", "float32",
       "Chunked tables: float32 (each value rounded down, at most 2^-24 below the DP's) or "
       "float64 (exact).", choices=("float32", "float64")),
    _p("table.keep_horizons", "int_array", [],
       "Chunked tables: the horizons whose V is stored, besides the full horizon (maps and "
       "queries need a kept horizon; the policy is always stored whole); empty: all."),
)

SPECS: dict[str, ParamSpec] = {spec.name: spec for spec in PARAMETERS}

#: parameters whose upper bound is another parameter's value (one source of truth for the
#: range shown in descriptors, in errors and in the docs)
BOUNDED_BY = {"default_horizon": "horizon"}

#: parameters that do not change the tables (excluded from the cache key)
RUNTIME_ONLY = frozenset(
    {"frame_id", "default_horizon", "threshold", "cache_dir", "diagnostics_period", "problems",
     "plan.step_period", "plan.policy", "marker_yaw", "service_queue_depth", "max_cells",
     "cache_max_mb", "compute.engine", "compute.scheduler", "compute.block", "table.chunk"}
)


#: parameters every rclpy node declares itself (a shared or dumped parameters file holds them)
ROS_NODE_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})
#: the prefix of the QoS override parameters rclpy declares for publishers that allow them
ROS_QOS_OVERRIDES = "qos_overrides."


def is_ros_node_parameter(name: str) -> bool:
    """Whether ``name`` is a parameter rclpy itself gives every node (not one of the schema)."""
    return name in ROS_NODE_PARAMETERS or name.startswith(ROS_QOS_OVERRIDES)


def unknown_parameter(source: str, name: str) -> ConfigError:
    """The error for a name the schema does not declare, naming the nearest declared one."""
    near = difflib.get_close_matches(name, list(SPECS), n=1, cutoff=0.6)
    hint = f" (did you mean '{near[0]}'?)" if near else " (see docs/node.md, Parameters)"
    return ConfigError(source, name, "one of the declared parameters" + hint)


@dataclass(frozen=True)
class ReachConfig:
    """Validated parameters (every schema name present) and where they came from."""

    params: dict[str, Any]
    source: str = "<parameters>"
    base_dir: Path = field(default_factory=Path.cwd)
    #: the names the user set (a parameters file, overrides); None where unknown, which counts
    #: every parameter as given (so a map never redefines the grid, docs/node.md "Environment
    #: sources")
    given: frozenset[str] | None = None

    def is_given(self, name: str) -> bool:
        """Whether ``name`` was set by the user rather than left at its default."""
        return self.given is None or name in self.given

    def __getitem__(self, name: str) -> Any:
        return self.params[name]

    def table_key(self, problem: str, extra: dict | None = None) -> str:
        """Hash of everything a table of ``problem`` depends on (the cache key)."""
        from . import __version__

        relevant = {k: v for k, v in sorted(self.params.items()) if k not in RUNTIME_ONLY}
        blob = json.dumps(
            {"params": relevant, "problem": problem, "version": __version__, "extra": extra or {}},
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(blob.encode()).hexdigest()

    def with_paper_semantics(self) -> ReachConfig:
        """A copy with :data:`PAPER_SEMANTICS` (landing-only, point robot, cell centres)."""
        return self.replace(**PAPER_SEMANTICS)

    def replace(self, **changes: Any) -> ReachConfig:
        """A copy with some parameters changed (validated; the changed ones count as given)."""
        merged = dict(self.params)
        merged.update(changes)
        out = validate(merged, self.source, self.base_dir)
        return out.with_given(None if self.given is None else self.given | set(changes))

    def with_given(self, given: frozenset[str] | set[str] | None) -> ReachConfig:
        """A copy that records ``given`` as the names the user set."""
        from dataclasses import replace

        return replace(self, given=None if given is None else frozenset(given))


def flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    """``{'grid': {'resolution': 1.0}}`` -> ``{'grid.resolution': 1.0}``."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _check_value(spec: ParamSpec, value: Any, source: str) -> Any:
    def fail(what: str | None = None) -> ConfigError:
        return ConfigError(source, spec.name, what or spec.expected(), value)

    def scalar(kind: str, v: Any) -> Any:
        if kind == "bool":
            if not isinstance(v, bool):
                raise fail()
            return v
        if kind == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                raise fail()
            return int(v)
        if kind == "double":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise fail()
            if not math.isfinite(float(v)):
                raise fail(spec.expected() + " (finite)")
            return float(v)
        if not isinstance(v, str):
            raise fail()
        return v

    if spec.kind.endswith("_array"):
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise fail()
        base = spec.kind[: -len("_array")]
        out = [scalar(base, v) for v in value]
        if spec.length is not None and len(out) != spec.length:
            raise fail()
        if spec.multiple_of is not None and len(out) % spec.multiple_of:
            raise fail()
        items = out
    else:
        out = scalar(spec.kind, value)
        items = [out]
    for item in items:
        if spec.choices is not None and item not in spec.choices:
            raise fail()
        if spec.minimum is not None and item < spec.minimum:
            raise fail()
        if spec.maximum is not None and item > spec.maximum:
            raise fail()
    return out


def check_value(spec: ParamSpec, value: Any, source: str) -> Any:
    """One value checked against its schema entry (an int where a number is expected becomes
    a float); raises :class:`ConfigError` naming the parameter."""
    return _check_value(spec, value, source)


def validate(
    values: dict[str, Any], source: str = "<parameters>", base_dir: Path | None = None
) -> ReachConfig:
    """Check a flat ``{name: value}`` dict against the schema and fill in the defaults."""
    unknown = sorted(set(values) - set(SPECS))
    if unknown:
        raise unknown_parameter(source, unknown[0])
    params: dict[str, Any] = {}
    for spec in PARAMETERS:
        raw = values.get(spec.name, spec.default)
        bound = BOUNDED_BY.get(spec.name)
        if bound is not None and bound in params:
            try:
                params[spec.name] = _check_value(bounded_spec(spec, params[bound]), raw, source)
            except ConfigError:
                raise ConfigError(source, spec.name, bounded_expected(spec, params[bound]),
                                  raw) from None
            continue
        params[spec.name] = _check_value(spec, raw, source)
    if not params["problems"]:
        raise ConfigError(source, "problems", "at least one problem")
    for name in ("safe_set.polygons", "obstacles.polygons", "target.polygons"):
        for text in params[name]:
            try:
                parse_polygon(text)
            except ValueError as exc:
                raise ConfigError(source, name, f"polygons as 'x1 y1; x2 y2; ...' ({exc})",
                                  text) from None
    _check_system_support(params, source)
    if params["plan.policy"] == "robust" and params["bounds.mode"] == "none":
        raise ConfigError(source, "plan.policy", "nominal unless bounds.mode is lower or both "
                          "(the robust policy is computed with the bounds)", "robust")
    keep = params["table.keep_horizons"]
    if keep and (any(not 0 <= h <= params["horizon"] for h in keep) or
                 params["default_horizon"] not in {*keep, params["horizon"]}):
        raise ConfigError(source, "table.keep_horizons",
                          f"horizons in [0, {params['horizon']}] that include default_horizon "
                          f"({params['default_horizon']}) unless it is the full horizon", keep)
    return ReachConfig(params, source, base_dir or Path.cwd())


def _check_system_support(params: dict[str, Any], source: str) -> None:
    """Refuse what the configured system does not support (its declared capabilities)."""
    spec = system_spec(params["system.type"])
    caps = spec.capabilities
    system = f"system.type {spec.name}"
    if params["kernel.method"] not in caps.kernel_methods:
        raise ConfigError(source, "kernel.method",
                          f"one of {', '.join(caps.kernel_methods)} with {system}",
                          params["kernel.method"])
    if params["method"] == "rbf" and caps.no_rbf:
        raise ConfigError(source, "method", f"dp, lp or lp-joint with {system} ({caps.no_rbf})",
                          "rbf")
    if params["bounds.mode"] != "none" and caps.no_bounds:
        raise ConfigError(source, "bounds.mode", f"none with {system} ({caps.no_bounds})",
                          params["bounds.mode"])
    for name in spec.nonempty:
        if not params[name]:
            raise ConfigError(source, name, "a non-empty list of numbers", params[name])


def bounded_spec(spec: ParamSpec, bound: float) -> ParamSpec:
    """``spec`` with its maximum set to another parameter's value (:data:`BOUNDED_BY`)."""
    from dataclasses import replace

    return replace(spec, maximum=bound)


def bounded_expected(spec: ParamSpec, bound: float) -> str:
    """What a :data:`BOUNDED_BY` parameter expects, e.g. ``an integer in [0, 100] (at most
    horizon)``."""
    return f"{bounded_spec(spec, bound).expected()} (at most {BOUNDED_BY[spec.name]})"


def parse_polygon(text: str) -> list[tuple[float, float]]:
    """``'x1 y1; x2 y2; x3 y3'`` -> vertex list (at least 3 finite vertices)."""
    verts = []
    for part in text.split(";"):
        part = part.strip()
        if not part:
            continue
        nums = part.replace(",", " ").split()
        if len(nums) != 2:
            raise ValueError(f"vertex {part!r} is not 'x y'")
        x, y = float(nums[0]), float(nums[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"vertex {part!r} is not finite")
        verts.append((x, y))
    if len(verts) < 3:
        raise ValueError("a polygon needs at least 3 vertices")
    return verts


def read_params_document(path: Path, node_name: str = NODE_NAME) -> dict:
    """The YAML mapping of a parameters file (a :class:`ConfigError` naming the file when it is
    unreadable, not YAML or not a mapping)."""
    source = str(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(source, "<file>", "a readable parameters file", str(exc)) from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(source, "<file>", "valid YAML", str(exc).splitlines()[0]) from None
    if not isinstance(doc, dict):
        raise ConfigError(source, "<file>", f"a mapping with a '{node_name}:' section")
    return doc


def section_parameters(source: str, key: str, section: Any) -> dict[str, Any]:
    """The flat schema parameters of one file section (rclpy's own, such as ``use_sim_time``,
    left out)."""
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
        raise ConfigError(source, f"{key}.ros__parameters", "a mapping of parameters")
    flat = flatten(section["ros__parameters"])
    return {k: v for k, v in flat.items() if not is_ros_node_parameter(k)}


def load_params_file(path: str | Path, node_name: str = NODE_NAME) -> ReachConfig:
    """Read a ROS 2 parameters file and validate the ``node_name`` (or ``/**``) section."""
    path = Path(path)
    source = str(path)
    doc = read_params_document(path, node_name)
    section = None
    for key in (node_name, f"/{node_name}", f"/**/{node_name}", "/**", "**"):
        if key in doc:
            section = doc[key]
            break
    if section is None:
        raise SectionError(source, node_name, node_name, sorted(str(k) for k in doc))
    values = section_parameters(source, node_name, section)
    return validate(values, source, path.parent.resolve()).with_given(values)
