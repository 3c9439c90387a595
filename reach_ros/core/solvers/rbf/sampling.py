"""Scenario sampling of the RBF LP: states in the continue set, distinct inputs per state.

docs/rbf.md, "Sampling": the states are drawn once and reused at every stage, and per state
``min(inputs, m)`` distinct actions are drawn uniformly without replacement.
"""

from __future__ import annotations

import numpy as np

from ...regions import Region

__all__ = ["sample_inputs", "sample_states"]

MAX_REJECTION_ROUNDS = 200


def sample_states(region: Region, lower: np.ndarray, upper: np.ndarray, n: int,
                  rng: np.random.Generator) -> np.ndarray:
    """``n`` states uniform in ``region`` (within the box) by rejection sampling.

    Parameters
    ----------
    region : Region
        Where the states must lie (the problem's continue set).
    lower, upper : numpy.ndarray
        The state box.
    n : int
        Number of states.
    rng : numpy.random.Generator
        The random source.

    Returns
    -------
    numpy.ndarray
        ``(n, ndim)`` states; ``ValueError`` if the region is (nearly) empty.
    """
    got: list[np.ndarray] = []
    count = 0
    batch = max(4 * n, 1024)
    for _ in range(MAX_REJECTION_ROUNDS):
        pts = lower + rng.random((batch, len(lower))) * (upper - lower)
        pts = pts[region.contains(pts)]
        got.append(pts)
        count += len(pts)
        if count >= n:
            return np.concatenate(got)[:n]
    raise ValueError(
        f"could not sample {n} states in the continue set of the problem ({count} found in "
        f"{MAX_REJECTION_ROUNDS * batch} uniform draws over the box): is it empty or a "
        "set of measure zero?"
    )


def sample_inputs(rng: np.random.Generator, states: int, n_actions: int, inputs: int
                  ) -> np.ndarray:
    """Action indices ``(states, min(inputs, n_actions))``: distinct per state, uniform.

    Parameters
    ----------
    rng : numpy.random.Generator
        The random source.
    states : int
        Number of sampled states.
    n_actions : int
        Size of the system's action list.
    inputs : int
        Inputs per state (at most ``n_actions`` are distinct).

    Returns
    -------
    numpy.ndarray
        Action indices; with ``inputs >= n_actions`` every state gets every action (in index
        order).
    """
    n_in = min(int(inputs), int(n_actions))
    if n_in == n_actions:
        return np.tile(np.arange(n_actions), (states, 1))
    return np.argsort(rng.random((states, n_actions)), axis=1)[:, :n_in]
