"""``reach_node``: serves the tables of the configured problems over ROS 2.

Interface: docs/design.md, section 4.

Run ``ros2 run reach_ros reach_node --ros-args --params-file config/paper_room.yaml`` (or
``reach_node --ros-args ...`` from the project's virtual environment). The node validates its
parameters, then computes (or loads from the cache) the tables of every problem in a
background :class:`~reach_ros.ros.worker.Worker` while the executors keep answering; until the
first tables exist every query answers "not ready" (empty map or plan, LoadMap code 255) with a
logged reason. Topics per problem ``~/<problem>/{risk_map, safe_set, values, policy_markers}``
(transient_local, reliable, depth 1) are republished after every recompute and after a run-time
change of ``threshold`` or ``default_horizon``; on (x, y, yaw) tables (``system.type:
unicycle``) the maps are ``{risk_map, safe_set}_{best, worst}_heading`` instead
(:mod:`reach_ros.ros.headings`); with sound bounds (``bounds.mode`` lower or
both, docs/bounds.md) also ``~/<problem>/{certified_risk_map, certified_safe_set}``, made of
V_low. ``/diagnostics`` reports status, table age and, with bounds, the gap between them.
Node-wide services: ``~/recompute`` (std_srvs/Trigger) and ``~/set_map`` (nav_msgs/SetMap);
the per-problem query services live in :mod:`reach_ros.ros.server`.

The logic is in :class:`ReachServing`, shared by the plain :class:`ReachNode` (configured and
active from its construction) and the managed node of :mod:`reach_ros.ros.lifecycle`, whose
transitions call :meth:`ReachServing.configure`, :meth:`~ReachServing.activate`,
:meth:`~ReachServing.deactivate` and :meth:`~ReachServing.cleanup`.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import SetMap
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Float32MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..cache import TableCache
from ..config import NODE_NAME, ConfigError, ReachConfig, validate
from ..core.grid import axis_description
from ..core.problems import Problem
from ..core.solvers.crop import crop_summary
from ..core.systems import system_spec
from ..core.tables import ActionUnits
from ..limits import check_grid
from ..mapio import MapFormatError, OccupancyMap, load_map_yaml
from ..model import (
    build_grid,
    build_regions,
    environment_config,
    gridded_safe_set,
    overlap_hint,
    resolve_path,
)
from . import signals
from .convert import InputError, occupancy_from_msg, policy_markers, values_msg
from .guard import Faults, ServingThread, WarningLimiter, guarded, limited, shorten
from .headings import HEADINGS, heading_markers, is_heading_grid
from .params import (
    DEFAULT_SOURCE,
    ParamsFiles,
    RejectedParameters,
    SectionError,
    check_params_files,
    declare,
    numbers_as_doubles,
    parameter_values,
    wrong_types,
)
from .runner import run_executable
from .server import QueryServer, ServingState, Settings, service_qos
from .worker import Job, Snapshot, Worker

#: QoS of the latched map topics (and of the map_topic subscription)
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
TOPICS = (
    ("risk_map", OccupancyGrid),
    ("safe_set", OccupancyGrid),
    ("values", Float32MultiArray),
    ("policy_markers", MarkerArray),
)
#: the maps of an (x, y, yaw) table instead of risk_map and safe_set: topic -> (layer, heading)
HEADING_TOPICS = {f"{name}_{h}_heading": (layer, h)
                  for name, layer in (("risk_map", "risk"), ("safe_set", "safe_set"))
                  for h in HEADINGS}
#: the layers of the certified lower bound V_low (only where ``bounds.mode`` is not none):
#: topic -> layer of :mod:`reach_ros.ros.layers`
CERTIFIED_TOPICS = {"certified_risk_map": "risk", "certified_safe_set": "safe_set"}
#: the answer of a node-wide service while the managed node is inactive (nav2's behaviour)
_INACTIVE = "inactive: activate the node (lifecycle) to use this service"


def _settings(cfg: ReachConfig) -> Settings:
    return Settings(cfg["frame_id"], cfg["default_horizon"], cfg["threshold"],
                    cfg["plan.step_period"], cfg["plan.policy"], cfg["marker_yaw"])


def marker_layers(table, horizon: int, plan_policy: str
                  ) -> tuple[np.ndarray | None, np.ndarray]:
    """The policy the arrows show and the values that colour them: the policy ``get_plan``
    follows (``plan.policy``), so under ``robust`` the robust policy coloured by the certified
    V_low it guarantees, else the nominal policy coloured by V. No arrows (None) for tables
    whose actions are not yaws, or at horizon 0."""
    robust = plan_policy == "robust" and table.policy_robust is not None
    shade = table.values_lower[table.horizon - horizon] if robust else table.values_at(horizon)
    if table.action_units is not ActionUnits.YAW_RAD or horizon < 1:
        return None, shade
    if robust:
        return table.policy_robust[table.horizon - horizon], shade
    return table.policy_at(horizon), shade


def needs_safe_set(problems: Sequence[str]) -> bool:
    """Whether any problem uses the safe set A (all but the pure reach problems)."""
    return any(Problem(p).uses_safe_set for p in problems)


def load_map_file(cfg: ReachConfig) -> OccupancyMap | None:
    """The map of ``map.yaml_file`` (None without one), refused above ``max_cells``."""
    if not cfg["map.yaml_file"]:
        return None
    return load_map_yaml(resolve_path(cfg, cfg["map.yaml_file"]), cfg["max_cells"])


class ReachServing:
    """Tables, topics, services and diagnostics of ``reach_node``, on ``self`` (a Node).

    Subclasses are rclpy nodes; they call :meth:`_init_serving` from their constructor, after
    the node itself exists.
    """

    # -- construction ---------------------------------------------------------------------
    def _init_serving(self, files: ParamsFiles | None, fatal_start_up: bool) -> None:
        self.started = signals.STARTED or time.time()
        self.fatal: str | None = None
        self._fatal_start_up = fatal_start_up
        self._files = files or ParamsFiles(DEFAULT_SOURCE, Path.cwd(), frozenset())
        self._base_dir = self._files.base_dir
        self.faults = Faults()
        self.limiter = WarningLimiter()
        self.config: ReachConfig | None = None
        self.state: ServingState | None = None
        self.queries: QueryServer | None = None
        self._query_executor: SingleThreadedExecutor | None = None
        self._query_thread: ServingThread | None = None
        self._worker: Worker | None = None
        self._cache: TableCache | None = None
        self._pubs: dict[str, dict[str, Any]] = {}
        self._diag_pub = None
        self._diag_timer = None
        self._map_sub = None
        self._map_thread: ThreadPoolExecutor | None = None
        self._control: list = []
        self._active = False
        self._last_error = ""
        self._environment = "not configured"
        self._occupancy: OccupancyMap | None = None
        self._pub_lock = threading.Lock()
        self._gap_cache: tuple | None = None  # (generation, horizon, p), bound-gap values
        self._values, self._refused = declare(self, self._files.source,
                                              fatal_start_up, self._files.command_line)
        for error in self._refused.values():
            self._error(f"{error}: not applied; configure fails until it is set to a valid "
                        "value")
        self._check_sections()
        self.add_pre_set_parameters_callback(self._typed_parameters)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)

    def _check_sections(self) -> None:
        files = self._files
        overrides = getattr(self, "_parameter_overrides", None)
        if overrides is not None and files.names - set(overrides):
            fqn = self.get_fully_qualified_name()
            raise SectionError(files.source, fqn, self.get_name(), files.sections, applies=False)

    # -- lifecycle of the serving parts ---------------------------------------------------
    def configure(self) -> None:
        """Validate the parameters, load the map, create publishers, services (answering
        "inactive" until :meth:`activate`) and the worker. Raises ConfigError (a refused
        parameter value: :class:`RejectedParameters`) / MapFormatError / OSError."""
        if self._refused:
            raise RejectedParameters(list(self._refused.values()))
        cfg = validate(dict(self._values), self._files.source, self._base_dir)
        cfg = cfg.with_given(getattr(self, "_parameter_overrides", None))
        occupancy = load_map_file(cfg)
        grid_cfg = environment_config(cfg, occupancy)  # the map's grid where it defines it
        check_grid(grid_cfg)
        build_regions(grid_cfg, occupancy, build_grid(grid_cfg))  # box/polygon errors fail here
        self.config = cfg
        self._occupancy = occupancy
        self._environment = "map file" if occupancy is not None else "parameters"
        if cfg["map.topic"] and occupancy is None:
            self._environment = "waiting for " + cfg["map.topic"]
        if self.state is None:
            self.state = ServingState(_settings(cfg))
        else:
            self.state.settings = _settings(cfg)
        topics = list(TOPICS)
        if system_spec(cfg["system.type"]).capabilities.heading_axis:
            topics = [(name, OccupancyGrid) for name in HEADING_TOPICS] + topics[2:]
        if cfg["bounds.mode"] != "none":
            topics += [(name, OccupancyGrid) for name in CERTIFIED_TOPICS]
        self._pubs = {
            problem: {name: self.create_publisher(kind, f"~/{problem}/{name}", LATCHED)
                      for name, kind in topics}
            for problem in cfg["problems"]
        }
        if cfg["map.topic"]:
            self._map_sub = self.create_subscription(
                OccupancyGrid, cfg["map.topic"],
                guarded("map topic", self._on_map, lambda _: None, self.faults,
                        self._limited_error("map topic")),
                LATCHED)
        max_bytes = int(cfg["cache_max_mb"] * 2**20) or None
        cache = TableCache(os.path.expanduser(cfg["cache_dir"]) or None, log=self._warn,
                           max_bytes=max_bytes)
        cache.clean_stale()
        self._cache = cache
        self._worker = Worker(cache, self._on_ready, self._on_error, self._info)
        self._map_thread = ThreadPoolExecutor(1, thread_name_prefix="reach_maps")
        self._diag_timer = self.create_timer(cfg["diagnostics_period"], self._diagnostics)
        self._create_services(cfg)

    def spin(self) -> None:
        """Spin this node on its ``_executor`` (calling thread); queries spin in their own."""
        self._executor.spin()

    def close(self) -> None:
        """Stop the worker (a job in progress is abandoned, nothing half-written is kept)."""
        print(f"{self.get_name()}: shutting down", file=sys.stderr, flush=True)
        self._executor.shutdown(timeout_sec=5.0)
        self.cleanup()
        self.destroy_node()

    def start_computing(self) -> None:
        """Queue the first computation (or wait for the first map of ``map.topic``)."""
        cfg = self.config
        if cfg["map.topic"] and self._occupancy is None:
            self.state.not_ready_reason = f"waiting for the first map on {cfg['map.topic']}"
            self._info(self.state.not_ready_reason)
        elif self.state.served is None:
            self._worker.request(cfg, self._occupancy, "start-up")

    def _create_services(self, cfg: ReachConfig) -> None:
        """The node-wide services and the query services (on their own executor thread)."""
        qos = service_qos(cfg["service_queue_depth"])
        self._control = [
            self.create_service(Trigger, "~/recompute",
                                guarded("recompute", self._recompute, _failed_trigger,
                                        self.faults, self._limited_error("recompute")),
                                qos_profile=qos),
            self.create_service(SetMap, "~/set_map",
                                guarded("set_map", self._set_map, _failed_set_map,
                                        self.faults, self._limited_error("set_map")),
                                qos_profile=qos),
        ]
        self.queries = QueryServer(self, self.state, list(cfg["problems"]),
                                   cfg["service_queue_depth"], self.faults, self.limiter)
        self.queries.active = self._active
        self._query_executor = SingleThreadedExecutor(context=self.context)
        self._query_executor.add_node(self.queries.node)
        self._query_thread = ServingThread(self._query_executor.spin, "reach_queries",
                                           (ExternalShutdownException, KeyboardInterrupt))
        self._query_thread.start()

    def activate(self) -> None:
        """Answer on the services and publish the current tables."""
        self._active = True
        if self.queries is not None:
            self.queries.active = True
        self._publish(maps=True, values=True, markers=True)

    def deactivate(self) -> None:
        """Stop publishing; the services stay and answer "inactive" (the tables stay in
        memory)."""
        self._active = False
        if self.queries is not None:
            self.queries.active = False

    def _destroy_services(self) -> None:
        for srv in self._control:
            self.destroy_service(srv)
        self._control = []
        if self._query_thread is not None:
            self._query_thread.stopping = True
        if self._query_executor is not None:
            self._query_executor.shutdown(timeout_sec=5.0)
        if self._query_thread is not None:
            self._query_thread.join(5.0)
        if self.queries is not None:
            self.queries.destroy()
        self.queries = self._query_executor = self._query_thread = None

    def cleanup(self) -> None:
        """Stop the worker and release services, publishers, subscription and timer (and the
        tables)."""
        if self._active:
            self.deactivate()
        self._destroy_services()
        if self._worker is not None and not self._worker.stop(timeout=30.0):
            self._warn("worker did not stop within 30 s")
        self._worker = None
        if self._map_thread is not None:
            self._map_thread.shutdown(wait=False, cancel_futures=True)
            self._map_thread = None
        for pubs in self._pubs.values():
            for pub in pubs.values():
                self.destroy_publisher(pub)
        self._pubs = {}
        if self._map_sub is not None:
            self.destroy_subscription(self._map_sub)
            self._map_sub = None
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        self.config = None
        self.state = None
        if self._cache is not None:
            self._cache.close()  # its temporary directory of chunked tables, if it needed one
        self._environment = "not configured"

    def log_interface(self) -> None:
        cache = self._cache
        base = self.get_fully_qualified_name()
        topics = [f"{base}/{p}/{name}" for p, pubs in self._pubs.items() for name in pubs]
        services = [f"{base}/recompute", f"{base}/set_map"]
        services += self.queries.names if self.queries is not None else []
        self._info(
            f"problems {', '.join(self.config['problems'])} in frame "
            f"'{self.config['frame_id']}', environment: {self._environment}; "
            f"cache {cache.directory}"
            "\n  topics:   " + "\n            ".join(topics + ["/diagnostics"])
            + "\n  services: " + "\n            ".join(services)
            + (f"\n  (the query services are on node "
               f"{self.queries.node.get_fully_qualified_name()})" if self.queries else "")
        )

    # -- logging that survives the end of the context ---------------------------------------
    def _emit(self, level: str, message: str) -> None:
        # one call site per severity: rclpy refuses a call site whose severity changes
        if not self.context.ok():  # rosout is gone with the context: say it on stderr
            print(f"[{level.upper()}] [{self.get_name()}]: {message}", file=sys.stderr,
                  flush=True)
        elif level == "info":
            self.get_logger().info(message)
        elif level == "warning":
            self.get_logger().warning(message)
        elif level == "error":
            self.get_logger().error(message)
        else:
            self.get_logger().fatal(message)

    def _info(self, message: str) -> None:
        self._emit("info", message)

    def _warn(self, message: str) -> None:
        self._emit("warning", message)

    def _error(self, message: str) -> None:
        self._emit("error", message)

    def _limited_error(self, key: str):
        """An ERROR logger bounded like the warnings, for the faults a client can cause."""
        return limited(self.limiter, f"{key} (errors)", self._error)

    def _bad(self, key: str, message: str) -> None:
        line = self.limiter.admit(key, message)
        if line is not None:
            self._warn(line)

    # -- worker callbacks (worker thread) -------------------------------------------------
    def _on_ready(self, snapshot: Snapshot) -> None:
        state = self.state
        if state is None:
            return
        state.install(snapshot, self.get_clock().now().to_msg())
        self._last_error = ""
        sources = ", ".join(f"{p} {s}" for p, s in snapshot.sources.items())
        self._info(
            f"tables ready: generation {snapshot.generation} ({snapshot.reason}; {sources}) in "
            f"{snapshot.seconds:.2f} s, {time.time() - self.started:.2f} s after "
            f"{self.get_name()} started"
        )
        for warning in snapshot.model.warnings:
            self._warn(f"generation {snapshot.generation}: {warning}")
        self._publish(maps=True, values=True, markers=True)
        self._diagnostics()

    def _on_error(self, job: Job, message: str) -> None:
        self._last_error = f"generation {job.generation} ({job.reason}): {message}"
        if job.reason == "start-up" and self.state is not None and self.state.served is None:
            if self._fatal_start_up:
                self.fatal = message
                self._emit("fatal", f"start-up computation failed: {message}")
                rclpy.try_shutdown(context=self.context)
                return
            self.state.not_ready_reason = f"the computation failed: {message}"
        # a client's set_map starts each job: its failures are bounded like the warnings
        self._limited_error("computation")(f"{self._last_error}; still serving the previous "
                                           "tables")

    # -- publishing -----------------------------------------------------------------------
    def _publish(self, maps: bool, values: bool, markers: bool) -> None:
        """Publish the current snapshot's topics (read under the lock: never an older one)."""
        state = self.state
        with self._pub_lock:
            if state is None or not self._active or not self.context.ok():
                return
            served = state.served
            if served is None:
                return
            h = state.settings.default_horizon
            for problem, pubs in self._pubs.items():
                table = served.snapshot.tables[problem]
                heading = is_heading_grid(table.grid)
                if maps and heading:
                    for name, (layer, best) in HEADING_TOPICS.items():
                        pubs[name].publish(state.map_msg(
                            served, problem, state.default_query(layer, heading=best)))
                    # the certified maps of an (x, y, yaw) table: V_low at the worst heading
                    for name, layer in CERTIFIED_TOPICS.items():
                        if name in pubs and table.values_lower is not None:
                            pubs[name].publish(state.map_msg(
                                served, problem, state.default_query(layer, "lower")))
                elif maps:
                    pubs["risk_map"].publish(state.map_msg(served, problem,
                                                           state.default_query("risk")))
                    pubs["safe_set"].publish(state.map_msg(served, problem,
                                                           state.default_query("safe_set")))
                    for name, layer in CERTIFIED_TOPICS.items():
                        if name in pubs and table.values_lower is not None:
                            pubs[name].publish(state.map_msg(
                                served, problem, state.default_query(layer, "lower")))
                if values:
                    labels = [a["name"] for a in reversed(axis_description(table.grid))]
                    pubs["values"].publish(values_msg(table.values_at(h), h, labels))
                if markers and heading:
                    policy, shade, yaws, lengths = heading_markers(
                        table, served.snapshot.model.system, h, state.settings.marker_yaw)
                    pubs["policy_markers"].publish(policy_markers(
                        policy, yaws, shade, table.grid.planar(), served.snapshot.frame_id,
                        served.stamp, problem, lengths=lengths))
                elif markers:
                    policy, shade = marker_layers(table, h, state.settings.plan_policy)
                    pubs["policy_markers"].publish(policy_markers(
                        policy, table.actions[:, 0], shade, table.grid,
                        served.snapshot.frame_id, served.stamp, problem))

    def health(self) -> tuple[int, str, dict[str, str]]:
        """(level, message, values) of the ``/diagnostics`` status: that of the tables
        (:meth:`_tables_health`), at least WARN once a handler has failed, with the count and
        the last failure in the message (a node answering failed responses is not OK)."""
        level, message, values = self._tables_health()
        count = self.faults.count
        if count and self.state is not None:
            level = max(level, DiagnosticStatus.WARN)
            message = (f"{message}; {count} handler error{'s' if count > 1 else ''} (failed "
                       f"answers), the last: {self.faults.last}")
        return level, message, values

    def _tables_health(self) -> tuple[int, str, dict[str, str]]:
        """(level, message, values) of the tables and the serving threads."""
        state = self.state
        worker = self._worker
        values = {"environment": self._environment,
                  "computing": str(worker.busy if worker is not None else False),
                  "last_error": self._last_error,
                  "handler_errors": str(self.faults.count),
                  "last_handler_error": self.faults.last}
        thread = self._query_thread
        dead = thread.health() if thread is not None else None
        if state is None:
            return DiagnosticStatus.WARN, "not configured", values
        served = state.served
        if dead is not None:
            values["query_thread"] = dead
            return (DiagnosticStatus.ERROR, f"query services stopped ({dead}); restart the node",
                    values)
        inactive = "" if self._active else " (inactive: the services answer 'inactive')"
        if served is None:
            level = DiagnosticStatus.ERROR if self._last_error else DiagnosticStatus.WARN
            return level, f"not ready: {state.not_ready_reason}{inactive}", values
        snap = served.snapshot
        level = DiagnosticStatus.ERROR if self._last_error else DiagnosticStatus.OK
        message = (f"serving generation {snap.generation}" +
                   (" (recomputing)" if worker is not None and worker.busy else "") + inactive)
        values.update({
            "generation": str(snap.generation),
            "table_age_s": f"{time.time() - snap.finished:.1f}",
            "compute_time_s": f"{snap.seconds:.3f}",
            "sources": ", ".join(f"{p}={s}" for p, s in snap.sources.items()),
            "default_horizon": str(state.settings.default_horizon),
            "threshold": f"{state.settings.threshold:g}",
        })
        if snap.model.warnings:
            values["environment_warnings"] = "; ".join(snap.model.warnings)
            if level == DiagnosticStatus.OK:
                level = DiagnosticStatus.WARN
                message += f": {snap.model.warnings[0]}"
        for problem, table in snap.tables.items():
            # the crop and the engine: a grid's cell count alone overstates the work
            values[f"{problem}.solved_on"] = crop_summary(table.metadata)
            values[f"{problem}.engine"] = str(table.metadata.get("engine", "memory"))
        if any(t.values_lower is not None for t in snap.tables.values()):
            values["plan_policy"] = state.settings.plan_policy
            values.update(self._bound_gap(served))
        return level, message, values

    def _bound_gap(self, served) -> dict[str, str]:
        """Per problem with bounds, at ``default_horizon`` over the cells of the safe set:
        the mean and max of V_up - V_low (``both``; V - V_low with ``lower`` only) and the
        share of Omega(threshold) that the certified Omega_low(threshold) keeps (cached per
        generation, horizon and threshold)."""
        s = self.state.settings
        key = (served.snapshot.generation, s.default_horizon, s.threshold)
        cached = self._gap_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        out: dict[str, str] = {}
        for problem, table in served.snapshot.tables.items():
            if table.values_lower is None:
                continue
            stage = table.horizon - s.default_horizon
            low = table.values_lower[stage]
            upper = table.values_upper is not None
            high = table.values_upper[stage] if upper else table.values[stage]
            cells = table.safe_mask
            gap = (high - low)[cells] if cells.any() else np.zeros(1)
            what = "upper - lower" if upper else "nominal - lower"
            nominal = int(np.count_nonzero(table.values[stage] >= s.threshold))
            certified = int(np.count_nonzero(low >= s.threshold))
            out[f"{problem}.bound_gap"] = what
            out[f"{problem}.bound_gap_mean"] = f"{float(gap.mean()):.4g}"
            out[f"{problem}.bound_gap_max"] = f"{float(gap.max()):.4g}"
            out[f"{problem}.safe_set_cells"] = str(nominal)
            out[f"{problem}.certified_safe_set_cells"] = str(certified)
            out[f"{problem}.certified_share"] = (f"{certified / nominal:.4g}" if nominal
                                                 else "n/a (Omega(p) is empty)")
        self._gap_cache = (key, out)
        return out

    def _diagnostics(self) -> None:
        if not self.context.ok():
            return
        level, message, values = self.health()
        status = DiagnosticStatus(name=f"{self.get_fully_qualified_name()}: tables",
                                  hardware_id=self.get_fully_qualified_name(),
                                  level=level, message=message)
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    # -- parameters -----------------------------------------------------------------------
    def _candidate(self, params) -> ReachConfig:
        merged = dict(self._values)
        merged.update(parameter_values(params))
        return validate(merged, "parameter set", self._base_dir)

    def _typed_parameters(self, params: list[Parameter]) -> list[Parameter]:
        """rclpy's pre-set hook: integers for numbers become doubles; a value of another type
        is logged with the parameter's name (rclpy then refuses it: "Wrong parameter type")."""
        params = numbers_as_doubles(params)
        for error in wrong_types(params, "parameter set"):
            self._bad("parameters", f"rejected parameter change: {shorten(str(error), 300)}")
        return params

    def _check_parameters(self, params) -> SetParametersResult:
        try:
            self._candidate(params)
        except ConfigError as exc:
            self._bad("parameters", f"rejected parameter change: {shorten(str(exc), 300)}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params) -> None:
        candidate = self._candidate(params)
        self._values.update(parameter_values(params))
        for p in params:
            if self._refused.pop(p.name, None) is not None:
                self._info(f"parameter '{p.name}' is now valid"
                           + ("" if self._refused else "; configure can succeed"))
        if self.config is None or self.state is None:
            return
        old = self.state.settings
        self.config = candidate.with_given(self.config.given)  # still the user's names
        self.state.settings = new = _settings(candidate)
        names = {p.name for p in params}
        if "diagnostics_period" in names and self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = self.create_timer(candidate["diagnostics_period"],
                                                 self._diagnostics)
        horizon_changed = new.default_horizon != old.default_horizon
        policy_changed = new.plan_policy != old.plan_policy
        yaw_changed = new.marker_yaw != old.marker_yaw
        if self.state.served is not None and (policy_changed or yaw_changed) and \
                not horizon_changed:
            self._publish(maps=False, values=False, markers=True)
            self._info(f"republished policy_markers for plan.policy {new.plan_policy}, "
                       f"marker_yaw {new.marker_yaw:g}")
        if self.state.served is not None and (horizon_changed or new.threshold != old.threshold):
            self._publish(maps=True, values=horizon_changed, markers=horizon_changed)
            self._info(f"republished maps for default_horizon {new.default_horizon}, "
                       f"threshold {new.threshold:g}")

    # -- environment ----------------------------------------------------------------------
    def _check_map(self, cfg: ReachConfig, msg: OccupancyGrid
                   ) -> tuple[OccupancyMap | None, str]:
        """``(map, "")`` or ``(None, why not)``: the message's conversion, the size checks,
        the robot's inflation and the free-cell check. Runs on the map thread: its cost grows
        with the map and the footprint, and the executor's thread must keep serving."""
        try:
            occupancy = occupancy_from_msg(msg, cfg["frame_id"], cfg["max_cells"])
            grid_cfg = environment_config(cfg, occupancy)
            check_grid(grid_cfg)
            grid = build_grid(grid_cfg)
            safe, _ = build_regions(grid_cfg, occupancy, grid)
        except (InputError, ConfigError) as exc:
            return None, str(exc)
        if (needs_safe_set(cfg["problems"])
                and not gridded_safe_set(safe, grid, cfg["safety.path"]).any()):
            hint = overlap_hint(grid, occupancy)
            return None, ("the map leaves no free cell of the grid in the safe set"
                          + (f" ({hint})" if hint else ""))
        return occupancy, ""

    def _off_executor(self, work, *args) -> Future:
        """A future of ``work(*args)`` run on the map thread (one at a time, in order); the
        executor is woken when it is done, so that the coroutine awaiting it resumes."""
        future = Future(executor=self.executor)
        executor = self.executor

        def run() -> None:
            try:
                future.set_result(work(*args))
            except Exception as exc:  # noqa: BLE001 - handed to the awaiting handler
                future.set_exception(exc)
            try:
                if executor is not None:
                    executor.wake()
            except Exception:  # noqa: BLE001 - the executor was shut down meanwhile: no one waits
                pass

        self._map_thread.submit(run)
        return future

    async def _accept_map(self, msg: OccupancyGrid, reason: str) -> str | None:
        """Make ``msg`` the environment and recompute; None, or why it was refused."""
        cfg = self.config
        occupancy, refused = await self._off_executor(self._check_map, cfg, msg)
        if refused:
            return refused
        if self.config is not cfg or self._worker is None:
            return "the node was reconfigured while the map was checked"
        self._occupancy = occupancy
        self._environment = reason
        gen = self._worker.request(cfg, occupancy, reason)
        g = occupancy.grid
        self._info(
            f"{reason}: new {g.counts[0]} x {g.counts[1]} map at {g.resolution[0]:g} m; "
            f"recomputing as generation {gen} (the current tables are served until then)")
        return None

    async def _set_map(self, request: SetMap.Request, response: SetMap.Response
                       ) -> SetMap.Response:
        if not self._active:
            self._bad("set_map", f"set_map: {_INACTIVE}")
            response.success = False
            return response
        refused = await self._accept_map(request.map, "set_map")
        if refused is not None:
            self._bad("set_map", f"set_map: refused: {refused}")
        response.success = refused is None
        return response

    async def _on_map(self, msg: OccupancyGrid) -> None:
        topic = self.config["map.topic"]
        refused = await self._accept_map(msg, f"map topic {topic}")
        if refused is not None:
            self._bad("map topic", f"map topic {topic}: ignored: {refused}")

    async def _recompute(self, request: Trigger.Request, response: Trigger.Response):
        if not self._active:
            response.success = False
            response.message = _INACTIVE
            self._bad("recompute", f"recompute: {_INACTIVE}")
            return response
        if self._environment.startswith("waiting"):
            response.success = False
            response.message = f"not recomputing: {self._environment}"
        else:
            occupancy = self._occupancy
            if self._environment == "map file":
                try:
                    occupancy = await self._off_executor(load_map_file, self.config)
                except (MapFormatError, OSError) as exc:
                    response.success = False
                    response.message = f"not recomputing: {exc}"
                    self._bad("recompute", f"recompute: {response.message}")
                    return response
                self._occupancy = occupancy
            gen = self._worker.request(self.config, occupancy, "recompute", use_cache=False)
            response.success = True
            response.message = f"recomputing as generation {gen}"
        self._info(f"recompute: {response.message}")
        return response


def _failed_trigger(response: Trigger.Response | None) -> Trigger.Response:
    return Trigger.Response(success=False, message="internal error (see the node's log)")


def _failed_set_map(response: SetMap.Response | None) -> SetMap.Response:
    return SetMap.Response(success=False)


class ReachNode(ReachServing, Node):
    """The plain node: configured, computing and serving from its construction."""

    def __init__(self, files: ParamsFiles | None = None):
        Node.__init__(self, NODE_NAME)
        self._init_serving(files, fatal_start_up=True)
        self.configure()
        # the query executor exists before the worker starts: a failing start-up job shuts
        # the context down, after which no executor can be made
        self.activate()
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)
        self.log_interface()
        self.start_computing()


def run_node(make, argv: Sequence[str] | None, name: str, strict: bool = True) -> int:
    """Run a serving node (:func:`reach_ros.ros.runner.run_executable`).

    ``strict``: a parameter value the schema refuses ends the start-up (the plain node); the
    managed node passes False and fails ``configure`` instead."""
    return run_executable(make, argv, name, lambda args: check_params_files(args, strict),
                          (ConfigError, MapFormatError, OSError))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``reach_node``; returns the exit status (0, or 2 on a bad start-up)."""
    return run_node(ReachNode, argv, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
