"""Which actions the shield admits: the risk-budget rule and the receding-horizon rule.

**Budget rule** (episodes with an end: reach-avoid to a goal, or invariance for a mission of
H steps). At the episode's start x_0 with H steps to go, the budget is
b_0 = min(p, V_H(x_0)) (p the threshold; the episode is *admitted* when V_H(x_0) >= p). With h
steps to go, state x and budget b <= V_h(x), an action u is admissible when
Q_h(x, u) >= b; since max_u Q_h(x, u) = V_h(x) >= b one always is. After the step, at x',

    b' = b V_{h-1}(x') / Q_h(x, u)        (b' = 0 when b = 0),

so b' <= V_{h-1}(x') (as b <= Q_h) and E[b' | x, u] = b Q_h(x, u) / Q_h(x, u) = b (as
Q_h(x, u) = E[V_{h-1}(x') | x, u], the model's one-step expectation). Q_h(x, u) = 0 only when
b = 0, and then b' = 0. The budgets b_0, b_1, ... stopped at tau (the first entry into the
problem's ``ones`` set, the goal; the first exit from its continue set; or h = 0) are a
bounded martingale over at most H steps, so E[b_tau] = b_0; and b_tau <= V_{h_tau}(x_tau),
which is 1 on the goal, 0 off the continue set and 1_final at h = 0: b_tau <= 1{success}.
Hence P(success) >= E[b_tau] = b_0, in the model (the grid Markov chain the table solves,
with the table's actions). A step that the model cannot have made (a pose that jumped to a
cell the action cannot reach, a step whose timing was not the model's) ends the episode: a
new one starts from the observed state, and the promise restarts from there.

**Receding rule** (indefinite operation). Each step, with a fixed h: admit u when
Q_h(x, u) >= p; when none is, the best action (argmax Q_h). The statement is per step: the
admitted action, followed by the table's policy, stays safe for the next h steps with
probability >= p in the model. Nothing is said about the whole run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Budget", "Choice", "admissible", "next_budget", "start_budget"]

#: Q values within this of the budget count as reaching it (the DP's own tie tolerance)
TIE = 1e-12


@dataclass(frozen=True)
class Choice:
    """What a rule allows at one state: the admissible actions and the fallback."""

    admissible: np.ndarray  # bool (m,)
    best: int  # argmax of Q (lowest index among ties)
    bar: float  # the Q an action needs (the budget b, or the threshold p)


def admissible(q: np.ndarray, bar: float) -> Choice:
    """The actions whose Q reaches ``bar`` (within :data:`TIE`), and the best action."""
    q = np.asarray(q, float)
    return Choice(q >= bar - TIE, int(np.argmax(q)), float(bar))


def start_budget(threshold: float, value: float) -> float:
    """b_0 = min(p, V_H(x_0)): the promise an episode from x_0 can carry."""
    return float(min(max(threshold, 0.0), max(value, 0.0)))


def next_budget(budget: float, q_taken: float, value_next: float) -> float:
    """b' = b V_{h-1}(x') / Q_h(x, u) (module docstring), never above V_{h-1}(x').

    ``q_taken`` below ``budget`` (only by round-off, or when the rule fell back to the best
    action) caps the ratio at 1, so b' <= V_{h-1}(x') still holds; b = 0 or Q = 0 gives 0.
    """
    if budget <= 0.0 or q_taken <= 0.0:
        return 0.0
    return float(min(budget / q_taken, 1.0) * max(value_next, 0.0))


@dataclass
class Budget:
    """An episode's state under the budget rule: steps to go, budget and the pending step."""

    steps_left: int
    budget: float
    start_value: float
    admitted: bool
    cell: int = -1  # the cell the pending step started from
    action: int = -1  # the action committed for it
    q_taken: float = 0.0  # its Q_h(x, u)
