"""Settings of the RBF LP approximation (built once from the parameters in ``reach_ros.model``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...kernels import PATH_SEMANTICS
from .approximation import FORMS

__all__ = ["RBFSettings"]


@dataclass(frozen=True)
class RBFSettings:
    """What :func:`.fit_rbf` and :func:`.solve_rbf` (:mod:`reach_ros.core.solvers.rbf`) fit.

    Parameters
    ----------
    centres : int or sequence of int
        Centres per axis (one number: every axis); the paper's 15 x 15.
    epsilon : float or sequence of float
        Shape parameter in 1/(state unit), one value or one per axis.
    states, inputs, noise_samples : int
        Sampling sizes per stage: states, inputs per state, noise draws per state-input pair.
    seed : int
        Seeds every draw.
    form : str
        ``"value"`` or ``"q"`` (docs/rbf.md, "Forms").
    common_noise : bool
        The same ``noise_samples`` draws for an input slot at every state (common random
        numbers) instead of independent draws per state-input pair: the sampled right-hand
        side is then a smooth function of the state, and the upper fit no longer rides on the
        envelope of independent noise (on the paper room it cuts the distance to the
        fine-grid DP by 10-25 %).
    time_limit : float
        Seconds per HiGHS run.
    path : str
        Path semantics, ``"landing"`` or ``"swept"`` (:func:`reach_ros.core.solvers.rbf.solve_rbf`).
    substeps : int
        States of ``system.path`` per step checked under swept semantics.
    tie_tol : float
        Tie tolerance of the policy rule on the evaluation grid.
    """

    centres: Sequence[int] | int = (15, 15)
    epsilon: float | Sequence[float] = 0.3
    states: int = 800
    inputs: int = 30
    noise_samples: int = 15
    seed: int = 0
    form: str = "q"
    common_noise: bool = False
    time_limit: float = 600.0
    path: str = "landing"
    substeps: int = 1
    tie_tol: float = 1e-12

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise ValueError(f"unknown RBF form {self.form!r}; expected one of {FORMS}")
        for name in ("states", "inputs", "noise_samples", "substeps"):
            val = getattr(self, name)
            if isinstance(val, bool) or int(val) != val or val < 1:
                raise ValueError(f"RBF {name} must be a positive integer, got {val!r}")
            object.__setattr__(self, name, int(val))
        eps = np.asarray(self.epsilon, float)
        if not np.all(np.isfinite(eps) & (eps > 0)):
            raise ValueError(f"RBF epsilon must be positive and finite, got {self.epsilon}")
        if self.path not in PATH_SEMANTICS:
            raise ValueError(f"path must be swept or landing, got {self.path!r}")
        if not self.time_limit >= 0:
            raise ValueError(f"time_limit must be non-negative, got {self.time_limit}")

    def to_metadata(self) -> dict:
        """The sampling and fitting choices as stored in ``metadata["rbf"]``."""
        return {
            "form": self.form,
            "states": self.states,
            "inputs": self.inputs,
            "noise_samples": self.noise_samples,
            "common_noise": bool(self.common_noise),
            "seed": int(self.seed),
            "path": self.path,
        }
