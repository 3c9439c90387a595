"""How the unicycle's certified bounds cut its speed and turn-rate noise (docs/bounds.md,
"The differential-drive robot"): the range of each standard-normal axis and the number of
equal intervals per action, shared by the operator (:mod:`.unicycle`) and the memory
estimate (:mod:`.settings`)."""

from __future__ import annotations

import numpy as np

from ..grid import Grid
from ..systems import Unicycle

__all__ = ["CORE", "INTERVALS_PER_CELL", "NOISE_RANGE", "interval_counts"]

#: each standard-normal noise axis is cut to [-8, 8]; beyond: 0 for V_low, 1 for V_up
NOISE_RANGE = 8.0
#: the equal intervals cover [-CORE, CORE]; [CORE, NOISE_RANGE] and its mirror are one each
CORE = 4.0
#: intervals per lattice cell that the central range of a noise axis moves the landing point
INTERVALS_PER_CELL = 2.0


def interval_counts(robot: Unicycle, lattice: Grid, max_intervals: int
                    ) -> list[tuple[int, int]]:
    """Per action the equal intervals (k_v, k_w) of the speed and turn-rate noise on
    ``lattice``: about :data:`INTERVALS_PER_CELL` per lattice cell that the central range
    moves the landing point, at most ``max_intervals`` (an axis with sigma = 0 is one
    point mass whatever k). An action has (k_v + 2) (k_w + 2) noise pairs at most.

    Parameters
    ----------
    robot : Unicycle
        The robot (its actions, noise and decision period).
    lattice : Grid
        The sub-box lattice.
    max_intervals : int
        The most per axis (``bounds.intervals``).

    Returns
    -------
    list of tuple of int
        (k_v, k_w) per action.
    """
    rx, ry, rpsi = lattice.resolution
    dt = robot.dt
    std = robot.noise_std(robot.actions)
    out = []
    for a, (v, _) in enumerate(robot.actions):
        sv, sw = std[a]
        k_v = _count(CORE * 2 * sv * dt / min(rx, ry), max_intervals)
        reach_l = (abs(v) + NOISE_RANGE * sv) * dt
        k_w = _count(CORE * 2 * sw * dt * max(1.0 / rpsi, reach_l / (2 * min(rx, ry))),
                     max_intervals)
        out.append((k_v, k_w))
    return out


def _count(spread: float, cap: int) -> int:
    """Intervals of a noise axis whose central range moves the landing point ``spread``
    lattice cells: :data:`INTERVALS_PER_CELL` per cell, at least 1, at most ``cap``."""
    return int(min(cap, max(1, np.ceil(INTERVALS_PER_CELL * spread))))
