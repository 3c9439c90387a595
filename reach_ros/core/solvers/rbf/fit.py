"""Fitting the RBF approximation stage by stage from k = N-1 down to 0 (docs/rbf.md)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from ...problems import Problem, as_problem, check_horizon
from ...regions import Box, Region
from ...systems import System
from ..instance import Progress
from ..settings import resolve_settings
from .approximation import RBFApproximation, problem_regions
from .basis import GaussianRBF, as_counts
from .lp import build_models, solve_stage
from .sampling import sample_inputs, sample_states
from .settings import RBFSettings

__all__ = ["MotionFn", "fit_rbf"]

#: ``motion(x, u, w)``: 1 where the motion of a sampled transition stays clear, 0 where it fails
MotionFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def fit_rbf(
    problem: str | Problem,
    system: System,
    safe_region: Region,
    target_region: Region,
    lower: Sequence[float],
    upper: Sequence[float],
    horizon: int,
    settings: RBFSettings | None = None,
    *,
    progress: Progress | None = None,
    motion: MotionFn | None = None,
    **overrides,
) -> RBFApproximation:
    """Fit the RBF approximation stage by stage (docs/rbf.md).

    Parameters
    ----------
    problem : str or Problem
        One of :data:`reach_ros.core.problems.PROBLEMS`.
    system : System
        The sampled dynamics.
    safe_region, target_region : Region
        A and T as continuous regions.
    lower, upper : sequence of float
        The state box that carries the centres.
    horizon : int
        N >= 0.
    settings : RBFSettings or None
        Basis and sampling (default :class:`RBFSettings`).
    progress : callable or None
        ``progress(done, total)`` after each stage.
    motion : callable or None
        Swept-path semantics: ``motion(x, u, w)`` is 1 where a sampled transition's motion
        stays clear and 0 where it fails; the sampled right-hand sides then count only the
        clear motions (None: landing semantics).
    **overrides
        Fields of :class:`RBFSettings` to replace, e.g. ``form="value"``.

    Returns
    -------
    RBFApproximation
        Per-stage coefficients, evaluable anywhere, with the HiGHS statistics in ``info``.
    """
    cfg = resolve_settings(RBFSettings, settings, overrides)
    prob = as_problem(problem)
    horizon = check_horizon(horizon)
    states, noise_samples = cfg.states, cfg.noise_samples
    lo = np.asarray(lower, float)
    hi = np.asarray(upper, float)
    if lo.shape != (system.state_dim,) or hi.shape != lo.shape:
        raise ValueError(f"the RBF box must have {system.state_dim} bounds per side, got "
                         f"{lo.tolist()} .. {hi.tolist()}")
    basis = GaussianRBF(tuple(lo), tuple(hi), as_counts(cfg.centres, len(lo)), cfg.epsilon)
    box = Box(tuple(lo), tuple(hi))
    cont = problem_regions(prob, safe_region, target_region, box)[2]
    m = system.n_actions
    actions = np.asarray(system.actions, float).reshape(m, -1)
    n_in = min(cfg.inputs, m)
    rng = np.random.default_rng(cfg.seed)

    approx = RBFApproximation(prob, cfg.form, basis, system, safe_region, target_region, box,
                              [], noise_samples, cfg.seed, motion=motion)
    t0 = time.perf_counter()
    stage_stats: list[dict] = []
    if horizon > 0:
        xs = sample_states(cont, lo, hi, states, rng)
        chosen = sample_inputs(rng, states, m, cfg.inputs)
        models = build_models(prob, cfg.form, basis.features(xs), chosen, m, cfg.time_limit)
        succ_u = np.repeat(actions[chosen.reshape(-1)], noise_samples, axis=0)
        succ_x = np.repeat(xs, n_in * noise_samples, axis=0)
        for k in range(horizon - 1, -1, -1):
            if cfg.common_noise:
                w = np.tile(system.sample_noise(rng, n_in * noise_samples), (states, 1))
            else:
                w = system.sample_noise(rng, len(succ_x))
            nxt = system.next_state(succ_x, succ_u, w)
            # V_{k+1} at the successors: stage k+1 is approx.coeffs[0] while fitting
            r = approx.value(nxt, 0 if approx.coeffs else horizon)
            r = r * approx.clear(succ_x, succ_u, w)
            r = r.reshape(states, n_in, noise_samples).mean(axis=2)
            coeffs, stats = solve_stage(models, prob, cfg.form, r, chosen, m, basis.n_features,
                                        k)
            approx.coeffs.insert(0, coeffs)
            stage_stats.append(stats)
            if progress is not None:
                progress(horizon - k, horizon)
    approx.info = {
        "stages": stage_stats,
        "seconds": time.perf_counter() - t0,
        "inputs_per_state": n_in,
        "lps_per_stage": (m if cfg.form == "q" else 1) if horizon else 0,
    }
    return approx
