"""The hardening campaign's oracle: every answer the node serves, computed offline and compared.

The campaign (:mod:`reach_ros.experiments.campaign`, issue 22) asks the node questions
(:class:`Ask`) and turns each response into a plain, hashable *answer* (:func:`answer`); this
module computes the answer the node must give from tables solved in the bench's own process
(:class:`Reference`: :func:`reach_ros.model.build_model` and :func:`reach_ros.model.solve` on
the same configuration) and compares them exactly:

* ``get_plan``: every pose (x, y, orientation quaternion, stamp), following the reference
  table's policy (:class:`reach_ros.ros.plan.Planner`; docs/node.md, "get_plan"); an empty
  plan where the request must be refused;
* ``query_map`` / ``get_risk_map`` / ``get_safe_set``: the result code, the map's metadata and
  every cell (``risk_percent`` / ``safe_set_mask``, docs/design.md, section 3);
* the ``values`` topic: every cell of V at the published horizon, as float32.

A chunked table (``compute.engine: blocked``) stores V rounded down to float32
(docs/design.md, "Chunked tables") and only the horizons of ``table.keep_horizons``; its
reference applies the same rounding and refuses the other horizons as the node documents.
Under a storm (set_map, recompute, parameter changes) an answer is right when it equals the
answer of *some* state the node passed through (:func:`matches`); one that equals none is torn.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from nav_msgs.srv import LoadMap

from ..config import flatten, validate
from ..core.chunked import round_down_float32
from ..frames import interface_actions
from ..mapio import OccupancyMap
from ..model import build_model, solve
from ..ros.convert import yaw_quaternion
from ..ros.layers import risk_percent, safe_set_mask
from ..ros.plan import PlanError, Planner
from ..ros.queries import QueryError, parse_map_url
from ..ros.server import MAX_STAMP_SEC, QUERY_CODES, step_nanoseconds

__all__ = ["Ask", "Reference", "Settings", "answer", "expected", "matches"]

SUCCESS = LoadMap.Response.RESULT_SUCCESS
NOT_KEPT = LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST
#: a plan the node refuses: no poses
EMPTY_PLAN: tuple = ("plan", ())


@dataclass(frozen=True)
class Settings:
    """The run-time parameters an answer may depend on (those a storm changes)."""

    default_horizon: int
    threshold: float


@dataclass(frozen=True)
class Ask:
    """One question to the node.

    ``kind``: ``plan`` (``get_plan`` from (x, y); ``horizon`` None: no deadline, the node's
    ``default_horizon``; else a deadline ``horizon`` steps after ``start_ns``, less
    ``short_ns`` nanoseconds), ``query`` (``query_map`` with ``url``), ``risk_map`` /
    ``safe_set`` (``get_risk_map`` / ``get_safe_set``) or ``values`` (the latched topic).
    ``frame``: the start pose's frame_id; ``orientation``: its quaternion (x, y, z, w).
    """

    kind: str
    problem: str
    x: float = 0.0
    y: float = 0.0
    horizon: int | None = None
    start_ns: int = 0
    short_ns: int = 0
    url: str = ""
    frame: str = ""
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def goal_ns(self, step_ns: int) -> int:
        """The deadline's stamp (0: none)."""
        if self.horizon is None:
            return 0
        return self.start_ns + self.horizon * step_ns - self.short_ns


def _map_answer(result: int, data: np.ndarray | None, grid=None) -> tuple:
    if data is None:
        return ("map", int(result), 0, b"")
    width, height = (int(c) for c in grid.counts)
    meta = (width, height, float(grid.resolution[0]), float(grid.origin[0]),
            float(grid.origin[1]))
    return ("map", int(result), meta, np.ascontiguousarray(data, np.int8).tobytes())


def answer(ask: Ask, response) -> tuple:
    """The node's response to ``ask`` as a comparable tuple (a message for ``values``)."""
    if ask.kind == "plan":
        poses = tuple(
            (p.pose.position.x, p.pose.position.y, p.pose.orientation.x, p.pose.orientation.y,
             p.pose.orientation.z, p.pose.orientation.w, p.header.stamp.sec * 10**9
             + p.header.stamp.nanosec) for p in response.plan.poses)
        return ("plan", poses)
    if ask.kind == "values":
        data = np.asarray(response.data, np.float32)[response.layout.data_offset:]
        return ("values", data.tobytes())
    msg = response.map
    result = response.result if ask.kind == "query" else SUCCESS
    info = msg.info
    if info.width == 0 or len(msg.data) == 0:
        return ("map", int(result), 0, b"")
    meta = (int(info.width), int(info.height), float(info.resolution),
            float(info.origin.position.x), float(info.origin.position.y))
    return ("map", int(result), meta, np.asarray(msg.data, np.int8).tobytes())


class Reference:
    """Tables solved offline for a node's parameters (and ``occupancy``, a map given by
    ``set_map``); ``chunked``: as the blocked engine serves them (float32 rounded down, only
    ``kept`` horizons of V)."""

    def __init__(self, params: dict, occupancy: OccupancyMap | None = None,
                 chunked: bool = False, kept: Sequence[int] | None = None):
        self.config = validate(flatten(params))
        self.model = build_model(self.config, occupancy)
        self.tables = {p: solve(self.model, p) for p in self.config["problems"]}
        yaw = interface_actions(self.model.system)[1].value == "yaw_rad"
        self.planners = {p: Planner(t, self.model.system, yaw) for p, t in self.tables.items()}
        self.chunked = chunked
        self.kept = None if kept is None else sorted(set(kept) | {self.config["horizon"]})
        self.step_ns = step_nanoseconds(self.config["plan.step_period"])
        self.frame = self.config["frame_id"]
        self._values: dict[tuple[str, int], np.ndarray] = {}

    @property
    def horizon(self) -> int:
        return int(self.config["horizon"])

    def values(self, problem: str, horizon: int) -> np.ndarray:
        """V with ``horizon`` steps to go, as the node holds it."""
        key = (problem, horizon)
        if key not in self._values:
            v = self.tables[problem].values_at(horizon)
            self._values[key] = round_down_float32(v) if self.chunked else v
        return self._values[key]

    def free_starts(self, problem: str, n: int, rng: np.random.Generator) -> list[tuple]:
        """``n`` random points in cells of the safe set (anywhere inside the cell)."""
        grid = self.model.grid
        cells = np.flatnonzero(self.model.safe_mask.ravel())
        pick = rng.choice(cells, size=n)
        rows, cols = np.unravel_index(pick, grid.shape)
        res_x, res_y = (float(r) for r in grid.resolution)
        xs = grid.origin[0] + (cols + rng.uniform(0.05, 0.95, n)) * res_x
        ys = grid.origin[1] + (rows + rng.uniform(0.05, 0.95, n)) * res_y
        return [(float(x), float(y)) for x, y in zip(xs, ys)]

    def plan(self, ask: Ask, settings: Settings) -> tuple:
        """The poses the node must answer ``ask`` (a plan) with."""
        if ask.frame not in ("", self.frame):
            return EMPTY_PLAN
        if ask.horizon is None:
            h = settings.default_horizon
        else:
            h = (ask.goal_ns(self.step_ns) - ask.start_ns) // self.step_ns
            if not 0 <= h <= self.horizon:
                return EMPTY_PLAN
        if (ask.start_ns + h * self.step_ns) // 10**9 > MAX_STAMP_SEC:
            return EMPTY_PLAN
        if not (math.isfinite(ask.x) and math.isfinite(ask.y)):
            return EMPTY_PLAN
        try:
            points = self.planners[ask.problem].plan(ask.x, ask.y, h)
        except PlanError:
            return EMPTY_PLAN
        poses = []
        for i, (x, y, yaw) in enumerate(points):
            q = (0.0, 0.0, 0.0, 1.0) if yaw is None else _quaternion(yaw)
            poses.append((float(x), float(y), *q, ask.start_ns + i * self.step_ns))
        return ("plan", tuple(poses))

    def layer(self, problem: str, layer: str, horizon: int, p: float) -> tuple:
        """A successful map answer of ``layer`` at ``horizon`` (threshold ``p``)."""
        if self.kept is not None and horizon not in self.kept:
            return _map_answer(NOT_KEPT, None)
        v = self.values(problem, horizon)
        data = risk_percent(v) if layer == "risk" else safe_set_mask(v, p)
        return _map_answer(SUCCESS, data, self.model.grid)

    def query(self, ask: Ask, settings: Settings) -> tuple:
        """The answer to a ``query_map`` request: the layer, or the code of its refusal."""
        try:
            q = parse_map_url(ask.url, settings.default_horizon, settings.threshold,
                              self.horizon)
        except QueryError as exc:
            return _map_answer(QUERY_CODES[exc.kind], None)
        if q.bound != "nominal":  # the campaign's nodes have no bounds (bounds.mode none)
            return _map_answer(LoadMap.Response.RESULT_MAP_DOES_NOT_EXIST, None)
        return self.layer(ask.problem, q.layer, q.horizon, q.p)


def _quaternion(yaw: float) -> tuple[float, float, float, float]:
    q = yaw_quaternion(yaw)
    return (q.x, q.y, q.z, q.w)


def expected(ask: Ask, ref: Reference, settings: Settings) -> tuple:
    """The answer the node must give to ``ask`` while serving ``ref`` under ``settings``."""
    if ask.kind == "plan":
        return ref.plan(ask, settings)
    if ask.kind == "query":
        return ref.query(ask, settings)
    if ask.kind == "values":
        v = ref.values(ask.problem, settings.default_horizon).astype(np.float32)
        return ("values", np.ascontiguousarray(v).tobytes())
    layer = "risk" if ask.kind == "risk_map" else "safe_set"
    return ref.layer(ask.problem, layer, settings.default_horizon, settings.threshold)


def matches(got: tuple, ask: Ask, states: Iterable[tuple[Reference, Settings]]) -> bool:
    """Whether ``got`` is the answer of one of ``states`` (a reference and settings)."""
    return any(got == expected(ask, ref, settings) for ref, settings in states)
