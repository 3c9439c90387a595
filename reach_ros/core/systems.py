"""Discrete-time stochastic systems x' = f(x, u, w) with a finite action set.

A system provides ``actions`` (m, du), ``sample_noise(rng, n)`` and a vectorised
``next_state(x, u, w)`` over rows. ``translation_invariant`` says that ``f(x, u, w) - x`` does
not depend on ``x``, which lets the kernel be one stencil shared by every cell
(docs/design.md, "Performance shape"). Models keep their own conventions (the heading robot
the paper's heading theta); :mod:`reach_ros.frames` converts at the interface.

``path(x, u, w, substeps)`` gives the states the continuous motion passes through between two
steps, for swept-path semantics (:mod:`reach_ros.core.motion`): the default joins x and x' by
``substeps`` equal chords in state space (an approximation, stated in docs/design.md);
systems that know their motion override it (the heading robot's straight segment is exact with
one chord, the double integrator's constant-acceleration motion is sampled exactly, the
unicycle's arc is sampled at exact points of the arc).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CallableSystem",
    "DoubleIntegrator",
    "HeadingRobot",
    "LinearGaussian",
    "System",
    "Unicycle",
    "double_integrator",
]


class System:
    """Interface of a sampled stochastic system."""

    state_dim: int
    noise_dim: int
    actions: np.ndarray
    translation_invariant: bool = False
    #: True where only the (x, y) part is translation invariant and the rest (yaw) is not:
    #: the heading stencil kernel (:mod:`reach_ros.core.kernels.heading`) applies
    planar_invariant: bool = False

    #: True where one chord from x to x' is the exact motion (``substeps`` is then ignored)
    straight_motion: bool = False

    def sample_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def path(self, x: np.ndarray, u: np.ndarray, w: np.ndarray, substeps: int = 1) -> np.ndarray:
        """States along the motion from x under (u, w): ``(S + 1, n, state_dim)``.

        Entry 0 is x and entry S is ``next_state(x, u, w)``; S = 1 for straight motions, else
        ``substeps``. The default interpolates linearly in state space.
        """
        x = np.asarray(x, float).reshape(-1, self.state_dim)
        nxt = self.next_state(x, u, w)
        s = 1 if self.straight_motion else int(substeps)
        t = (np.arange(s + 1) / s)[:, None, None]
        return x[None] + t * (nxt - x)[None]

    def next_state(
        self, x: np.ndarray, u: np.ndarray, w: np.ndarray
    ) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    def to_dict(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass
class HeadingRobot(System):
    """The paper's example (section 5): turn to heading u, then drive ``step_length`` metres.

    The realised heading is theta = u + w with w ~ N(0, ``heading_noise_std``) (the paper's
    N(0, pi/5) read as a standard deviation), and x' = x + L sin(theta), y' = y + L cos(theta).
    The ``num_actions`` commanded headings are 2 pi i / num_actions in the paper's convention.
    """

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


def _wrap_yaw(yaw: np.ndarray) -> np.ndarray:
    """Yaw wrapped to [-pi, pi)."""
    return np.mod(np.asarray(yaw, float) + np.pi, 2 * np.pi) - np.pi


@dataclass
class Unicycle(System):
    """A differential-drive robot: state (x, y, yaw) with REP 103 yaw, actions (speed, turn rate).

    Every action (v, omega) is a pair of the ``speeds`` x ``turn_rates`` lists, held for ``dt``
    seconds; the realised speed and turn rate are v + w_v and omega + w_omega with
    w_v ~ N(0, ``speed_noise_std``), w_omega ~ N(0, ``turn_rate_noise_std``), both held over
    the step. The motion is the exact unicycle arc: after time t the yaw has turned by
    theta = omega t and the robot has moved by the arc's chord, v t sinc(theta / 2) in the
    direction yaw + theta / 2 (the straight segment v t (cos yaw, sin yaw) when omega = 0,
    with no division by the turn rate). The state is translation invariant in (x, y) and
    rotates with yaw, which the heading stencil kernel uses (:mod:`reach_ros.core.kernels.heading`).
    """

    speeds: tuple[float, ...] = (0.0, 0.25, 0.5)
    turn_rates: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    dt: float = 0.5
    speed_noise_std: float = 0.05
    turn_rate_noise_std: float = 0.1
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
        for name in ("speed_noise_std", "turn_rate_noise_std"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        self.speeds = tuple(speeds.tolist())
        self.turn_rates = tuple(rates.tolist())
        v, w = np.meshgrid(speeds, rates, indexing="ij")
        self.actions = np.stack([v.ravel(), w.ravel()], axis=1)

    def sample_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return np.stack([rng.normal(0.0, self.speed_noise_std, n),
                         rng.normal(0.0, self.turn_rate_noise_std, n)], axis=1)

    def _at(self, x: np.ndarray, u: np.ndarray, w: np.ndarray, t: np.ndarray) -> np.ndarray:
        """States at times ``t`` (T,) along the arcs: ``(T, n, 3)``."""
        x = np.asarray(x, float).reshape(-1, 3)
        u = np.asarray(u, float).reshape(len(x), 2)
        w = np.asarray(w, float).reshape(len(x), 2)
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
            "speed_noise_std": self.speed_noise_std,
            "turn_rate_noise_std": self.turn_rate_noise_std,
        }


@dataclass
class LinearGaussian(System):
    """x' = A x + B u + w, w ~ N(0, noise_cov), with a finite list of inputs ``actions``."""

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
    v(t) = v + (u + eta) t; :meth:`path` samples it at ``substeps`` equal times.
    """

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


@dataclass
class CallableSystem(System):
    """A user-defined system: ``next_state_fn(x, u, w)`` and ``noise_fn(rng, n)``, vectorised.

    ``path_fn(x, u, w, substeps) -> (S + 1, n, state_dim)``, if given, is the motion between
    two steps for swept-path semantics (else chords in state space, :meth:`System.path`).
    """

    next_state_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    noise_fn: Callable[[np.random.Generator, int], np.ndarray]
    actions: np.ndarray
    state_dim: int = 2
    translation_invariant: bool = False
    name: str = "callable"
    path_fn: Callable[[np.ndarray, np.ndarray, np.ndarray, int], np.ndarray] | None = None
    noise_dim: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self.actions = np.asarray(self.actions, float)
        if self.actions.ndim == 1:
            self.actions = self.actions[:, None]

    def sample_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        w = np.asarray(self.noise_fn(rng, n), float)
        return w.reshape(n, -1)

    def next_state(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        out = np.asarray(self.next_state_fn(x, u, w), float)
        return out.reshape(len(np.asarray(x).reshape(-1, self.state_dim)), self.state_dim)

    def path(self, x: np.ndarray, u: np.ndarray, w: np.ndarray, substeps: int = 1) -> np.ndarray:
        if self.path_fn is None:
            return super().path(x, u, w, substeps)
        n = len(np.asarray(x).reshape(-1, self.state_dim))
        out = np.asarray(self.path_fn(x, u, w, int(substeps)), float)
        if out.ndim != 3 or out.shape[1:] != (n, self.state_dim) or len(out) < 2:
            raise ValueError(f"path_fn must return (S + 1, {n}, {self.state_dim}) states with "
                             f"S >= 1, got shape {out.shape}")
        return out

    def to_dict(self) -> dict:
        return {"type": "callable", "name": self.name, "actions": self.actions.tolist()}
