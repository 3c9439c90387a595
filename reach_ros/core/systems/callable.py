"""A user-defined system from Python callables (not configurable from a parameters file).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .base import Capabilities, System

__all__ = ["CallableSystem"]


@dataclass
class CallableSystem(System):
    """A user-defined system: ``next_state_fn(x, u, w)`` and ``noise_fn(rng, n)``, vectorised.

    ``path_fn(x, u, w, substeps) -> (S + 1, n, state_dim)``, if given, is the motion between
    two steps for swept-path semantics (else chords in state space, :meth:`System.path`).
    """

    capabilities: ClassVar[Capabilities] = Capabilities(
        no_bounds="a user-defined (callable) system's dynamics are opaque",
        no_shield="a user-defined (callable) system's actions have no declared meaning as "
                  "velocity commands")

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
