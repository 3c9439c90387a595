"""An independent continuous simulator of the differential-drive robot, and the served table
measured against it (``reach-ros bench --suite physics``, the unicycle rows).

Nothing here goes through the kernel code path: the geometry is read from the parameters
(boxes and polygons, the room's edge, each grown or shrunk by ``robot.radius`` exactly, never
the grid), the motion is the closed-form unicycle arc
(x + v/w (sin(yaw + w t) - sin yaw), y - v/w (cos(yaw + w t) - cos yaw)), the noise is drawn
from the configured standard deviations, and the footprint is checked along the whole arc at
points at most :data:`CHECK_SPACING` apart (a disc of radius r touching an inflated convex
wall between two checks penetrates it by at most spacing^2 / (8 r), 50 um at r = 0.25 m).
Only the served table is shared with the package: its time-indexed policy is looked up at
each step's true state, as the node would answer a robot at that pose.

:func:`physical_table` draws random (cell, h) pairs with 0.05 < V < 0.95, starts each pair's
rollouts uniformly in the free part of its (x, y, yaw) cell, and reports the table of
issue 19 (mean |emp - V|, the shares of cells over or under by a margin, the worst gap).
All rollouts of all pairs advance together: one array operation per step, no loop over
samples.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..config import ReachConfig
from ..core.tables import ValueTable
from .common import Row, paper_params_file

__all__ = [
    "CHECK_SPACING",
    "Geometry",
    "arc_points",
    "command_noise_std",
    "gap_statistics",
    "physical_table",
    "bench_unicycle",
    "simulate_pairs",
]

#: the largest distance between two footprint checks along an arc, metres
CHECK_SPACING = 0.01
#: values sampled for the table lie strictly between these (issue 19's selection)
V_RANGE = (0.05, 0.95)


def _flat_boxes(values: list[float]) -> np.ndarray:
    return np.asarray(values, float).reshape(-1, 4)


def _polygons(texts: list[str]) -> list[np.ndarray]:
    """``'x1 y1; x2 y2; ...'`` strings as (k, 2) vertex arrays."""
    out = []
    for text in texts:
        pts = [[float(c) for c in part.replace(",", " ").split()]
               for part in text.split(";") if part.strip()]
        out.append(np.asarray(pts, float).reshape(-1, 2))
    return out


def _box_distance(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point (n, 2) to each closed box (k, 4): ``(n, k)``."""
    px, py = points[:, :1], points[:, 1:2]
    dx = np.maximum(np.maximum(boxes[None, :, 0] - px, px - boxes[None, :, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[None, :, 1] - py, py - boxes[None, :, 3]), 0.0)
    return np.hypot(dx, dy)


def _box_depth(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance from each point inside a box to that box's boundary (<= 0 outside): (n, k)."""
    px, py = points[:, :1], points[:, 1:2]
    return np.minimum.reduce([px - boxes[None, :, 0], boxes[None, :, 2] - px,
                              py - boxes[None, :, 1], boxes[None, :, 3] - py])


def _inside_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule."""
    x, y = points[:, 0:1], points[:, 1:2]
    a, b = poly, np.roll(poly, -1, axis=0)
    crosses = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1])
    return (np.count_nonzero(crosses & (x < xs), axis=1) % 2) == 1


def _edge_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance from each point to the polygon's boundary."""
    a, b = poly[None], np.roll(poly, -1, axis=0)[None]
    p = points[:, None, :]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1).min(axis=1)


@dataclass(frozen=True)
class Geometry:
    """The true room of a parameters file: where the centre of a disc robot may stand.

    A point is free when the disc of ``radius`` around it lies inside the room's box (the
    grid's extent) and inside one safe_set part (the whole room when none is given), and is
    farther than ``radius`` from every obstacle (touching counts as a collision). The target
    is its boxes and polygons intersected with the free set (a robot cannot stand in a wall),
    and the yaw window where its tolerance is below pi.
    """

    room: np.ndarray
    safe_boxes: np.ndarray
    safe_polygons: tuple[np.ndarray, ...]
    obstacle_boxes: np.ndarray
    obstacle_polygons: tuple[np.ndarray, ...]
    target_boxes: np.ndarray
    target_polygons: tuple[np.ndarray, ...]
    radius: float
    target_yaw: float = 0.0
    target_yaw_tolerance: float = np.pi

    @classmethod
    def from_config(cls, cfg: ReachConfig) -> Geometry:
        """The geometry of ``cfg``'s boxes and polygons (an environment map is refused)."""
        if cfg["map.yaml_file"] or cfg["map.topic"]:
            raise ValueError("the unicycle truth simulator reads boxes and polygons only; "
                             "this configuration takes its environment from a map")
        lo = np.asarray(cfg["grid.origin"], float)
        room = np.concatenate([lo, lo + np.asarray(cfg["grid.size"], float)])
        return cls(room, _flat_boxes(cfg["safe_set.boxes"]),
                   tuple(_polygons(cfg["safe_set.polygons"])),
                   _flat_boxes(cfg["obstacles.boxes"]),
                   tuple(_polygons(cfg["obstacles.polygons"])),
                   _flat_boxes(cfg["target.boxes"]), tuple(_polygons(cfg["target.polygons"])),
                   float(cfg["robot.radius"]), float(cfg["target.yaw"]),
                   float(cfg["target.yaw_tolerance"]))

    def free(self, points: np.ndarray) -> np.ndarray:
        """Whether the footprint at each (x, y) point (n, 2) is collision-free."""
        pts = np.asarray(points, float).reshape(-1, 2)
        r = self.radius
        ok = _box_depth(pts, self.room[None])[:, 0] > r if r > 0 else (
            _box_depth(pts, self.room[None])[:, 0] >= 0)
        if len(self.safe_boxes) or self.safe_polygons:
            in_part = np.zeros(len(pts), bool)
            if len(self.safe_boxes):
                depth = _box_depth(pts, self.safe_boxes).max(axis=1)
                in_part |= depth > r if r > 0 else depth >= 0
            for poly in self.safe_polygons:
                inside = _inside_polygon(pts, poly)
                in_part |= inside & (_edge_distance(pts, poly) > r) if r > 0 else inside
            ok &= in_part
        if len(self.obstacle_boxes):
            ok &= _box_distance(pts, self.obstacle_boxes).min(axis=1) > r
        for poly in self.obstacle_polygons:
            ok &= ~_inside_polygon(pts, poly) & (_edge_distance(pts, poly) > r)
        return ok

    def in_target(self, states: np.ndarray) -> np.ndarray:
        """Whether each (x, y, yaw) state is in the target (and free)."""
        states = np.asarray(states, float).reshape(-1, 3)
        pts = states[:, :2]
        hit = np.zeros(len(pts), bool)
        if len(self.target_boxes):
            hit |= (_box_depth(pts, self.target_boxes) >= 0).any(axis=1)
        for poly in self.target_polygons:
            hit |= _inside_polygon(pts, poly)
        if self.target_yaw_tolerance < np.pi:
            off = np.angle(np.exp(1j * (states[:, 2] - self.target_yaw)))
            hit &= np.abs(off) <= self.target_yaw_tolerance
        return hit & self.free(pts)


def command_noise_std(cfg: ReachConfig, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Standard deviations (speed m/s, turn rate rad/s) of each (v, omega) command (m, 2).

    Read from the parameters, not from the package's system: a floor plus, where the schema
    has them, terms proportional to |v| and |omega| (docs/design.md, "Heading tables").
    """
    p = cfg.params
    v, w = np.abs(actions[:, 0]), np.abs(actions[:, 1])
    speed = p["system.speed_noise_std"] + p.get("system.speed_noise_per_speed", 0.0) * v
    turn = (p["system.turn_rate_noise_std"]
            + p.get("system.turn_rate_noise_per_turn_rate", 0.0) * w
            + p.get("system.turn_rate_noise_per_speed", 0.0) * v)
    return speed, turn


def arc_points(states: np.ndarray, speed: np.ndarray, rate: np.ndarray, times: np.ndarray
               ) -> np.ndarray:
    """The exact unicycle arc from ``states`` (n, 3) at ``times`` (T,): ``(T, n, 3)``.

    x(t) = x + v/w (sin(yaw + w t) - sin yaw), y(t) = y - v/w (cos(yaw + w t) - cos yaw);
    where |w t| is below 1e-6 the second-order expansion of the same curve is used.
    """
    x, y, yaw = states[:, 0], states[:, 1], states[:, 2]
    t = np.asarray(times, float)[:, None]
    turn = rate[None] * t
    straight = np.abs(turn) < 1e-6
    safe_rate = np.where(rate == 0, 1.0, rate)[None]
    with np.errstate(invalid="ignore", divide="ignore"):
        ax = speed[None] / safe_rate * (np.sin(yaw + turn) - np.sin(yaw))
        ay = -speed[None] / safe_rate * (np.cos(yaw + turn) - np.cos(yaw))
    dist = speed[None] * t
    sx = dist * (np.cos(yaw) - 0.5 * turn * np.sin(yaw))
    sy = dist * (np.sin(yaw) + 0.5 * turn * np.cos(yaw))
    out = np.empty((len(t), len(states), 3))
    out[..., 0] = x + np.where(straight, sx, ax)
    out[..., 1] = y + np.where(straight, sy, ay)
    out[..., 2] = np.mod(yaw + turn + np.pi, 2 * np.pi) - np.pi
    return out


def step(geometry: Geometry, states: np.ndarray, speed: np.ndarray, rate: np.ndarray,
         dt: float, spacing: float = CHECK_SPACING) -> tuple[np.ndarray, np.ndarray]:
    """One held command per state: the landing states and whether the footprint stayed free
    along the whole arc (checked at points at most ``spacing`` apart, the end included)."""
    length = float(np.abs(speed).max(initial=0.0)) * dt
    n_sub = max(1, int(np.ceil(length / spacing)))
    path = arc_points(states, speed, rate, np.arange(1, n_sub + 1) / n_sub * dt)
    free = geometry.free(path[..., :2].reshape(-1, 2)).reshape(n_sub, len(states))
    return path[-1], free.all(axis=0)


def _stop_action(actions: np.ndarray) -> int:
    """The command closest to standing still: what a robot does when told no action."""
    return int(np.argmin(np.abs(actions).sum(axis=1)))


def simulate_pairs(table: ValueTable, cfg: ReachConfig, starts: np.ndarray,
                   horizons: np.ndarray, seed: int = 0, spacing: float = CHECK_SPACING
                   ) -> np.ndarray:
    """Reach-avoid success (bool per start) of the continuous robot from ``starts`` (n, 3),
    each with its own number of steps ``horizons`` (n,), under the table's policy.

    At each step a live robot that stands in the target succeeds; otherwise, with steps left,
    it applies the table's action for its true pose and remaining horizon, draws the command's
    noise and dies if the footprint meets a wall anywhere along the arc.
    """
    geometry = Geometry.from_config(cfg)
    actions = np.asarray(table.actions, float)
    if actions.ndim != 2 or actions.shape[1] != 2:
        raise ValueError("the unicycle truth simulator needs a table of (speed, turn rate) "
                         "actions")
    sigma_v, sigma_w = command_noise_std(cfg, actions)
    dt = float(cfg["system.dt"])
    stop = _stop_action(actions)
    rng = np.random.default_rng(seed)
    x = np.array(starts, float).reshape(-1, 3)
    left = np.asarray(horizons, np.int64).reshape(-1).copy()
    alive = geometry.free(x[:, :2])
    success = np.zeros(len(x), bool)
    n = table.horizon
    policy = table.policy.reshape(n, -1)
    for _ in range(int(left.max(initial=0)) + 1):
        hit = alive & geometry.in_target(x)
        success |= hit
        alive &= ~hit & (left > 0)
        live = np.flatnonzero(alive)
        if live.size == 0:
            break
        idx = table.grid.cell_index(x[live])
        a = policy[n - left[live], np.maximum(idx, 0)]
        a = np.where((idx < 0) | (a < 0), stop, a)
        speed = actions[a, 0] + sigma_v[a] * rng.standard_normal(live.size)
        rate = actions[a, 1] + sigma_w[a] * rng.standard_normal(live.size)
        x[live], free = step(geometry, x[live], speed, rate, dt, spacing)
        alive[live] &= free
        left[live] -= 1
    return success


def _free_starts(geometry: Geometry, grid, cells: np.ndarray, count: int,
                 rng: np.random.Generator, tries: int = 200) -> np.ndarray:
    """``count`` poses per cell uniform in the free part of each (x, y, yaw) cell:
    ``(len(cells), count, 3)``, NaN where no free pose was found."""
    lo = np.asarray(grid.origin, float)
    res = np.asarray(grid.resolution, float)
    k, j, i = np.unravel_index(cells, grid.shape)  # arrays are (yaw, y, x)
    corner = lo + np.stack([i, j, k], axis=1) * res
    out = np.full((len(cells), count, 3), np.nan)
    need = np.ones((len(cells), count), bool)
    for _ in range(tries):
        c, s = np.nonzero(need)
        if c.size == 0:
            break
        pose = corner[c] + rng.uniform(0.0, 1.0, (c.size, 3)) * res
        ok = geometry.free(pose[:, :2])
        out[c[ok], s[ok]] = pose[ok]
        need[c[ok], s[ok]] = False
    return out


def _sample_pairs(table: ValueTable, pairs: int, max_h: int, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Distinct random (cell, h), h uniform in 1..max_h, with V strictly inside
    :data:`V_RANGE`."""
    lo, hi = V_RANGE
    chosen: set[tuple[int, int]] = set()
    cells, hs = [], []
    for _ in range(50 * pairs):
        if len(cells) >= pairs:
            break
        h = int(rng.integers(1, max_h + 1))
        v = table.values_at(h).reshape(-1)
        eligible = np.flatnonzero((v > lo) & (v < hi))
        if eligible.size == 0:
            continue
        cell = int(rng.choice(eligible))
        if (cell, h) in chosen:
            continue
        chosen.add((cell, h))
        cells.append(cell)
        hs.append(h)
    return np.asarray(cells, np.int64), np.asarray(hs, np.int64)


def gap_statistics(emp: np.ndarray, v: np.ndarray, rollouts: int) -> dict:
    """Issue 19's table of empirical success against served V, per (cell, h) pair."""
    gap = emp - v
    se = np.sqrt(np.maximum(emp * (1 - emp), 0.25 / rollouts) / rollouts)
    return {"pairs": int(len(gap)), "rollouts": int(rollouts),
            "mean_abs_gap": float(np.abs(gap).mean()),
            "share_V_over_0.2": float(np.mean(v > emp + 0.2)),
            "share_V_over_0.1": float(np.mean(v > emp + 0.1)),
            "share_emp_over_0.2": float(np.mean(emp > v + 0.2)),
            "worst_gap": float(gap.min()),
            "mean_gap": float(gap.mean()),
            "share_V_over_4se": float(np.mean(-gap > 4 * se))}


def physical_table(table: ValueTable, cfg: ReachConfig, pairs: int = 150, rollouts: int = 300,
                   max_h: int = 40, seed: int = 0) -> dict:
    """The served ``table`` of ``cfg`` against the continuous robot (module docstring)."""
    if table.problem != "reach_avoid_max":
        raise ValueError(f"the physical table measures reach_avoid_max, got {table.problem!r}")
    rng = np.random.default_rng(seed)
    geometry = Geometry.from_config(cfg)
    max_h = min(int(max_h), table.horizon)
    cells, hs = _sample_pairs(table, 2 * pairs, max_h, rng)
    starts = _free_starts(geometry, table.grid, cells, rollouts, rng)
    # a cell without a free pose (wholly within r of a wall) cannot hold the robot: skipped
    usable = np.flatnonzero(~np.isnan(starts).any(axis=(1, 2)))[:pairs]
    cells, hs, starts = cells[usable], hs[usable], starts[usable]
    if not len(cells):
        raise ValueError(f"no (cell, h) pair with {V_RANGE[0]} < V < {V_RANGE[1]} and a free "
                         f"start in the table (h <= {max_h}): nothing to measure")
    success = simulate_pairs(table, cfg, starts.reshape(-1, 3), np.repeat(hs, rollouts),
                             seed=seed + 1)
    emp = success.reshape(len(cells), rollouts).mean(axis=1)
    v = np.array([table.values_at(int(h)).reshape(-1)[c] for c, h in zip(cells, hs)])
    return gap_statistics(emp, v, rollouts)


def unicycle_config(resolution: float = 1.0, yaw_bins: int = 16, horizon: int = 40,
                    file: str = "unicycle_room.yaml", **changes) -> ReachConfig:
    """``config/unicycle_room.yaml`` on a chosen grid, solving reach_avoid_max to ``horizon``."""
    from ..config import load_params_file

    cfg = load_params_file(paper_params_file(file))
    return cfg.replace(**{"grid.resolution": float(resolution), "grid.yaw_bins": int(yaw_bins),
                          "horizon": int(horizon), "default_horizon": int(horizon),
                          "problems": ["reach_avoid_max"], **changes})


def bench_unicycle(resolution: float = 1.0, yaw_bins: int = 16, pairs: int = 150,
                   rollouts: int = 300, max_h: int = 40, seed: int = 0, label: str = "",
                   **changes) -> list[Row]:
    """One row: the unicycle room on a (resolution, yaw_bins) grid, with the parameter
    ``changes`` (e.g. ``{"system.dt": 0.5}``), against the truth."""
    from ..model import build_model, solve

    cfg = unicycle_config(resolution, yaw_bins, max_h, **changes)
    t0 = time.perf_counter()
    table = solve(build_model(cfg), "reach_avoid_max", horizon=max_h)
    solve_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    stats = physical_table(table, cfg, pairs, rollouts, max_h, seed)
    stats["solve_s"] = solve_s
    stats["dt"] = float(cfg["system.dt"])
    name = (f"physics unicycle {resolution:g} m x {yaw_bins} yaw, dt {cfg['system.dt']:g} s, "
            f"h<={max_h}{' ' + label if label else ''}")
    return [Row(name, time.perf_counter() - t1, 0.0, stats)]
