"""``reach_node``: serves the tables of the configured problems over ROS 2 (DESIGN.md section 4).

Run ``ros2 run reach_ros reach_node --ros-args --params-file config/paper_room.yaml`` (or
``reach_node --ros-args ...`` from the project's virtual environment). The node validates its
parameters, then computes (or loads from the cache) the tables of every problem in a
background :class:`~reach_ros.ros.worker.Worker` while the executors keep answering; until the
first tables exist every query answers "not ready" (empty map or plan, LoadMap code 255) with a
logged reason. Topics per problem ``~/<problem>/{risk_map, safe_set, values, policy_markers}``
(transient_local, reliable, depth 1) are republished after every recompute and after a run-time
change of ``threshold`` or ``default_horizon``; ``/diagnostics`` reports status and table age.
Node-wide services: ``~/recompute`` (std_srvs/Trigger) and ``~/set_map`` (nav_msgs/SetMap);
the per-problem query services live in :mod:`reach_ros.ros.server`.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import SetMap
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float32MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..cache import TableCache
from ..config import NODE_NAME, ConfigError, ReachConfig, validate
from ..mapio import MapFormatError, OccupancyMap
from ..model import build_grid, build_regions, load_environment_map
from .convert import InputError, occupancy_from_msg, policy_markers, values_msg
from .params import (
    DEFAULT_SOURCE,
    ParamsFiles,
    check_params_files,
    parameter_values,
    read_config,
)
from .server import QueryServer, ServingState, Settings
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
_IMPORTED = time.time()


def process_start_time() -> float:
    """Wall-clock time at which this process started (Linux /proc; else module import)."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return time.time() - uptime + int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return _IMPORTED


def _settings(cfg: ReachConfig) -> Settings:
    return Settings(cfg["frame_id"], cfg["default_horizon"], cfg["threshold"],
                    cfg["plan.step_period"])


def needs_safe_set(problems: Sequence[str]) -> bool:
    """Whether any problem uses the safe set A (all but the pure reach problems)."""
    return any(not p.startswith("reach_m") for p in problems)


class ReachNode(Node):
    """The node: parameters, worker, topics, diagnostics, ``recompute`` and ``set_map``."""

    def __init__(self, files: ParamsFiles | None = None):
        super().__init__(NODE_NAME)
        self.started = process_start_time()
        self.fatal: str | None = None
        log = self.get_logger()
        files = files or ParamsFiles(DEFAULT_SOURCE, Path.cwd(), frozenset())
        self._base_dir = files.base_dir
        self.config = read_config(self, files.source, self._base_dir)
        overrides = getattr(self, "_parameter_overrides", None)
        if overrides is not None and files.names - set(overrides):
            fqn = self.get_fully_qualified_name()
            raise ConfigError(files.source, fqn, f"a section that applies to {fqn}: rcl "
                              f"matches sections by fully qualified name, so write '{fqn}:', "
                              f"'/**/{self.get_name()}:' or '/**:'")
        cfg = self.config
        self._grid = build_grid(cfg)
        self._occupancy: OccupancyMap | None = load_environment_map(cfg)
        self._environment = "map file" if self._occupancy is not None else "parameters"
        build_regions(cfg, self._occupancy)  # box/polygon errors fail start-up here
        if cfg["map.topic"] and self._occupancy is None:
            self._environment = "waiting for " + cfg["map.topic"]
        self.state = ServingState(_settings(cfg))
        self._last_error = ""
        self._pub_lock = threading.Lock()
        self._pubs = {
            problem: {name: self.create_publisher(kind, f"~/{problem}/{name}", LATCHED)
                      for name, kind in TOPICS}
            for problem in cfg["problems"]
        }
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_service(Trigger, "~/recompute", self._recompute)
        self.create_service(SetMap, "~/set_map", self._set_map)
        if cfg["map.topic"]:
            self.create_subscription(OccupancyGrid, cfg["map.topic"], self._on_map, LATCHED)
        self.queries = QueryServer(self, self.state, list(cfg["problems"]))
        # made before the worker starts: a failing start-up job shuts the context down
        self._query_executor = SingleThreadedExecutor(context=self.context)
        self._query_executor.add_node(self.queries.node)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)
        cache = TableCache(os.path.expanduser(cfg["cache_dir"]) or None, log=log.warning)
        self._worker = Worker(cache, self._on_ready, self._on_error, log.info)
        self._diag_timer = self.create_timer(cfg["diagnostics_period"], self._diagnostics)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._log_interface(cache)
        if cfg["map.topic"] and self._occupancy is None:
            self.state.not_ready_reason = f"waiting for the first map on {cfg['map.topic']}"
            log.info(self.state.not_ready_reason)
        else:
            self._worker.request(cfg, self._occupancy, "start-up")

    # -- start-up and shutdown ------------------------------------------------------------
    def _log_interface(self, cache: TableCache) -> None:
        base = self.get_fully_qualified_name()
        topics = [f"{base}/{p}/{name}" for p in self._pubs for name, _ in TOPICS]
        services = [f"{base}/recompute", f"{base}/set_map", *self.queries.names]
        self.get_logger().info(
            f"problems {', '.join(self.config['problems'])} in frame "
            f"'{self.config['frame_id']}', environment: {self._environment}; "
            f"cache {cache.directory}"
            "\n  topics:   " + "\n            ".join(topics + ["/diagnostics"])
            + "\n  services: " + "\n            ".join(services)
        )

    def spin(self) -> None:
        """Spin this node (calling thread) and the query node (own thread) until shutdown."""
        queries = self._query_executor
        thread = threading.Thread(target=_spin_quietly, args=(queries,), name="reach_queries",
                                  daemon=True)
        thread.start()
        try:
            self._executor.spin()
        finally:
            queries.shutdown(timeout_sec=5.0)
            self._executor.shutdown(timeout_sec=5.0)
            thread.join(5.0)

    def close(self) -> None:
        """Stop the worker (a job in progress is abandoned, nothing half-written is kept)."""
        print("reach_node: shutting down", file=sys.stderr)
        if not self._worker.stop(timeout=30.0):
            self.get_logger().warning("worker did not stop within 30 s")
        self.queries.destroy()
        self.destroy_node()

    # -- worker callbacks (worker thread) -------------------------------------------------
    def _on_ready(self, snapshot: Snapshot) -> None:
        self.state.install(snapshot, self.get_clock().now().to_msg())
        self._last_error = ""
        sources = ", ".join(f"{p} {s}" for p, s in snapshot.sources.items())
        self.get_logger().info(
            f"tables ready: generation {snapshot.generation} ({snapshot.reason}; {sources}) in "
            f"{snapshot.seconds:.2f} s, {time.time() - self.started:.2f} s after process start"
        )
        self._publish(maps=True, values=True, markers=True)
        self._diagnostics()

    def _on_error(self, job: Job, message: str) -> None:
        self._last_error = f"generation {job.generation} ({job.reason}): {message}"
        if job.reason == "start-up" and self.state.served is None:
            self.fatal = message
            self.get_logger().fatal(f"start-up computation failed: {message}")
            rclpy.try_shutdown(context=self.context)
            return
        self.get_logger().error(f"{self._last_error}; still serving the previous tables")

    # -- publishing -----------------------------------------------------------------------
    def _publish(self, maps: bool, values: bool, markers: bool) -> None:
        """Publish the current snapshot's topics (read under the lock: never an older one)."""
        state = self.state
        with self._pub_lock:
            served = state.served
            if served is None:
                return
            h = state.settings.default_horizon
            for problem, pubs in self._pubs.items():
                table = served.snapshot.tables[problem]
                if maps:
                    pubs["risk_map"].publish(state.map_msg(served, problem,
                                                           state.default_query("risk")))
                    pubs["safe_set"].publish(state.map_msg(served, problem,
                                                           state.default_query("safe_set")))
                if values:
                    pubs["values"].publish(values_msg(table.values_at(h), h))
                if markers:
                    yaw = table.metadata.get("action_units") == "yaw_rad"
                    policy = table.policy_at(h) if yaw and h >= 1 else None
                    pubs["policy_markers"].publish(policy_markers(
                        policy, table.actions[:, 0], table.values_at(h), table.grid,
                        served.snapshot.frame_id, served.stamp, problem))

    def _diagnostics(self) -> None:
        served = self.state.served
        now = time.time()
        status = DiagnosticStatus(name=f"{self.get_fully_qualified_name()}: tables",
                                  hardware_id=self.get_fully_qualified_name())
        values = {"environment": self._environment, "computing": str(self._worker.busy),
                  "last_error": self._last_error}
        if served is None:
            status.level = DiagnosticStatus.ERROR if self._last_error else DiagnosticStatus.WARN
            status.message = f"not ready: {self.state.not_ready_reason}"
        else:
            snap = served.snapshot
            status.level = DiagnosticStatus.ERROR if self._last_error else DiagnosticStatus.OK
            status.message = (f"serving generation {snap.generation}" +
                              (" (recomputing)" if self._worker.busy else ""))
            values.update({
                "generation": str(snap.generation),
                "table_age_s": f"{now - snap.finished:.1f}",
                "compute_time_s": f"{snap.seconds:.3f}",
                "sources": ", ".join(f"{p}={s}" for p, s in snap.sources.items()),
                "default_horizon": str(self.state.settings.default_horizon),
                "threshold": f"{self.state.settings.threshold:g}",
            })
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    # -- parameters -----------------------------------------------------------------------
    def _candidate(self, params) -> ReachConfig:
        merged = dict(self.config.params)
        merged.update(parameter_values(params))
        return validate(merged, "parameter set", self._base_dir)

    def _check_parameters(self, params) -> SetParametersResult:
        try:
            self._candidate(params)
        except ConfigError as exc:
            self.get_logger().warning(f"rejected parameter change: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params) -> None:
        old = self.state.settings
        self.config = self._candidate(params)
        self.state.settings = new = _settings(self.config)
        names = {p.name for p in params}
        if "diagnostics_period" in names:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = self.create_timer(self.config["diagnostics_period"],
                                                 self._diagnostics)
        horizon_changed = new.default_horizon != old.default_horizon
        if self.state.served is not None and (horizon_changed or new.threshold != old.threshold):
            self._publish(maps=True, values=horizon_changed, markers=horizon_changed)
            self.get_logger().info(f"republished maps for default_horizon {new.default_horizon}, "
                                   f"threshold {new.threshold:g}")

    # -- environment ----------------------------------------------------------------------
    def _accept_map(self, msg: OccupancyGrid, reason: str) -> str | None:
        """Make ``msg`` the environment and recompute; None, or why it was refused."""
        try:
            occupancy = occupancy_from_msg(msg, self.config["frame_id"])
        except InputError as exc:
            return str(exc)
        safe, _ = build_regions(self.config, occupancy)
        if needs_safe_set(self.config["problems"]) and not safe.mask(self._grid).any():
            return "the map leaves no free cell of the grid in the safe set"
        self._occupancy = occupancy
        self._environment = reason
        gen = self._worker.request(self.config, occupancy, reason)
        g = occupancy.grid
        self.get_logger().info(
            f"{reason}: new {g.counts[0]} x {g.counts[1]} map at {g.resolution[0]:g} m; "
            f"recomputing as generation {gen} (the current tables are served until then)")
        return None

    def _set_map(self, request: SetMap.Request, response: SetMap.Response) -> SetMap.Response:
        refused = self._accept_map(request.map, "set_map")
        if refused is not None:
            self.get_logger().warning(f"set_map: refused: {refused}")
        response.success = refused is None
        return response

    def _on_map(self, msg: OccupancyGrid) -> None:
        refused = self._accept_map(msg, f"map topic {self.config['map.topic']}")
        if refused is not None:
            self.get_logger().warning(f"map topic {self.config['map.topic']}: ignored: {refused}")

    def _recompute(self, request: Trigger.Request, response: Trigger.Response):
        if self._environment.startswith("waiting"):
            response.success = False
            response.message = f"not recomputing: {self._environment}"
        else:
            occupancy = self._occupancy
            if self._environment == "map file":
                try:
                    occupancy = load_environment_map(self.config)
                except (MapFormatError, OSError) as exc:
                    response.success = False
                    response.message = f"not recomputing: {exc}"
                    self.get_logger().warning(f"recompute: {response.message}")
                    return response
                self._occupancy = occupancy
            gen = self._worker.request(self.config, occupancy, "recompute", use_cache=False)
            response.success = True
            response.message = f"recomputing as generation {gen}"
        self.get_logger().info(f"recompute: {response.message}")
        return response


def _spin_quietly(executor: SingleThreadedExecutor) -> None:
    try:
        executor.spin()
    except (ExternalShutdownException, KeyboardInterrupt):
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``reach_node``; returns the exit status (0, or 2 on a bad start-up)."""
    args = list(sys.argv if argv is None else argv)
    try:
        files = check_params_files(args)
    except ConfigError as exc:
        print(f"reach_node: error: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=args)
    try:
        node = ReachNode(files)
    except (ConfigError, MapFormatError, OSError) as exc:
        print(f"reach_node: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        node.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.close()
        rclpy.try_shutdown()
    if node.fatal:
        print(f"reach_node: error: {node.fatal}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
