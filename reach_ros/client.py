"""A small Python client of ``reach_node`` for scripts and notebooks.

    from reach_ros.client import ReachClient
    from reach_ros.mapio import load_map_yaml

    with ReachClient(problem="reach_avoid_max") as reach:
        reach.probability(10.0, 5.0)           # V at the published horizon, from ~/values
        reach.action(10.0, 5.0, horizon=20)    # optimal yaw (rad), via ~/get_plan
        reach.plan(10.0, 5.0).points           # nominal closed-loop path, via ~/get_plan
        reach.safe_set(0.99, horizon=20).contains(10.0, 5.0)   # via ~/query_map

        reach.set_map(load_map_yaml("room.yaml"))   # via ~/set_map (the tables recompute)
        reach.recompute()                      # via ~/recompute
        reach.status()                         # the node's /diagnostics status

The client runs its own rclpy context, node and executor thread, so it works next to (or
without) the caller's own ROS code; ``with`` or :meth:`ReachClient.close` releases them, and a
client left open is closed when collected or at interpreter exit. Failures raise
:class:`ReachClientError` with the reason.
The ``reach-ros plan | query | set-map | recompute | status`` commands are built on it.
"""

from __future__ import annotations

import math
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetPlan, LoadMap, SetMap
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float32MultiArray
from std_srvs.srv import Trigger

from .core.grid import Grid, heading_grid
from .mapio import OccupancyMap
from .ros.convert import (
    grid_from_info,
    map_info,
    quaternion_yaw,
    time_msg,
    time_seconds,
    values_from_msg,
    yaw_quaternion,
)
from .ros.plan import wrap_yaw
from .ros.spinner import SpinningNode

_LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: QoS of the client's service clients: every client of a service receives every response of
#: that service on its response reader, so a burst of other clients' answers can push its own
#: out of rclpy's default history of 10 (docs/node.md, "Bursts")
_SERVICE = QoSProfile(depth=256, reliability=ReliabilityPolicy.RELIABLE)
_RESULTS = {
    LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST: "unknown layer",
    LoadMap.Response.RESULT_INVALID_MAP_DATA: "invalid map data",
    LoadMap.Response.RESULT_INVALID_MAP_METADATA: "bad arguments (p or horizon)",
    LoadMap.Response.RESULT_UNDEFINED_FAILURE: "not ready (no tables yet)",
}


class ReachClientError(RuntimeError):
    """The node is unreachable, not ready, or refused the request."""


@dataclass(frozen=True)
class Plan:
    """A ``get_plan`` answer: points (n, 2) in metres, yaw per point (NaN: none), stamps (s)."""

    points: np.ndarray
    yaws: np.ndarray
    stamps: np.ndarray

    @property
    def action(self) -> float | None:
        """The optimal yaw at the start, or None where no action matters (one-point plan)."""
        return float(self.yaws[0]) if len(self.points) > 1 else None


@dataclass(frozen=True)
class SafeSet:
    """Omega(p) = {x : V(x) >= p} as a boolean mask (rows = y, cols = x) on ``grid``."""

    mask: np.ndarray
    grid: Grid
    frame_id: str

    def contains(self, x: float, y: float) -> bool:
        """Whether (x, y) lies in Omega(p) (False off the grid)."""
        idx = int(self.grid.cell_index(np.array([[x, y]]))[0])
        return idx >= 0 and bool(self.mask.reshape(-1)[idx])


class ReachClient:
    """Client of one problem of one ``reach_node``."""

    def __init__(self, problem: str | None = None, node_name: str = "/reach_node",
                 timeout: float = 10.0):
        self.node_name = "/" + node_name.strip("/")
        self.timeout = timeout
        self._ros = SpinningNode("reach_client")
        # an unclosed client (``ReachClient().parameter("threshold")``, or one still alive at
        # exit) is closed when it is collected or, at the latest, at interpreter exit: an
        # executor thread still waiting in rcl while the interpreter finalises aborts the
        # process ("terminate called without an active exception")
        self._closer = weakref.finalize(self, self._ros.close)
        self._node = self._ros.node
        self._latest: dict[str, Any] = {}
        self._services: dict[tuple, Any] = {}
        self._got = threading.Condition()
        try:
            problems = list(self.parameter("problems"))
            if problem is None:
                problem = problems[0]
            if problem not in problems:
                raise ReachClientError(f"unknown problem {problem!r}: {self.node_name} serves "
                                       f"{', '.join(problems)}")
        except BaseException:
            self.close()
            raise
        self.problem = problem
        base = f"{self.node_name}/{problem}"
        self._plan = self._node.create_client(GetPlan, f"{base}/get_plan", qos_profile=_SERVICE)
        self._query = self._node.create_client(LoadMap, f"{base}/query_map", qos_profile=_SERVICE)
        for name, kind in (("values", Float32MultiArray), ("risk_map", OccupancyGrid),
                           ("risk_map_best_heading", OccupancyGrid)):
            self._node.create_subscription(kind, f"{base}/{name}", self._keeper(name),
                                           _LATCHED)

    # -- plumbing -------------------------------------------------------------------------
    def _keeper(self, name: str) -> Callable[[Any], None]:
        """The subscription callback that keeps the latest message on ``name``. It holds the
        client weakly, so that the node's callbacks do not keep an unclosed client alive (it
        is then closed when collected)."""
        ref = weakref.ref(self)

        def keep(msg: Any) -> None:
            client = ref()
            if client is not None:
                client._on_msg(name, msg)

        return keep

    def _on_msg(self, name: str, msg: Any) -> None:
        with self._got:
            self._latest[name] = msg
            self._got.notify_all()

    def _call(self, client, request: Any) -> Any:
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise ReachClientError(f"service {client.srv_name} is not available")
        try:
            return self._ros.call_client(client, request, self.timeout)
        except TimeoutError as exc:
            raise ReachClientError(str(exc)) from None

    def _message(self, name: str) -> Any:
        with self._got:
            if not self._got.wait_for(lambda: name in self._latest, self.timeout):
                raise ReachClientError(f"no message on {self.node_name}/{self.problem}/{name} "
                                       f"within {self.timeout} s (no tables yet?)")
            return self._latest[name]

    def parameter(self, name: str) -> Any:
        """The current value of one of the node's parameters."""
        client = self._node.create_client(GetParameters, f"{self.node_name}/get_parameters")
        try:
            response = self._call(client, GetParameters.Request(names=[name]))
        finally:
            self._node.destroy_client(client)
        return parameter_value_to_python(response.values[0])

    # -- queries --------------------------------------------------------------------------
    def probability(self, x: float, y: float, horizon: int | None = None,
                    yaw: float | None = None) -> float:
        """V(x, y) from the ``values`` topic (published at the node's ``default_horizon``), or
        V(x, y, yaw) on an (x, y, yaw) table (``yaw`` in radians, REP 103, required there).

        ``horizon``, if given, must be the published one (else :class:`ValueError`: use
        :meth:`safe_set` for other horizons). Off the grid the value is 0.
        """
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"point ({x}, {y}) is not finite")
        values, published = values_from_msg(self._message("values"))
        if horizon is not None and horizon != published:
            raise ValueError(f"the values topic carries horizon {published}, not {horizon} "
                             "(set the node's default_horizon, or use safe_set)")
        if values.ndim == 3:
            if yaw is None or not math.isfinite(yaw):
                raise ValueError(f"an (x, y, yaw) table needs a finite yaw, got {yaw}")
            planar = grid_from_info(self._message("risk_map_best_heading").info)
            # wrapped here: the grid's float mod would put a huge yaw in the wrong bin
            grid, point = heading_grid(planar, values.shape[0]), [x, y, wrap_yaw(yaw)]
        else:
            grid, point = grid_from_info(self._message("risk_map").info), [x, y]
        idx = int(grid.cell_index(np.array([point]))[0])
        return float(values.reshape(-1)[idx]) if idx >= 0 else 0.0

    def plan(self, x: float, y: float, horizon: int | None = None,
             yaw: float | None = None) -> Plan:
        """The nominal closed-loop plan from (x, y) with ``horizon`` steps remaining
        (default: the node's ``default_horizon``), facing ``yaw`` (radians, REP 103; default
        0: the identity orientation), which an (x, y, yaw) table plans from and an (x, y)
        table ignores."""
        request = GetPlan.Request()
        request.start.pose.position.x = float(x)
        request.start.pose.position.y = float(y)
        request.start.pose.orientation = yaw_quaternion(0.0 if yaw is None else float(yaw))
        if horizon is not None:
            # the node reads the horizon off the deadline: goal stamp - start stamp, in steps
            if horizon < 0:
                raise ValueError(f"horizon must be >= 0, got {horizon}")
            step_ns = int(round(float(self.parameter("plan.step_period")) * 1e9))
            start_ns = 1_000_000_000  # non-zero, so that horizon 0 is not an unset deadline
            goal_ns = start_ns + int(horizon) * step_ns
            request.start.header.stamp.sec = start_ns // 1_000_000_000
            request.goal.header.stamp.sec = goal_ns // 1_000_000_000
            request.goal.header.stamp.nanosec = goal_ns % 1_000_000_000
        poses = self._call(self._plan, request).plan.poses
        if not poses:
            raise ReachClientError(
                f"{self._plan.srv_name} returned no plan from ({x}, {y}) (start off the grid or "
                "in a wall, bad horizon, or no tables yet; the node's log says which)")
        t0 = time_seconds(poses[0].header.stamp)
        yaws = [quaternion_yaw(p.pose.orientation) for p in poses]
        if len(poses) == 1:
            yaws = [math.nan]
        return Plan(
            np.array([[p.pose.position.x, p.pose.position.y] for p in poses]),
            np.array(yaws),
            np.array([time_seconds(p.header.stamp) - t0 for p in poses]),
        )

    def query(self, url: str, problem: str | None = None) -> OccupancyGrid:
        """The map of a ``query_map`` request, e.g. ``safe_set?p=0.99&horizon=20``, for this
        client's problem or another served one (via the node-wide ``~/query_map``)."""
        if problem is None or problem == self.problem:
            client, full = self._query, url
        else:
            client = self._service(LoadMap, f"{self.node_name}/query_map")
            full = f"{problem}/{url}"
        response = self._call(client, LoadMap.Request(map_url=full))
        if response.result != LoadMap.Response.RESULT_SUCCESS:
            reason = _RESULTS.get(response.result, f"result {response.result}")
            raise ReachClientError(f"query_map {full!r} failed: {reason} (the node's log says "
                                   "why)")
        return response.map

    def set_map(self, occupancy: OccupancyMap, frame_id: str = "") -> None:
        """Make ``occupancy`` the node's environment (``~/set_map``; the tables are rebuilt in
        the background). Raises :class:`ReachClientError` if the node refuses it."""
        msg = OccupancyGrid()
        msg.header.frame_id = frame_id
        msg.header.stamp = time_msg(time.time())
        msg.info = map_info(occupancy.grid, msg.header.stamp)
        msg.data = np.ascontiguousarray(occupancy.data, np.int8).ravel().tolist()
        client = self._service(SetMap, f"{self.node_name}/set_map")
        if not self._call(client, SetMap.Request(map=msg)).success:
            raise ReachClientError(f"{client.srv_name} refused the map (the node's log says "
                                   "why)")

    def recompute(self) -> str:
        """Ask the node to rebuild its tables (``~/recompute``); its answer."""
        client = self._service(Trigger, f"{self.node_name}/recompute")
        response = self._call(client, Trigger.Request())
        if not response.success:
            raise ReachClientError(f"{client.srv_name}: {response.message}")
        return response.message

    def status(self) -> dict[str, Any]:
        """The node's latest ``/diagnostics`` status: ``level`` (0 OK, 1 WARN, 2 ERROR),
        ``message`` and the key/value pairs under ``values``."""
        got: list[Any] = []
        event = threading.Event()

        def on_msg(msg: DiagnosticArray) -> None:
            for st in msg.status:
                if st.hardware_id == self.node_name and not event.is_set():
                    got.append(st)
                    event.set()

        sub = self._node.create_subscription(DiagnosticArray, "/diagnostics", on_msg, 10)
        try:
            if not event.wait(self.timeout):
                raise ReachClientError(f"no /diagnostics from {self.node_name} within "
                                       f"{self.timeout} s")
        finally:
            self._node.destroy_subscription(sub)
        st = got[0]
        return {"level": int.from_bytes(st.level, "little") if isinstance(st.level, bytes)
                else int(st.level), "message": st.message,
                "values": {kv.key: kv.value for kv in st.values}}

    def _service(self, srv_type: type, name: str):
        key = (srv_type, name)
        client = self._services.get(key)
        if client is None:
            client = self._services[key] = self._node.create_client(srv_type, name,
                                                                    qos_profile=_SERVICE)
        return client

    def action(self, x: float, y: float, horizon: int | None = None) -> float | None:
        """The optimal yaw (rad) at (x, y), or None where no action matters."""
        return self.plan(x, y, horizon).action

    def safe_set(self, p: float | None = None, horizon: int | None = None) -> SafeSet:
        """Omega(p) at ``horizon`` via ``query_map`` (defaults: the node's parameters)."""
        args = [f"p={p!r}"] if p is not None else []
        args += [f"horizon={int(horizon)}"] if horizon is not None else []
        url = "safe_set" + ("?" + "&".join(args) if args else "")
        response = self._call(self._query, LoadMap.Request(map_url=url))
        if response.result != LoadMap.Response.RESULT_SUCCESS:
            reason = _RESULTS.get(response.result, f"result {response.result}")
            raise ReachClientError(f"query_map {url!r} failed: {reason}")
        info = response.map.info
        data = np.asarray(response.map.data, np.int8).reshape(info.height, info.width)
        return SafeSet(data == 0, grid_from_info(info), response.map.header.frame_id)

    # -- lifetime -------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the executor thread and release the context (once; later calls do nothing)."""
        self._closer()

    def __enter__(self) -> ReachClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
