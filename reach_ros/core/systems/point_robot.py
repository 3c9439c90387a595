"""A holonomic point robot: state (x, y), actions = velocity vectors held for one step.

The smallest planar model besides the paper's: it moves in any direction without turning, so
its transition is translation invariant (one stencil per action) and its motion within a step
is the straight segment from x to x' (exact for swept paths, one chord). It follows the recipe
of docs/design.md, "Adding a system".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .base import Capabilities, System, SystemSpec

__all__ = ["PointRobot"]


@dataclass
class PointRobot(System):
    """x' = x + dt (u + w): the velocity u, one of ``velocities``, held for ``dt`` seconds.

    The realised velocity is u + w with w ~ N(0, ``velocity_noise_std``^2 I), held over the
    step, so the robot moves along the straight segment from x to x'. ``velocities`` are
    (vx, vy) pairs in m/s in the map frame; they are the actions as published (input units).
    """

    capabilities: ClassVar[Capabilities] = Capabilities(
        no_bounds="sound bounds are certified for the heading robot and linear-Gaussian "
                  "models only",
        no_shield="the point robot has no heading: its (vx, vy) velocities in the map frame "
                  "are no cmd_vel's (speed, turn rate) in the robot's frame")

    velocities: tuple[tuple[float, float], ...] = ((0.5, 0.0), (0.0, 0.5), (-0.5, 0.0),
                                                   (0.0, -0.5), (0.0, 0.0))
    dt: float = 1.0
    velocity_noise_std: float = 0.1
    state_dim: int = field(default=2, init=False)
    noise_dim: int = field(default=2, init=False)
    translation_invariant: bool = field(default=True, init=False)
    straight_motion: bool = field(default=True, init=False)

    def __post_init__(self) -> None:
        vel = np.asarray(self.velocities, float)
        if vel.ndim != 2 or vel.shape[1] != 2 or len(vel) == 0 or not np.all(np.isfinite(vel)):
            raise ValueError("velocities must be a non-empty list of finite (vx, vy) pairs, got "
                             f"{np.asarray(self.velocities).tolist()}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be positive, got {self.dt}")
        if not (np.isfinite(self.velocity_noise_std) and self.velocity_noise_std >= 0):
            raise ValueError(f"velocity_noise_std must be >= 0, got {self.velocity_noise_std}")
        self.velocities = tuple((float(vx), float(vy)) for vx, vy in vel)
        self.actions = vel

    def sample_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.normal(0.0, self.velocity_noise_std, size=(n, 2))

    def next_state(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float).reshape(-1, 2)
        u = np.asarray(u, float).reshape(len(x), 2)
        return x + self.dt * (u + np.asarray(w, float).reshape(len(x), 2))

    def to_dict(self) -> dict:
        return {"type": "point_robot", "velocities": [list(v) for v in self.velocities],
                "dt": self.dt, "velocity_noise_std": self.velocity_noise_std}


def _velocity_pairs(flat: list[float]) -> tuple[tuple[float, float], ...]:
    """``system.velocities`` (flat ``[vx0, vy0, vx1, vy1, ...]``) as (vx, vy) pairs."""
    return tuple((flat[i], flat[i + 1]) for i in range(0, len(flat), 2))


SPEC = SystemSpec(
    "point_robot", PointRobot,
    build=lambda p: PointRobot(_velocity_pairs(p["system.velocities"]), p["system.dt"],
                               p["system.velocity_noise_std"]),
    count_actions=lambda p: len(p["system.velocities"]) // 2,
    nonempty=("system.velocities",),
)
