"""The query services: ``~/<problem>/{get_risk_map, get_safe_set, get_certified_risk_map,
get_certified_safe_set, query_map, get_plan}``.

They read a :class:`ServingState`: the current :class:`Snapshot` (swapped in atomically by the
node when the worker finishes), the run-time settings (threshold, default horizon, plan step)
and a small LRU cache of map messages per (generation, problem, layer, horizon, p), so that no
request computes anything heavy: a map is built once, a plan is a few list lookups.

The services are hosted by a helper node named ``<node>_services`` (``/reach_node_services``,
in the node's namespace; visible in the ROS graph, so ``ros2 node info /reach_node_services``
lists them; no parameter or type-description services, no rosout) spun by its own executor
thread.
rclpy's executors rebuild their wait set in Python on every wake-up, at a cost that grows
with the number of entities (parameter services, timers, node-wide services, subscriptions);
keeping the hot path in a node of its own keeps each request's overhead near that of a
trivial service. Service names
are absolute (``<node fully qualified name>/<problem>/...``), so they are exactly where the
node's ``~/`` would put them.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, field

from builtin_interfaces.msg import Time
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap, GetPlan, LoadMap
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.chunked import ChunkedTable
from ..core.grid import Grid
from ..core.tables import ActionUnits
from .convert import empty_grid, occupancy_grid, path_msg
from .guard import Faults, WarningLimiter, clip, guarded, limited
from .headings import heading_view, is_heading_grid, pose_yaw, yaw_bin
from .layers import BOUNDS, LAYERS, bound_values, layer_data
from .plan import STOP_REASONS, PlanError, Planner
from .queries import MapQuery, QueryError, parse_map_url
from .worker import Snapshot

#: the largest ``builtin_interfaces/Time.sec`` (int32)
MAX_STAMP_SEC = 2**31 - 1


def services_node_name(node_name: str) -> str:
    """The name of the helper node that hosts ``node_name``'s query services: visible (no
    leading underscore), so the graph API and ``ros2 node info`` find them."""
    return f"{node_name}_services"


def service_qos(depth: int) -> QoSProfile:
    """QoS of every service: reliable, volatile, a request queue of ``depth`` (bursts)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

#: LoadMap result codes per QueryError kind
QUERY_CODES = {
    "unknown_layer": LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST,
    "bad_argument": LoadMap.Response.RESULT_INVALID_MAP_METADATA,
}
NOT_READY_CODE = LoadMap.Response.RESULT_UNDEFINED_FAILURE


@dataclass(frozen=True)
class Settings:
    """Run-time settings (parameters that can change without a recompute)."""

    frame_id: str
    default_horizon: int
    threshold: float
    step_period: float
    plan_policy: str = "nominal"  # get_plan follows the nominal or the robust policy
    marker_yaw: float = 0.0  # heading tables: the yaw whose bin policy_markers draws


@dataclass(frozen=True)
class Served:
    """A snapshot with what the services derive from it once."""

    snapshot: Snapshot
    planners: dict[str, Planner]
    stamp: Time
    #: planners under the robust policy, for the tables that have one (bounds.mode)
    robust: dict[str, Planner] = field(default_factory=dict)
    #: the (x, y, yaw) grid of each heading table (no entry for (x, y) tables), made once:
    #: ``table.grid`` parses the metadata on every call
    heading_grids: dict[str, Grid] = field(default_factory=dict)


class ServingState:
    """What the services read; every attribute is replaced whole, never mutated."""

    def __init__(self, settings: Settings, max_maps: int = 64):
        self.settings = settings
        self.served: Served | None = None
        self.not_ready_reason = "computing the first tables"
        self._maps: OrderedDict[tuple, OccupancyGrid] = OrderedDict()
        self._lock = threading.Lock()
        self._max_maps = max_maps

    def install(self, snapshot: Snapshot, stamp: Time) -> Served:
        """Make ``snapshot`` the served one (planners built here, outside any request)."""
        yaw = all(t.action_units is ActionUnits.YAW_RAD for t in snapshot.tables.values())
        system = snapshot.model.system
        planners = {p: Planner(t, system, yaw) for p, t in snapshot.tables.items()}
        robust = {p: Planner(t, system, yaw, robust=True) for p, t in snapshot.tables.items()
                  if t.policy_robust is not None}
        grids = {p: t.grid for p, t in snapshot.tables.items()}
        headings = {p: g for p, g in grids.items() if is_heading_grid(g)}
        served = Served(snapshot, planners, stamp, robust, headings)
        self.served = served
        with self._lock:
            self._maps.clear()
        return served

    def map_msg(self, served: Served, problem: str, query: MapQuery) -> OccupancyGrid:
        """The OccupancyGrid of a layer (cached per generation, problem, layer, horizon, p,
        bound and, on a heading table, yaw bin or heading reduction); ``query.bound`` must be
        one the table has (:meth:`has_bound`)."""
        p = query.p if query.layer == "safe_set" else math.nan
        grid = served.heading_grids.get(problem)
        view = None
        if grid is not None:
            view = yaw_bin(grid, query.yaw) if query.yaw is not None else query.heading
        key = (served.snapshot.generation, problem, query.layer, query.horizon, p, query.bound,
               view)
        with self._lock:
            msg = self._maps.get(key)
            if msg is not None:
                self._maps.move_to_end(key)
                return msg
        table = served.snapshot.tables[problem]
        values = bound_values(table, query.bound, query.horizon)
        if values is None:
            raise ValueError(f"table {problem!r} has no {query.bound} bound")
        if grid is not None:
            values = heading_view(values, grid, problem, query.yaw, query.heading)
        data = layer_data(query.layer, values, query.p)
        msg = occupancy_grid(data, table.grid.planar(), served.snapshot.frame_id, served.stamp)
        with self._lock:
            self._maps[key] = msg
            while len(self._maps) > self._max_maps:
                self._maps.popitem(last=False)
        return msg

    def default_query(self, layer: str, bound: str = "nominal",
                      heading: str | None = None) -> MapQuery:
        """The layer at ``default_horizon`` and ``threshold`` (on a heading table the
        ``heading`` reduction; where None, ``best`` for V and ``worst`` for a certified bound:
        a certified map certifies every heading of the cell, never only the best one)."""
        s = self.settings
        heading = heading or ("worst" if bound == "lower" else "best")
        return MapQuery(layer, s.default_horizon, s.threshold, bound, None, heading)


def has_bound(served: Served, problem: str, bound: str) -> bool:
    """Whether the served table of ``problem`` has ``bound`` (a key of :data:`BOUNDS`).

    Every table has its nominal V (a chunked table holds it on disk, with no ``values``
    array); the bounds are arrays of in-memory tables with ``bounds.mode`` lower or both."""
    if bound == "nominal":
        return True
    return getattr(served.snapshot.tables[problem], BOUNDS[bound], None) is not None


def kept_horizons(table) -> list[int] | None:
    """The horizons whose V a chunked table stores (``table.keep_horizons``); None for an
    in-memory table, which holds every horizon."""
    return table.kept_horizons if isinstance(table, ChunkedTable) else None


def _stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def step_nanoseconds(step_period: float) -> int:
    """``plan.step_period`` in whole nanoseconds (at least 1): the poses' stamps are start +
    i times this, exactly, so deadlines are compared in integers."""
    return max(1, int(round(step_period * 1e9)))


def plan_horizon(request: GetPlan.Request, settings: Settings, max_horizon: int) -> int:
    """The horizon of a plan request: ``default_horizon`` when ``goal.header.stamp`` is zero,
    else the whole steps from ``start.header.stamp`` to the goal stamp (the deadline),
    rounded down in integer nanoseconds: the last pose's stamp (start + h steps) is never
    after the deadline, and a deadline exactly h steps away gives h (a float quotient would
    round a deadline 1 ns short up, or an exact one down).

    Refused (:class:`PlanError`) when it is outside [0, ``max_horizon``], or when the poses'
    stamps (start + i steps, i = 0..horizon) would pass the largest ``Time.sec`` (int32)."""
    goal = request.goal.header.stamp
    start_ns = _stamp_ns(request.start.header.stamp)
    step_ns = step_nanoseconds(settings.step_period)
    if goal.sec == 0 and goal.nanosec == 0:
        h = settings.default_horizon
    else:
        h = (_stamp_ns(goal) - start_ns) // step_ns
        if not 0 <= h <= max_horizon:
            raise PlanError(f"goal stamp gives horizon {h}; it must be in [0, {max_horizon}] "
                            f"steps of {settings.step_period:g} s after the start stamp")
    last_sec = (start_ns + h * step_ns) // 1_000_000_000
    if last_sec > MAX_STAMP_SEC:
        raise PlanError(f"horizon {h} from start stamp {request.start.header.stamp.sec} s: the "
                        f"last pose's stamp ({last_sec} s) would pass the largest Time stamp "
                        f"({MAX_STAMP_SEC} s, int32)")
    return h


def _failed_query(response: LoadMap.Response) -> LoadMap.Response:
    return LoadMap.Response(result=NOT_READY_CODE)


class QueryServer:
    """Creates the helper node and the per-problem query services on it.

    Every handler is :func:`~reach_ros.ros.guard.guarded`: an unexpected exception is logged,
    counted in :attr:`faults` and answered with the defined failed response (empty map, LoadMap
    code 255, empty path); warnings about bad requests go through a :class:`WarningLimiter`.
    """

    def __init__(self, owner: Node, state: ServingState, problems: list[str],
                 queue_depth: int = 1000, faults: Faults | None = None,
                 limiter: WarningLimiter | None = None):
        self.state = state
        #: False while the managed node is inactive: every query gets its failed answer
        self.active = True
        self._log = owner.get_logger()
        self.faults = faults or Faults()
        self.limiter = limiter or WarningLimiter()
        self.node = Node(
            services_node_name(owner.get_name()),
            namespace=owner.get_namespace(),
            context=owner.context,
            use_global_arguments=False,
            start_parameter_services=False,
            enable_rosout=False,
            parameter_overrides=[Parameter("start_type_description_service", value=False)],
        )
        qos = service_qos(queue_depth)
        base = owner.get_fully_qualified_name().rstrip("/")
        self.names: list[str] = []
        frame = lambda: self.state.settings.frame_id  # noqa: E731 - read at failure time

        def failed_plan(response: GetPlan.Response) -> GetPlan.Response:
            response = GetPlan.Response()
            response.plan.header.frame_id = frame()
            return response

        def failed_map(response: GetMap.Response) -> GetMap.Response:
            response = GetMap.Response()
            response.map = empty_grid(frame())
            return response

        for problem in problems:
            for suffix, srv, handler, fallback in (
                ("get_risk_map", GetMap, self._get_map(problem, "risk"), failed_map),
                ("get_safe_set", GetMap, self._get_map(problem, "safe_set"), failed_map),
                ("get_certified_risk_map", GetMap, self._get_map(problem, "risk", "lower"),
                 failed_map),
                ("get_certified_safe_set", GetMap, self._get_map(problem, "safe_set", "lower"),
                 failed_map),
                ("query_map", LoadMap, self._query_map(problem), _failed_query),
                ("get_plan", GetPlan, self._get_plan(problem), failed_plan),
            ):
                name = f"{base}/{problem}/{suffix}"
                self.node.create_service(srv, name, self._guard(f"{problem}/{suffix}", handler,
                                                                fallback), qos_profile=qos)
                self.names.append(name)
        self._handlers = {p: self._query_map(p) for p in problems}
        self.node.create_service(LoadMap, f"{base}/query_map",
                                 self._guard("query_map", self._query_any, _failed_query),
                                 qos_profile=qos)
        self.names.append(f"{base}/query_map")

    def _guard(self, service: str, handler, fallback):
        """``handler`` guarded; its ERROR lines bounded like the warnings (a client that
        keeps hitting a fault cannot flood the log), under a key of their own."""
        return guarded(service, handler, fallback, self.faults,
                       limited(self.limiter, f"{service} (errors)", self._log.error))

    def destroy(self) -> None:
        self.node.destroy_node()

    # -- helpers --------------------------------------------------------------------------
    def _served(self, service: str) -> Served | None:
        if not self.active:
            self._bad(service, "inactive: activate the node (lifecycle) to query it")
            return None
        served = self.state.served
        if served is None:
            self._bad(service, f"not ready ({self.state.not_ready_reason})")
        return served

    def _bad(self, service: str, reason: str) -> None:
        line = self.limiter.admit(service, f"{service}: {reason}")
        if line is not None:
            self._log.warning(line)

    # -- handlers -------------------------------------------------------------------------
    def _get_map(self, problem: str, layer: str, bound: str = "nominal"):
        """``get_risk_map`` / ``get_safe_set`` (nominal V), or with ``bound`` lower their
        certified twins ``get_certified_*`` (V_low; an empty map and a logged reason where the
        table has no bounds, ``bounds.mode`` none)."""
        name = "risk_map" if layer == "risk" else layer
        service = f"{problem}/get_{'certified_' if bound == 'lower' else ''}{name}"

        def handle(request: GetMap.Request, response: GetMap.Response) -> GetMap.Response:
            served = self._served(service)
            if served is None:
                response.map = empty_grid(self.state.settings.frame_id)
            elif not has_bound(served, problem, bound):
                mode = served.snapshot.model.config["bounds.mode"]
                self._bad(service, f"this table has no certified bound (bounds.mode is "
                                   f"{mode!r}; set it to 'lower' or 'both')")
                response.map = empty_grid(self.state.settings.frame_id)
            else:
                response.map = self.state.map_msg(served, problem,
                                                  self.state.default_query(layer, bound))
            return response

        return handle

    def _query_map(self, problem: str):
        service = f"{problem}/query_map"

        def handle(request: LoadMap.Request, response: LoadMap.Response) -> LoadMap.Response:
            served = self._served(service)
            if served is None:
                response.result = NOT_READY_CODE
                return response
            s = self.state.settings
            table = served.snapshot.tables[problem]
            try:
                query = parse_map_url(request.map_url, s.default_horizon, s.threshold,
                                      table.horizon, problem in served.heading_grids)
            except QueryError as exc:
                self._bad(service, f"map_url {clip(request.map_url)}: {exc.reason}")
                response.result = QUERY_CODES[exc.kind]
                return response
            if not has_bound(served, problem, query.bound):
                mode = served.snapshot.model.config["bounds.mode"]
                self._bad(service, f"map_url {clip(request.map_url)}: no {query.bound} bound "
                                   f"in this table (bounds.mode is {mode!r}; lower needs "
                                   "'lower' or 'both', upper needs 'both')")
                response.result = LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
                return response
            kept = kept_horizons(table)
            if kept is not None and query.horizon not in kept:
                self._bad(service, f"map_url {clip(request.map_url)}: V at horizon "
                                   f"{query.horizon} is not kept in this chunked table "
                                   f"(table.keep_horizons); kept: {clip(kept)}")
                response.result = LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
                return response
            response.map = self.state.map_msg(served, problem, query)
            response.result = LoadMap.Response.RESULT_SUCCESS
            return response

        return handle

    def _query_any(self, request: LoadMap.Request, response: LoadMap.Response):
        """Node-wide ``~/query_map``: ``map_url`` is ``<problem>/<layer>[?...]``."""
        url = request.map_url.strip()
        problem, sep, rest = url.partition("/")
        handler = self._handlers.get(problem)
        if handler is None or not sep:
            known = ", ".join(self._handlers)
            if handler is not None:
                why = (f"names problem {problem!r} but no layer: use '{problem}/<layer>[?...]' "
                       f"with a layer of {', '.join(sorted(LAYERS))}")
            elif problem.partition("?")[0] in LAYERS:
                why = (f"names layer {clip(problem.partition('?')[0])} but no problem: use "
                       f"'<problem>/{problem}' with a problem of {known}")
            else:
                why = (f"unknown problem {clip(problem)}; served: {known} "
                       "(use '<problem>/<layer>?...')")
            self._bad("query_map", f"map_url {clip(request.map_url)}: {why}")
            response.result = LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
            return response
        request.map_url = rest
        return handler(request, response)

    def _get_plan(self, problem: str):
        service = f"{problem}/get_plan"
        log = self._log

        def handle(request: GetPlan.Request, response: GetPlan.Response) -> GetPlan.Response:
            served = self._served(service)
            frame = self.state.settings.frame_id
            response.plan.header.frame_id = frame
            if served is None:
                return response
            settings = self.state.settings
            start = request.start
            try:
                if settings.plan_policy == "robust":
                    planner = served.robust.get(problem)
                    if planner is None:
                        raise PlanError("plan.policy is 'robust' but this table has no robust "
                                        "policy (bounds.mode none)")
                else:
                    planner = served.planners[problem]
                if start.header.frame_id not in ("", frame):
                    raise PlanError(f"frame_id {clip(start.header.frame_id)} is not the node's "
                                    f"frame {frame!r}")
                horizon = plan_horizon(request, settings, planner.horizon)
                pos = start.pose.position
                yaw = pose_yaw(start.pose.orientation) if planner.heading else None
                points, reason = planner.plan_with_reason(pos.x, pos.y, horizon, yaw)
            except PlanError as exc:
                self._bad(service, str(exc))
                return response
            if log.is_enabled_for(LoggingSeverity.DEBUG):
                at = f", yaw {yaw:g} (bin {planner.yaw_bin(yaw)})" if yaw is not None else ""
                log.debug(f"{service}: {len(points)} poses from ({pos.x:g}, {pos.y:g}{at}), "
                          f"horizon {horizon}: stopped: {STOP_REASONS[reason]}")
            step_ns = step_nanoseconds(settings.step_period)
            response.plan = path_msg(points, frame, _stamp_ns(start.header.stamp), step_ns)
            return response

        return handle
