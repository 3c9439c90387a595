"""The system interface and the declaration of what a system supports.

A system provides ``actions`` (m, du), ``sample_noise(rng, n)`` and a vectorised
``next_state(x, u, w)`` over rows. ``translation_invariant`` says that ``f(x, u, w) - x`` does
not depend on ``x``, which lets the kernel be one stencil shared by every cell
(docs/design.md, "Performance shape"). ``path(x, u, w, substeps)`` gives the states the
continuous motion passes through between two steps, for swept-path semantics
(:mod:`reach_ros.core.motion`): the default joins x and x' by ``substeps`` equal chords in state
space (an approximation, stated in docs/design.md); systems that know their motion override it.

Every model class carries :class:`Capabilities`: which kernel methods apply, whether its grid
has a yaw axis, what its actions mean on the ROS interfaces, and, for what it does not support
(the RBF approximation, sound bounds, the blocked DP, the safety shield on cmd_vel), the
reason. Every refusal of a feature
for a system, in the parameters' validation, the engine choice and the solvers, reads it from
there. A configurable model also has a :class:`SystemSpec` (its ``system.type`` name, how it is
built from the parameters, its action count before it is built), registered in
:mod:`reach_ros.core.systems`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..tables import ActionUnits

__all__ = ["FEATURES", "Capabilities", "System", "SystemSpec"]

#: the features a system may lack; :meth:`Capabilities.refusal` names them
FEATURES = ("rbf", "bounds", "blocked_dp", "shield")


@dataclass(frozen=True)
class Capabilities:
    """What one system supports; a feature it lacks carries the reason (None: supported).

    Attributes
    ----------
    kernel_methods : tuple of str
        The ``kernel.method`` values that apply (``auto`` always does).
    heading_axis : bool
        The state is (x, y, yaw): the grid has a periodic yaw axis (``grid.yaw_bins``), the
        regions are planar and the served maps are projections over yaw.
    action_units : ActionUnits
        What an action means on the ROS interfaces (plans, markers, commands): a yaw to turn
        to, or the model's input vector as it is.
    no_rbf, no_bounds, no_blocked_dp : str or None
        Why the RBF approximation, sound bounds or the blocked DP are not available.
    no_shield : str or None
        Why ``reach_shield`` cannot judge this system's velocity commands: the shield reads a
        geometry_msgs/Twist as an action of the table (docs/node.md, "Shield"), which only a
        system whose actions are (speed, turn rate) commands of an (x, y, yaw) state has.
        Refused unless a system declares otherwise.
    """

    kernel_methods: tuple[str, ...] = ("auto", "stencil", "monte_carlo")
    heading_axis: bool = False
    action_units: ActionUnits = ActionUnits.INPUT
    no_rbf: str | None = None
    no_bounds: str | None = None
    no_blocked_dp: str | None = None
    no_shield: str | None = ("the shield reads cmd_vel as (speed, turn rate) actions of an "
                             "(x, y, yaw) model, and this system declares no such meaning")

    def refusal(self, feature: str) -> str | None:
        """Why ``feature`` (one of :data:`FEATURES`) is not available, or
        None where it is.

        Parameters
        ----------
        feature : str
            One of :data:`FEATURES`.

        Returns
        -------
        str or None
            The reason, or None.
        """
        if feature not in FEATURES:
            raise ValueError(f"unknown feature {feature!r}; expected one of {FEATURES}")
        return getattr(self, f"no_{feature}")


@dataclass(frozen=True)
class SystemSpec:
    """A configurable system: its ``system.type`` name, how the parameters build it.

    ``params`` below is any mapping from the flat parameter names (``system.dt``, ...) to their
    validated values, as :class:`reach_ros.config.ReachConfig` is.

    Attributes
    ----------
    name : str
        The ``system.type`` value.
    model : type
        The :class:`System` subclass (its ``capabilities`` are the spec's).
    build : callable
        ``build(params) -> System``.
    count_actions : callable
        ``count_actions(params) -> int``, the action count before anything is built (size
        limits run first).
    nonempty : tuple of str
        List parameters that must not be empty for this system.
    """

    name: str
    model: type
    build: Callable[[Mapping[str, Any]], System]
    count_actions: Callable[[Mapping[str, Any]], int]
    nonempty: tuple[str, ...] = ()

    @property
    def capabilities(self) -> Capabilities:
        """The model's :class:`Capabilities`."""
        return self.model.capabilities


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
    #: what the system supports (each model declares its own)
    capabilities: ClassVar[Capabilities]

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
