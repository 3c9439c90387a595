"""A closed-loop simulator of the noisy unicycle, two drivers, and shielded episodes.

The robot is the documented model (:class:`reach_ros.core.systems.Unicycle`): the commanded
(v, omega) plus Gaussian noise, standard normal draws made once per model step of ``dt`` and
held over it, scaled by the current command's standard deviations (``Unicycle.noise_std``: the
noise grows with the command, none at rest), moved along the exact arc. It integrates at its
own rate (``rate`` Hz); every sub-step's arc is checked against the true (continuous)
geometry, obstacles inflated by the footprint radius (the model's ``safe_region``), at points
at most ``spacing`` apart. Drivers: a random-walk teleop and a greedy go-to-goal driver that
ignores walls. :func:`run_episode` drives one episode with or without a
:class:`~reach_ros.shield.shield.Shield`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.regions import Region
from ..core.systems import Unicycle
from .shield import Command, Shield

__all__ = ["Episode", "GreedyDriver", "RandomWalkDriver", "UnicycleSim", "free_start",
           "run_episode"]


def free_start(grid, safe_region, target_region, rng) -> np.ndarray:
    """A random pose in the free space (footprint included), off the target."""
    for _ in range(100000):
        p = np.array([rng.uniform(grid.origin[0], grid.upper[0]),
                      rng.uniform(grid.origin[1], grid.upper[1]),
                      rng.uniform(-math.pi, math.pi)])
        if safe_region.contains(p[None])[0] and not target_region.contains(p[None])[0]:
            return p
    raise ValueError("no free start found")


class UnicycleSim:
    """The true robot: state (x, y, yaw), collisions checked continuously (module docstring)."""

    def __init__(self, system: Unicycle, safe_region: Region, target_region: Region,
                 rng: np.random.Generator, rate: float = 20.0, spacing: float = 0.02):
        self.system = system
        self.safe_region = safe_region
        self.target_region = target_region
        self.rng = rng
        self.rate = float(rate)
        self.spacing = float(spacing)
        self.state = np.zeros(3)
        self.time = 0.0
        self._noise = np.zeros(2)
        self._noise_until = -math.inf
        self.collided = False

    def reset(self, state: np.ndarray) -> None:
        """Put the robot at ``state`` (time 0, no collision)."""
        self.state = np.asarray(state, float).reshape(3).copy()
        self.time = 0.0
        self._noise_until = -math.inf
        self.collided = False

    def in_target(self) -> bool:
        return bool(self.target_region.contains(self.state[None])[0])

    def advance(self, v: float, omega: float, duration: float) -> None:
        """Drive (v, omega) for ``duration`` seconds in sub-steps of 1 / rate (noise redrawn
        every ``dt``), stopping at the first collision."""
        left = float(duration)
        while left > 1e-12 and not self.collided:
            if self.time >= self._noise_until - 1e-12:
                self._noise = self.system.sample_noise(self.rng, 1)[0]
                self._noise_until = self.time + self.system.dt
            t = min(left, 1.0 / self.rate, self._noise_until - self.time)
            self._move(v, omega, t)
            left -= t
            self.time += t

    def _move(self, v: float, omega: float, t: float) -> None:
        # the step's standard normal draws, scaled by the current command's deviations
        # (the noise grows with the command: :meth:`Unicycle.noise_std`)
        w = self._noise * self.system.noise_std(np.array([[v, omega]]))[0]
        speed, rate = v + w[0], omega + w[1]
        length = abs(speed) * t
        pieces = max(1, int(math.ceil(length / self.spacing)))
        ts = np.arange(1, pieces + 1) / pieces * t
        turn = rate * ts
        chord = speed * ts * np.sinc(turn / (2 * np.pi))
        heading = self.state[2] + 0.5 * turn
        pts = np.stack([self.state[0] + chord * np.cos(heading),
                        self.state[1] + chord * np.sin(heading),
                        np.arctan2(np.sin(self.state[2] + turn), np.cos(self.state[2] + turn))],
                       axis=1)
        ok = self.safe_region.contains(pts)
        if not ok.all():
            self.collided = True
            self.state = pts[int(np.argmin(ok))]
            return
        self.state = pts[-1]


class RandomWalkDriver:
    """A teleop that wanders: a random (v, omega) in the given ranges, kept for a few steps."""

    def __init__(self, rng: np.random.Generator, speed: tuple[float, float],
                 turn_rate: tuple[float, float], hold_steps: int = 4):
        self.rng, self.speed, self.turn_rate, self.hold = rng, speed, turn_rate, hold_steps
        self._left = 0
        self._cmd = (0.0, 0.0)

    def __call__(self, state: np.ndarray) -> tuple[float, float]:
        if self._left <= 0:
            self._cmd = (float(self.rng.uniform(*self.speed)),
                         float(self.rng.uniform(*self.turn_rate)))
            self._left = self.hold
        self._left -= 1
        return self._cmd


class GreedyDriver:
    """Heads straight for ``goal`` (x, y), ignoring walls: turn towards it, full speed when
    roughly facing it."""

    def __init__(self, goal: tuple[float, float], max_speed: float, max_turn_rate: float,
                 gain: float = 1.5):
        self.goal, self.max_speed, self.max_turn, self.gain = goal, max_speed, max_turn_rate, gain

    def __call__(self, state: np.ndarray) -> tuple[float, float]:
        bearing = math.atan2(self.goal[1] - state[1], self.goal[0] - state[0])
        err = math.atan2(math.sin(bearing - state[2]), math.cos(bearing - state[2]))
        omega = max(-self.max_turn, min(self.max_turn, self.gain * err))
        v = self.max_speed if abs(err) < math.pi / 4 else 0.0
        return v, omega


@dataclass
class Episode:
    """One episode's outcome."""

    collided: bool
    reached: bool
    steps: int
    commands: int
    modified: int
    stopped: int
    start_value: float | None  # V_H at the start (shielded episodes)
    budget0: float | None  # b_0 of the first shield episode
    admitted: bool | None
    restarts: int  # shield episodes that ended before this one did (jumps, gaps)


def run_episode(sim: UnicycleSim, driver, start: np.ndarray, steps: int,
                shield: Shield | None = None, commands_per_step: int = 1) -> Episode:
    """Drive one episode of at most ``steps`` model steps from ``start``; the driver is asked
    ``commands_per_step`` times per step and the (shielded) command held until the next."""
    sim.reset(start)
    dt = sim.system.dt
    commands = modified = stopped = 0
    v0 = b0 = admitted = None
    first_episodes = None
    reached = sim.in_target()
    taken = 0
    while taken < steps and not (reached or sim.collided):
        taken += 1
        for _ in range(commands_per_step):
            v, w = driver(sim.state)
            if shield is not None:
                shield.set_pose(*sim.state, sim.time)
                out = shield.filter(Command(v, w), sim.time)
                v, w = out.v, out.omega
                modified += out.kind == "modified"
                stopped += out.kind == "stopped"
                if v0 is None and shield.episode is not None:
                    v0, b0 = shield.episode.start_value, shield.episode.budget
                    admitted = shield.episode.admitted
                    first_episodes = shield.events.get("episodes", 0)
            commands += 1
            sim.advance(v, w, dt / commands_per_step)
            reached = sim.in_target() and not sim.collided
            if reached or sim.collided:
                break
    restarts = 0
    if shield is not None and first_episodes is not None:
        restarts = shield.events.get("episodes", 0) - first_episodes
    return Episode(sim.collided, reached, taken, commands, modified, stopped, v0, b0,
                   admitted, restarts)
