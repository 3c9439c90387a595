"""The compiled policy rule (reach_ros.core.compiled.policy_cells) against a plain numpy
statement of the same rule (docs/design.md, "Policy tie-breaking"), on tie-heavy inputs."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.core.solvers.policy import q_spread, select_policy


def _reference_rule(q, further, cont, maximise, tie_tol, sooner):
    """The rule written out cell by cell: candidates within tie_tol of the optimum, then the
    best by the sooner sum, then the best one step further, then the lowest index; -1 where
    all actions tie at every stage or outside the continue set."""
    sign = 1.0 if maximise else -1.0
    m = q.shape[0]
    flat_q, flat_f = q.reshape(m, -1), further.reshape(m, -1)
    flat_s = None if sooner is None else sooner.reshape(m, -1)
    out = np.full(flat_q.shape[1], -1, np.int16)
    for c in np.flatnonzero(np.asarray(cont).reshape(-1)):
        col = [flat_q[:, c], flat_f[:, c]] + ([] if flat_s is None else [flat_s[:, c]])
        if all(x.max() - x.min() <= tie_tol for x in col):
            continue
        score = sign * flat_q[:, c]
        cand = [a for a in range(m) if score[a] >= score.max() - tie_tol]
        if len(cand) > 1 and flat_s is not None:
            top = max(sign * flat_s[a, c] for a in cand)
            cand = [a for a in cand if sign * flat_s[a, c] >= top - tie_tol]
        if len(cand) > 1:
            top = max(sign * flat_f[a, c] for a in cand)
            cand = [a for a in cand if sign * flat_f[a, c] == top]
        out[c] = cand[0]
    return out.reshape(np.shape(cont))


@pytest.mark.parametrize("maximise", [True, False])
def test_compiled_policy_rule_picks_the_reference_rules_actions_on_ties(maximise):
    rng = np.random.default_rng(11)
    for trial in range(200):
        m = int(rng.integers(1, 6))
        shape = (int(rng.integers(1, 5)), int(rng.integers(1, 7)))
        q = rng.integers(0, 4, (m, *shape)) / 3.0
        if trial % 3 == 0:  # ties within the tolerance, not exact
            q = q + rng.normal(0.0, 1e-13, q.shape)
        further = rng.integers(0, 3, (m, *shape)) / 2.0
        sooner = rng.integers(0, 3, (m, *shape)) * 1.0 if trial % 2 else None
        cont = rng.random(shape) < 0.8
        got = select_policy(q, further, cont, maximise, 1e-12, sooner)
        want = _reference_rule(q, further, cont, maximise, 1e-12, sooner)
        assert np.array_equal(got, want), (trial, q, further, sooner, cont)


def test_q_spread_is_the_max_and_min_over_actions_of_any_layout():
    q = np.random.default_rng(2).normal(size=(5, 7, 9))
    for arr in (q, q[:, :, ::2], np.asfortranarray(q)):
        hi, lo = q_spread(arr)
        assert np.array_equal(hi, arr.max(axis=0)) and np.array_equal(lo, arr.min(axis=0))
