"""The paper's heading robot: turn to a commanded heading, then drive a fixed step.

Its motion within a step is the straight segment (exact for swept paths); its kernel may also
be integrated exactly over the heading noise (``quadrature``); sound bounds are certified for
it (:mod:`reach_ros.core.bounds.heading`); its actions are headings, published as yaw.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ..tables import ActionUnits
from .base import Capabilities, System, SystemSpec

__all__ = ["HeadingRobot"]


@dataclass
class HeadingRobot(System):
    """The paper's example (section 5): turn to heading u, then drive ``step_length`` metres.

    The realised heading is theta = u + w with w ~ N(0, ``heading_noise_std``) (the paper's
    N(0, pi/5) read as a standard deviation), and x' = x + L sin(theta), y' = y + L cos(theta).
    The ``num_actions`` commanded headings are 2 pi i / num_actions in the paper's convention.
    """

    capabilities: ClassVar[Capabilities] = Capabilities(
        kernel_methods=("auto", "stencil", "monte_carlo", "quadrature"),
        action_units=ActionUnits.YAW_RAD,
        no_shield="the heading robot's actions are headings to turn to and then a "
                  "step_length jump, not velocities: a cmd_vel has no meaning for it")

    step_length: float = 3.0
    heading_noise_std: float = np.pi / 5
    num_actions: int = 18
    state_dim: int = field(default=2, init=False)
    noise_dim: int = field(default=1, init=False)
    translation_invariant: bool = field(default=True, init=False)
    straight_motion: bool = field(default=True, init=False)

    def __post_init__(self) -> None:
        if not self.step_length > 0:
            raise ValueError(f"step_length must be positive, got {self.step_length}")
        if not self.heading_noise_std >= 0:
            raise ValueError(f"heading_noise_std must be >= 0, got {self.heading_noise_std}")
        if int(self.num_actions) < 1:
            raise ValueError(f"num_actions must be at least 1, got {self.num_actions}")
        self.num_actions = int(self.num_actions)
        self.actions = (2 * np.pi * np.arange(self.num_actions) / self.num_actions)[:, None]

    def sample_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.normal(0.0, self.heading_noise_std, size=(n, 1))

    def next_state(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        theta = np.asarray(u, float).reshape(-1) + np.asarray(w, float).reshape(-1)
        out = np.array(x, float, copy=True).reshape(-1, 2)
        out[:, 0] += self.step_length * np.sin(theta)
        out[:, 1] += self.step_length * np.cos(theta)
        return out

    def to_dict(self) -> dict:
        return {
            "type": "heading_robot",
            "step_length": self.step_length,
            "heading_noise_std": self.heading_noise_std,
            "num_actions": self.num_actions,
        }


SPEC = SystemSpec(
    "heading_robot", HeadingRobot,
    build=lambda p: HeadingRobot(p["system.step_length"], p["system.heading_noise_std"],
                                 p["system.num_actions"]),
    count_actions=lambda p: int(p["system.num_actions"]),
)
