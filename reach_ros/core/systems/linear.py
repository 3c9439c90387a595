"""Linear-Gaussian systems x' = A x + B u + w, and the double integrator among them.

A linear-Gaussian system is translation invariant only where A = I, so its kernel is the
per-pair Monte Carlo kernel in general; sound bounds are certified for 2-D ones
(:mod:`reach_ros.core.bounds.linear`), under swept semantics only for the double integrator,
whose motion within a step is known.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .base import Capabilities, System, SystemSpec

__all__ = ["DoubleIntegrator", "LinearGaussian", "double_integrator"]


@dataclass
class LinearGaussian(System):
    """x' = A x + B u + w, w ~ N(0, noise_cov), with a finite list of inputs ``actions``."""

    capabilities: ClassVar[Capabilities] = Capabilities(
        no_shield="a linear-Gaussian system's inputs are the B u of its own state, not a "
                  "cmd_vel's (speed, turn rate)")

    A: np.ndarray
    B: np.ndarray
    actions: np.ndarray
    noise_cov: np.ndarray
    state_dim: int = field(default=0, init=False)
    noise_dim: int = field(default=0, init=False)
    translation_invariant: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        self.A = np.atleast_2d(np.asarray(self.A, float))
        n = self.A.shape[0]
        if self.A.shape != (n, n):
            raise ValueError(f"A must be square, got shape {self.A.shape}")
        self.B = np.asarray(self.B, float).reshape(n, -1)
        self.actions = np.asarray(self.actions, float).reshape(-1, self.B.shape[1])
        self.noise_cov = np.atleast_2d(np.asarray(self.noise_cov, float))
        if self.noise_cov.shape != (n, n):
            raise ValueError(f"noise_cov must be {n}x{n}, got {self.noise_cov.shape}")
        self._chol = np.linalg.cholesky(self.noise_cov + 1e-300 * np.eye(n))
        self.state_dim = n
        self.noise_dim = n
        self.translation_invariant = bool(np.allclose(self.A, np.eye(n)))

    def sample_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.standard_normal((n, self.state_dim)) @ self._chol.T

    def next_state(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float).reshape(-1, self.state_dim)
        u = np.asarray(u, float).reshape(len(x), -1)
        return x @ self.A.T + u @ self.B.T + np.asarray(w, float).reshape(len(x), -1)

    def to_dict(self) -> dict:
        return {
            "type": "linear_gaussian",
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "actions": self.actions.tolist(),
            "noise_cov": self.noise_cov.tolist(),
        }


@dataclass
class DoubleIntegrator(LinearGaussian):
    """A 1-D double integrator (position, velocity): constant acceleration u + eta over ``dt``.

    The discrete noise is w = B eta (eta ~ N(0, noise_std^2), held over the step), so the
    motion within the step is known exactly: p(t) = p + v t + (u + eta) t^2 / 2,
    v(t) = v + (u + eta) t; :meth:`path` samples it at ``substeps`` equal times. Its A is not
    the identity, so it has no stencil kernel.
    """

    capabilities: ClassVar[Capabilities] = Capabilities(
        kernel_methods=("auto", "monte_carlo"),
        no_shield="the double integrator's inputs are accelerations, not a cmd_vel's "
                  "velocities")

    dt: float = 0.5

    def path(self, x: np.ndarray, u: np.ndarray, w: np.ndarray, substeps: int = 1) -> np.ndarray:
        x = np.asarray(x, float).reshape(-1, 2)
        acc = np.asarray(u, float).reshape(len(x)) + np.asarray(w, float).reshape(len(x), 2)[
            :, 1] / self.dt
        t = (np.arange(int(substeps) + 1) / int(substeps) * self.dt)[:, None]
        pos = x[None, :, 0] + x[None, :, 1] * t + 0.5 * acc[None] * t * t
        vel = x[None, :, 1] + acc[None] * t
        out = np.stack([pos, vel], axis=2)
        out[-1] = self.next_state(x, u, w)  # the end point exactly as the kernel lands it
        return out

    def to_dict(self) -> dict:
        return {**super().to_dict(), "type": "double_integrator", "dt": self.dt}


def double_integrator(dt: float = 0.5, accelerations=(-1.0, 0.0, 1.0),
                      noise_std: float = 0.1) -> DoubleIntegrator:
    """A 1-D double integrator (position, velocity) as a :class:`DoubleIntegrator`.

    Parameters
    ----------
    dt : float
        Time step, seconds.
    accelerations : sequence of float
        The finite set of accelerations.
    noise_std : float
        Standard deviation of the acceleration noise, held over the step.

    Returns
    -------
    DoubleIntegrator
        x' = A x + B u + w with the exact discretisation of the held noise.
    """
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt * dt], [dt]])
    cov = noise_std**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]) + 1e-12 * np.eye(2)
    return DoubleIntegrator(A, B, np.asarray(accelerations, float)[:, None], cov, dt=dt)


SPEC = SystemSpec(
    "double_integrator", DoubleIntegrator,
    build=lambda p: double_integrator(p["system.dt"], tuple(p["system.accelerations"]),
                                      p["system.noise_std"]),
    count_actions=lambda p: len(p["system.accelerations"]),
    nonempty=("system.accelerations",),
)
