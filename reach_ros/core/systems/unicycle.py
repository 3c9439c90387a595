"""A differential-drive robot on an (x, y, yaw) grid: actions (speed, turn rate).

Its state has a heading axis, so its kernel is the per-yaw-bin stencil
(:mod:`reach_ros.core.kernels.heading`), its regions are planar and its maps are projections
over yaw; its sound bounds are on an (x, y, yaw) sub-box lattice
(:mod:`reach_ros.core.bounds.unicycle`); the RBF approximation and the blocked DP are planar
only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .base import Capabilities, System, SystemSpec

__all__ = ["NOISE_FIELDS", "Unicycle"]

#: the noise model's parameters (:class:`Unicycle`), each ``system.<name>`` in the schema
NOISE_FIELDS = ("speed_noise_std", "turn_rate_noise_std", "speed_noise_per_speed",
                "turn_rate_noise_per_turn_rate", "turn_rate_noise_per_speed")


def _wrap_yaw(yaw: np.ndarray) -> np.ndarray:
    """Yaw wrapped to [-pi, pi)."""
    return np.mod(np.asarray(yaw, float) + np.pi, 2 * np.pi) - np.pi


@dataclass
class Unicycle(System):
    """A differential-drive robot: state (x, y, yaw) with REP 103 yaw, actions (speed, turn rate).

    Every action (v, omega) is a pair of the ``speeds`` x ``turn_rates`` lists, held for ``dt``
    seconds; the realised speed and turn rate are v + w_v and omega + w_omega, both held over
    the step, with independent normal noise whose standard deviation grows with the command
    (:meth:`noise_std`):

        std(w_v)     = speed_noise_std + speed_noise_per_speed |v|
        std(w_omega) = turn_rate_noise_std + turn_rate_noise_per_turn_rate |omega|
                       + turn_rate_noise_per_speed |v|

    Wheel slip and motor error scale with the wheels' speeds, so a robot commanded to stand
    still does not move (the floors ``*_noise_std`` default to 0), one driving straight drifts
    in heading as well as in speed, and one turning in place drifts in turn rate. The
    draws of :meth:`sample_noise` are standard normal; the dynamics scale them by the
    command's standard deviations. The motion is the exact unicycle arc: after time t the yaw
    has turned by theta = omega t and the robot has moved by the arc's chord,
    v t sinc(theta / 2) in the direction yaw + theta / 2 (the straight segment
    v t (cos yaw, sin yaw) when omega = 0, with no division by the turn rate). The state is
    translation invariant in (x, y) and rotates with yaw, which the heading stencil kernel uses
    (:mod:`reach_ros.core.kernels.heading`).
    """

    capabilities: ClassVar[Capabilities] = Capabilities(
        heading_axis=True,
        no_rbf="the RBF approximation is planar",
        no_blocked_dp="the blocked DP computes (x, y) tables only",
        no_shield=None)

    speeds: tuple[float, ...] = (0.0, 0.25, 0.5)
    turn_rates: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    dt: float = 0.5
    speed_noise_std: float = 0.0
    turn_rate_noise_std: float = 0.0
    speed_noise_per_speed: float = 0.1
    turn_rate_noise_per_turn_rate: float = 0.1
    turn_rate_noise_per_speed: float = 0.2
    state_dim: int = field(default=3, init=False)
    noise_dim: int = field(default=2, init=False)
    planar_invariant: bool = field(default=True, init=False)

    def __post_init__(self) -> None:
        speeds = np.asarray(self.speeds, float).reshape(-1)
        rates = np.asarray(self.turn_rates, float).reshape(-1)
        for name, arr in (("speeds", speeds), ("turn_rates", rates)):
            if arr.size == 0 or not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be a non-empty list of finite numbers, got "
                                 f"{arr.tolist()}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be positive, got {self.dt}")
        for name in NOISE_FIELDS:
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        self.speeds = tuple(speeds.tolist())
        self.turn_rates = tuple(rates.tolist())
        v, w = np.meshgrid(speeds, rates, indexing="ij")
        self.actions = np.stack([v.ravel(), w.ravel()], axis=1)

    def noise_std(self, u: np.ndarray) -> np.ndarray:
        """Standard deviations (speed, turn rate) of the noise of each command ``u`` (n, 2)."""
        u = np.abs(np.asarray(u, float).reshape(-1, 2))
        speed = self.speed_noise_std + self.speed_noise_per_speed * u[:, 0]
        turn = (self.turn_rate_noise_std + self.turn_rate_noise_per_turn_rate * u[:, 1]
                + self.turn_rate_noise_per_speed * u[:, 0])
        return np.stack([speed, turn], axis=1)

    def sample_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Standard normal draws (n, 2); the dynamics scale them by :meth:`noise_std`."""
        return rng.standard_normal((n, 2))

    def _at(self, x: np.ndarray, u: np.ndarray, w: np.ndarray, t: np.ndarray) -> np.ndarray:
        """States at times ``t`` (T,) along the arcs: ``(T, n, 3)``."""
        x = np.asarray(x, float).reshape(-1, 3)
        u = np.asarray(u, float).reshape(len(x), 2)
        w = np.asarray(w, float).reshape(len(x), 2)
        w = w * self.noise_std(u)
        speed = (u[:, 0] + w[:, 0])[None]
        rate = (u[:, 1] + w[:, 1])[None]
        t = np.asarray(t, float)[:, None]
        turn = rate * t
        # chord of the arc: length v t sin(turn / 2) / (turn / 2), direction yaw + turn / 2
        chord = speed * t * np.sinc(turn / (2 * np.pi))
        heading = x[None, :, 2] + 0.5 * turn
        out = np.empty((len(t), len(x), 3))
        out[..., 0] = x[None, :, 0] + chord * np.cos(heading)
        out[..., 1] = x[None, :, 1] + chord * np.sin(heading)
        out[..., 2] = _wrap_yaw(x[None, :, 2] + turn)
        return out

    def next_state(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        return self._at(x, u, w, np.array([self.dt]))[0]

    def path(self, x: np.ndarray, u: np.ndarray, w: np.ndarray, substeps: int = 1) -> np.ndarray:
        """``substeps + 1`` exact points of each arc, equally spaced in time (the last is
        :meth:`next_state`); swept checks join them by chords."""
        s = int(substeps)
        return self._at(x, u, w, np.arange(s + 1) / s * self.dt)

    def to_dict(self) -> dict:
        return {
            "type": "unicycle",
            "speeds": list(self.speeds),
            "turn_rates": list(self.turn_rates),
            "dt": self.dt,
            **{name: getattr(self, name) for name in NOISE_FIELDS},
        }


SPEC = SystemSpec(
    "unicycle", Unicycle,
    build=lambda p: Unicycle(tuple(p["system.speeds"]), tuple(p["system.turn_rates"]),
                             p["system.dt"],
                             **{name: p[f"system.{name}"] for name in NOISE_FIELDS}),
    count_actions=lambda p: len(p["system.speeds"]) * len(p["system.turn_rates"]),
    nonempty=("system.speeds", "system.turn_rates"),
)
