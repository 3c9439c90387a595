"""The shield's decision for each velocity command (pure logic; the ROS node wraps it).

A command (v, omega) is judged at the robot's (x, y, yaw) cell by the rule of
:mod:`reach_ros.shield.rule` on the table's Q (:mod:`reach_ros.shield.query`). The model
holds an action for one step of ``dt`` seconds, so the shield works in steps: the first
command of a step picks the step's action (the admissible table action nearest to the
command), and every command until ``dt`` has passed is held to it (passed when its nearest
action is that one, replaced by it otherwise). Each command's outcome is one of

* ``passed``: its nearest table action is admissible: the command goes out unchanged (or as
  that table action, with ``output: action``);
* ``modified``: replaced by the admissible table action nearest to it (minimal intervention
  under the metric of :meth:`Shield.distance`), or by the best action when none is admissible;
* ``stopped``: zero velocity, because nothing is known: no tables, no pose, a stale, future,
  off-grid or otherwise unusable pose, a non-finite or out-of-range command; or because the
  pose's cell is outside the problem's safe set (Q = 0 for every action), where the rule
  would admit every command.

Never an exception for bad input: every outcome carries its reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core.grid import DIRECT_ANGLE, Grid
from ..core.problems import Problem
from ..core.tables import ValueTable
from .query import OneStep
from .rule import Budget, admissible, next_budget, start_budget

__all__ = ["Command", "Outcome", "Settings", "Shield", "ShieldTables"]

RULES = ("budget", "receding")
OUTPUTS = ("command", "action")
#: a step longer than this many dt was not the model's step: the episode restarts
GAP_STEPS = 2.0
#: a command this close to the end of a step (share of dt) already starts the next one
STEP_SLACK = 1e-3
#: how many (cell, h) results of Q a table keeps (:meth:`ShieldTables.q`)
Q_MEMO = 256


@dataclass
class Settings:
    """The shield's parameters (docs/node.md, "Shield", parameters table)."""

    rule: str = "budget"
    threshold: float = 0.9
    horizon: int = 40
    pose_timeout: float = 0.5
    speed_tolerance: float = 0.05
    turn_rate_tolerance: float = 0.1
    speed_scale: float = 0.0
    turn_rate_scale: float = 0.0
    output: str = "command"

    def check(self, max_horizon: int) -> None:
        """Raise ``ValueError`` naming the field unless every value is usable."""
        if self.rule not in RULES:
            raise ValueError(f"shield.rule: expected one of {', '.join(RULES)}, got {self.rule!r}")
        if self.output not in OUTPUTS:
            raise ValueError(f"shield.output: expected one of {', '.join(OUTPUTS)}, got "
                             f"{self.output!r}")
        if not (0.0 <= self.threshold <= 1.0):
            raise ValueError(f"shield.threshold: expected a number in [0, 1], got "
                             f"{self.threshold!r}")
        if not (1 <= int(self.horizon) <= max_horizon):
            raise ValueError(f"shield.horizon: expected an integer in [1, {max_horizon}] (the "
                             f"table's horizon), got {self.horizon!r}")
        for name in ("pose_timeout", "speed_tolerance", "turn_rate_tolerance", "speed_scale",
                     "turn_rate_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"shield.{name}: expected a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class Command:
    """A velocity command: forward speed v (m/s), turn rate omega (rad/s), and whether the
    Twist's other four components are finite (they are never passed on: a unicycle has none)."""

    v: float
    omega: float
    others_finite: bool = True


@dataclass
class Outcome:
    """What the shield does with one command, and why."""

    kind: str  # passed | modified | stopped
    v: float
    omega: float
    reason: str
    action: int = -1
    q: float | None = None  # Q of the command's nearest action
    q_out: float | None = None  # Q of the action sent
    value: float | None = None  # V at the configured horizon at the pose
    budget: float | None = None
    steps_left: int | None = None


@dataclass
class ShieldTables:
    """One (x, y, yaw) table and its kernel's one-step distribution, for one max-problem."""

    table: ValueTable
    step: OneStep
    actions: np.ndarray  # (m, 2): speed, turn rate
    ones: np.ndarray = field(init=False)
    cont: np.ndarray = field(init=False)
    final: np.ndarray = field(init=False)
    grid: Grid = field(init=False)

    def __post_init__(self) -> None:
        problem = Problem(self.table.problem)
        if not problem.maximise:
            raise ValueError(f"the shield needs a max-problem table (the best achievable "
                             f"probability), got {problem.name}")
        final, ones, cont = problem.sets(self.table.safe_mask, self.table.target_mask)
        self.final, self.ones, self.cont = (m.reshape(-1) for m in (final, ones, cont))
        self.actions = np.asarray(self.actions, float).reshape(-1, 2)
        if len(self.actions) != self.step.n_actions:
            raise ValueError("the table's actions and the kernel's differ in number")
        self.grid = self.table.grid  # built from the metadata on each access: once here
        acts = self.actions
        self.speed_range = (float(acts[:, 0].min()), float(acts[:, 0].max()))
        self.turn_rate_range = (float(acts[:, 1].min()), float(acts[:, 1].max()))
        self._axes = tuple(
            (float(self.grid.origin[k]), float(self.grid.resolution[k]),
             int(self.grid.counts[k]), bool(self.grid.periodic[k]),
             bool(self.grid.periodic[k]) and abs(self.grid.counts[k] * self.grid.resolution[k]
                                                 - 2 * math.pi) <= 1e-9)
            for k in range(3))
        self._q_memo: dict[tuple[int, int], np.ndarray] = {}

    def cell_index(self, x: float, y: float, yaw: float) -> int:
        """The flat cell of one pose, -1 off the grid: :meth:`reach_ros.core.grid.Grid.
        cell_index` on scalars (the same arithmetic, without numpy's per-call cost; pinned
        against it in the tests)."""
        flat, stride = 0, 1
        for coord, (origin, res, count, periodic, turn) in zip((x, y, yaw), self._axes):
            coord = float(coord)
            if turn and math.isfinite(coord) and abs(coord) > DIRECT_ANGLE:
                coord = math.atan2(math.sin(coord), math.cos(coord))
            scaled = (coord - origin) / res
            if periodic:
                scaled = scaled % count if math.isfinite(scaled) else math.nan
                if scaled >= count:
                    scaled = 0.0
            if not (math.isfinite(scaled) and 0.0 <= scaled < count):
                return -1
            flat += int(scaled) * stride
            stride *= count
        return flat

    def value(self, cell: int, horizon: int) -> float:
        """V_h at a flat cell."""
        return float(self.table.values[self.table.horizon - horizon].reshape(-1)[cell])

    def q(self, cell: int, horizon: int) -> np.ndarray:
        """Q_h at a flat cell for every action (zeros at h = 0: no step is left), read-only.

        A pure function of (cell, h) on this table, so the last :data:`Q_MEMO` results are
        kept: :meth:`Shield.set_pose` computes the next step's Q when the pose arrives, and
        the command that starts the step finds it (no stencil product on the command's path).
        """
        key = (int(cell), int(horizon))
        q = self._q_memo.get(key)
        if q is None:
            if horizon < 1:
                q = np.zeros(self.step.n_actions)
            else:
                q = self.step.q(self.table.values[self.table.horizon - horizon + 1], cell)
            q.setflags(write=False)
            if len(self._q_memo) >= Q_MEMO:
                self._q_memo.clear()
            self._q_memo[key] = q
        return q

    def next_horizons(self, settings: Settings, episode: Budget | None) -> tuple[int, ...]:
        """The horizons the next step can use (:meth:`Shield._new_step`): the look-ahead
        under the receding rule; under the budget rule the running episode's next h and the
        full horizon (a new episode)."""
        full = min(settings.horizon, self.table.horizon)
        if settings.rule != "budget" or episode is None:
            return (full,)
        nxt = episode.steps_left - 1 if episode.action >= 0 else episode.steps_left
        return (nxt, full) if 0 < nxt != full else (full,)


class Shield:
    """The decision for each command (module docstring); not thread-safe (one caller)."""

    def __init__(self, settings: Settings, dt: float):
        self.settings = settings
        self.dt = float(dt)
        self.tables: ShieldTables | None = None
        self.pose: tuple[float, float, float, float] | None = None  # x, y, yaw, stamp
        self.pose_problem: str | None = "no pose received yet"
        self._pose_cell_of: tuple[ShieldTables, int] | None = None  # the pose's cell, by table
        self.episode: Budget | None = None
        self._step_start = -math.inf
        self._step_cell = -1
        self._step_action = -1
        self._step_q = np.zeros(0)
        self._step_value = 0.0
        self.events: dict[str, int] = {}
        self.last: Outcome | None = None

    # -- inputs ---------------------------------------------------------------------------
    def set_tables(self, tables: ShieldTables) -> None:
        """New tables: every episode restarts on them."""
        self.settings.check(tables.table.horizon)
        self.tables = tables
        self._end_episode("new tables")

    def set_pose(self, x: float, y: float, yaw: float, stamp: float) -> None:
        """A usable pose (frame and orientation already checked by the caller); the next
        step's Q at its cell is computed here, off the command's path."""
        self.pose = (float(x), float(y), float(yaw), float(stamp))
        self.pose_problem = None
        self._pose_cell_of = None
        t = self.tables
        if t is None:
            return
        cell = t.cell_index(*self.pose[:3])
        self._pose_cell_of = (t, cell)
        if cell >= 0 and (t.cont[cell] or t.ones[cell]):
            for h in t.next_horizons(self.settings, self.episode):
                t.q(cell, h)

    def reject_pose(self, reason: str) -> None:
        """The latest pose message was unusable: stop until a good one arrives."""
        self.pose = None
        self.pose_problem = reason

    # -- metric ---------------------------------------------------------------------------
    def scales(self) -> tuple[float, float]:
        """Speed and turn-rate units of the metric: the parameters, or the action set's spans."""
        (v_lo, v_hi), (w_lo, w_hi) = self.tables.speed_range, self.tables.turn_rate_range
        sv = self.settings.speed_scale or (v_hi - v_lo) or 1.0
        sw = self.settings.turn_rate_scale or (w_hi - w_lo) or 1.0
        return sv, sw

    def distance(self, v: float, omega: float) -> np.ndarray:
        """d((v, w), a) = sqrt(((v - v_a) / s_v)^2 + ((w - w_a) / s_w)^2) to every action."""
        sv, sw = self.scales()
        acts = self.tables.actions
        return np.hypot((acts[:, 0] - v) / sv, (acts[:, 1] - omega) / sw)

    def nearest(self, v: float, omega: float, allowed: np.ndarray | None = None) -> int:
        """The action nearest to (v, omega), among ``allowed`` (lowest index among ties)."""
        d = self.distance(v, omega)
        if allowed is not None:
            d = np.where(allowed, d, np.inf)
        return int(np.argmin(d))

    # -- the decision ---------------------------------------------------------------------
    def filter(self, cmd: Command, now: float) -> Outcome:
        """The outcome for ``cmd`` received at ``now`` (seconds, the pose stamps' clock)."""
        out = self._decide(cmd, now)
        self.events[out.kind] = self.events.get(out.kind, 0) + 1
        self.last = out
        return out

    def halt(self, reason: str) -> Outcome:
        """Zero velocity for a command the shield does not judge (e.g. an inactive managed
        node): counted as stopped, the episode ends."""
        out = self._stop(reason)
        self.events["stopped"] = self.events.get("stopped", 0) + 1
        self.last = out
        return out

    def restart_episode(self, reason: str) -> None:
        """End the running episode (the budget rule starts a new one at the next command),
        e.g. because the threshold or the horizon changed."""
        self._end_episode(reason)

    def _stop(self, reason: str, value: float | None = None) -> Outcome:
        self._end_episode(reason)
        return Outcome("stopped", 0.0, 0.0, reason, value=value)

    def _check_command(self, cmd: Command) -> str | None:
        if not (math.isfinite(cmd.v) and math.isfinite(cmd.omega) and cmd.others_finite):
            return "command not finite"
        (v_lo, v_hi), (w_lo, w_hi) = self.tables.speed_range, self.tables.turn_rate_range
        s = self.settings
        if not (v_lo - s.speed_tolerance <= cmd.v <= v_hi + s.speed_tolerance):
            return (f"command speed {cmd.v:.6g} m/s outside the table's "
                    f"[{v_lo:g}, {v_hi:g}] (+- {s.speed_tolerance:g})")
        if not (w_lo - s.turn_rate_tolerance <= cmd.omega <= w_hi + s.turn_rate_tolerance):
            return (f"command turn rate {cmd.omega:.6g} rad/s outside the table's "
                    f"[{w_lo:g}, {w_hi:g}] (+- {s.turn_rate_tolerance:g})")
        return None

    def _pose_cell(self, now: float) -> tuple[int, str | None]:
        if self.pose is None:
            return -1, self.pose_problem or "no pose"
        x, y, yaw, stamp = self.pose
        timeout = self.settings.pose_timeout
        if now - stamp > timeout:
            return -1, f"pose is {now - stamp:.3g} s old (shield.pose_timeout {timeout:g} s)"
        if stamp - now > timeout:
            return -1, f"pose stamp is {stamp - now:.3g} s in the future"
        known = self._pose_cell_of
        if known is not None and known[0] is self.tables:
            cell = known[1]  # found when the pose arrived
        else:
            cell = self.tables.cell_index(x, y, yaw)
        if cell < 0:
            return -1, f"pose ({x:.6g}, {y:.6g}) is off the table's grid"
        return cell, None

    def _decide(self, cmd: Command, now: float) -> Outcome:
        if self.tables is None:
            return self._stop("tables not ready")
        if not math.isfinite(now):
            return self._stop("clock not finite")
        bad = self._check_command(cmd)
        if bad is not None:
            return self._stop(bad)
        cell, problem = self._pose_cell(now)
        if problem is not None:
            return self._stop(problem)
        elapsed = now - self._step_start
        if self._step_action >= 0 and 0.0 <= elapsed < self.dt * (1.0 - STEP_SLACK):
            return self._held(cmd)
        if self._step_action >= 0 and not (0.0 <= elapsed <= GAP_STEPS * self.dt):
            self._end_episode(f"{elapsed:.3g} s since the step started (more than "
                              f"{GAP_STEPS:g} dt): not the model's step")
        return self._new_step(cmd, cell, now)

    def _held(self, cmd: Command) -> Outcome:
        """A command within the current step: held to the step's action."""
        own = self.nearest(cmd.v, cmd.omega)
        a = self._step_action
        q = self._step_q
        ep = self.episode
        extra = dict(q=float(q[own]), q_out=float(q[a]), value=self._step_value,
                     budget=None if ep is None else ep.budget,
                     steps_left=None if ep is None else ep.steps_left)
        if own == a:
            return self._passed(cmd, a, "within the step's admitted action", **extra)
        v, w = self.tables.actions[a]
        return Outcome("modified", float(v), float(w), "held to the step's action", a, **extra)

    def _passed(self, cmd: Command, a: int, reason: str, **extra) -> Outcome:
        if self.settings.output == "action":
            v, w = self.tables.actions[a]
            return Outcome("passed", float(v), float(w), reason, a, **extra)
        return Outcome("passed", cmd.v, cmd.omega, reason, a, **extra)

    def _new_step(self, cmd: Command, cell: int, now: float) -> Outcome:
        t = self.tables
        s = self.settings
        value_h = t.value(cell, min(s.horizon, t.table.horizon))
        if s.rule == "budget":
            horizon, bar = self._advance_episode(cell)
        else:
            horizon, bar = min(s.horizon, t.table.horizon), s.threshold
        q = t.q(cell, horizon)
        full = min(s.horizon, t.table.horizon)
        if not q.max() > 0.0 and s.rule == "budget" and horizon < full:
            # nothing succeeds in the steps left (so b = 0 already): a new episode
            self._end_episode(f"no action succeeds within the {horizon} steps left")
            horizon, bar = self._advance_episode(cell)
            q = t.q(cell, horizon)
        if not (t.cont[cell] or t.ones[cell]):
            # outside the problem's safe set (under the swept rule: a cell not wholly free),
            # Q = 0 for every action and the rule would admit anything (b = 0): stop
            return self._stop("the pose's cell is outside the problem's safe set (Q = 0 for "
                              "every action): zero velocity", value=value_h)
        choice = admissible(q, bar)
        own = self.nearest(cmd.v, cmd.omega)
        if choice.admissible.any():
            a = self.nearest(cmd.v, cmd.omega, choice.admissible)
            why = "admissible" if a == own else "nearest admissible action"
        else:
            a = choice.best
            why = f"no action reaches {bar:.6g}: the best one"
        self._step_start, self._step_cell, self._step_action = now, cell, a
        self._step_q, self._step_value = q, value_h
        ep = self.episode
        if ep is not None:
            ep.cell, ep.action, ep.q_taken = cell, a, float(q[a])
        extra = dict(q=float(q[own]), q_out=float(q[a]), value=value_h,
                     budget=None if ep is None else ep.budget,
                     steps_left=None if ep is None else ep.steps_left)
        if a == own:
            return self._passed(cmd, a, why, **extra)
        v, w = t.actions[a]
        return Outcome("modified", float(v), float(w), why, a, **extra)

    def _advance_episode(self, cell: int) -> tuple[int, float]:
        """The budget rule's bookkeeping at a step boundary: carry b to the observed cell (or
        end the episode), start one where none runs; returns (steps to go h, budget b)."""
        t = self.tables
        ep = self.episode
        if ep is not None and ep.action >= 0:
            if not t.step.reachable(ep.cell, ep.action, cell):
                self._end_episode("the pose jumped to a cell the step cannot reach")
            else:
                ep.steps_left -= 1
                ep.budget = next_budget(ep.budget, ep.q_taken, t.value(cell, ep.steps_left))
                ep.action = -1
                if t.ones[cell] or not t.cont[cell] or ep.steps_left <= 0:
                    done = ("reached the goal" if t.ones[cell] else "left the safe set"
                            if not t.cont[cell] else "horizon over")
                    self._end_episode(f"episode ended: {done}")
        if self.episode is None:
            h = min(self.settings.horizon, t.table.horizon)
            v0 = t.value(cell, h)
            self.episode = Budget(h, start_budget(self.settings.threshold, v0), v0,
                                  v0 >= self.settings.threshold - 1e-12)
            self.events["episodes"] = self.events.get("episodes", 0) + 1
        return self.episode.steps_left, self.episode.budget

    def _end_episode(self, reason: str) -> None:
        if self.episode is not None:
            key = "episode_ends"
            self.events[key] = self.events.get(key, 0) + 1
        self.episode = None
        self._step_action = -1
        self._step_start = -math.inf
        self.end_reason = reason
