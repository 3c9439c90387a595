"""The compiled pieces of the sound bounds (issue 9) against direct references: the blocked
mass against a check of every interval's footprint, the window extremes against a plain
window minimum, the screened candidates' product against the product of every action, and
the ranking of the candidates against a lexicographic sort."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.core.bounds import BoundSettings, HeadingBoundOperator, block_reduce, bound_sets
from reach_ros.core.compiled import rank_candidates, run_split
from reach_ros.core.grid import Grid
from reach_ros.core.problems import as_problem
from reach_ros.core.regions import Box, Union, erode, inflate
from reach_ros.core.solvers.instance import ContinuousInstance
from reach_ros.core.systems import HeadingRobot

ROBOT = HeadingRobot(3.0, np.pi / 5, 18)


def room_sets(grid: Grid, settings: BoundSettings):
    """The lower bound's sets of reach-avoid max in a room with one wall, on the lattice."""
    safe = erode(Box((0, 0), (12, 12)), 0.5) - inflate(Union((Box((5, 0), (6, 7)),)), 0.5)
    target = Box((0, 9), (3, 12)) & safe
    op = HeadingBoundOperator.build(ROBOT, grid, settings)
    (_, ones, cont), _, safe_low = bound_sets(as_problem("reach_avoid_max"), safe, target,
                                              op.grid)
    return op, safe_low, ones | cont


def direct_blocked_mass(op: HeadingBoundOperator, safe_low: np.ndarray, live: np.ndarray
                        ) -> np.ndarray:
    """Every lattice cell and interval: blocked where a piece window of its swept motion
    holds an unsafe cell (or leaves the grid) while its landing window holds no dead one."""
    ny, nx = op.grid.shape
    unsafe = ~safe_low
    dead = ~live

    def holds(mask, y, x, ax, ay, wx, wy):
        y0, x0 = y + ay, x + ax
        if y0 < 0 or x0 < 0 or y0 + wy > ny or x0 + wx > nx:
            return True  # off the grid: unsafe and dead
        return bool(mask[y0:y0 + wy, x0:x0 + wx].any())

    out = np.zeros((op.n_actions, ny * nx))
    anchors, widths = op.sector
    (lax, lay), (lwx, lwy) = op.landing[0].T, op.landing[1].T
    for y in range(ny):
        for x in range(nx):
            for i in range(len(anchors)):
                hit = any(holds(unsafe, y, x, *anchors[i, k], *widths[i, k])
                          for k in range(anchors.shape[1]))
                if hit and not holds(dead, y, x, lax[i], lay[i], lwx[i], lwy[i]):
                    out[:, y * nx + x] += op.p_low[i]
    return out


@pytest.mark.parametrize("subboxes", [1, 2])
def test_blocked_mass_is_the_direct_footprint_check_rounded_up(subboxes):
    grid = Grid((0, 0), (1.0, 1.0), (12, 12))
    op, safe_low, live = room_sets(grid, BoundSettings(subboxes, 48))
    fast = op.blocked_mass(safe_low, live)
    direct = direct_blocked_mass(op, safe_low, live)
    used = live.reshape(-1)  # elsewhere V = 0 whatever Q: no mass is needed
    assert np.all(fast[:, used] >= direct[:, used])
    assert np.max(fast[:, used] - direct[:, used]) < 1e-10
    assert np.all(fast[:, ~used] == 0)
    assert direct[:, used].max() > 0.5  # the wall blocks a good share somewhere


def test_window_extremes_are_the_min_and_max_over_each_window():
    grid = Grid((0, 0), (1.0, 1.0), (10, 10))
    op = HeadingBoundOperator.build(ROBOT, grid, BoundSettings(2, 96))
    v = np.random.default_rng(3).random(op.grid.shape)
    r = op.reach
    padded = np.pad(v.astype(np.float32), r)
    big = np.pad(padded, [(0, 4), (0, 4)])  # beyond the array: 0
    for lower in (True, False):
        ext = op.window_extremes(v, lower)
        reduce = np.min if lower else np.max
        for k, (wx, wy) in enumerate(op.shapes):
            ref = np.array([[reduce(big[y:y + wy, x:x + wx]) for x in range(padded.shape[1])]
                            for y in range(padded.shape[0])])
            assert np.array_equal(ext[k], ref), (lower, wx, wy)


@pytest.mark.parametrize("lower", [True, False])
def test_candidate_values_are_the_full_product_of_each_candidate_tightened_by_the_screen(lower):
    grid = Grid((0, 0), (1.0, 1.0), (12, 12))
    op, safe_low, live = room_sets(grid, BoundSettings(4, 96))
    blocked = op.blocked_mass(safe_low, live) if lower else None
    rng = np.random.default_rng(5)
    v = rng.random(op.grid.shape) * (rng.random(op.grid.shape) < 0.7)
    full = op.q_values(v, lower, blocked)
    cand = np.stack([rng.permutation(op.n_actions)[:3] for _ in range(grid.n_cells)], axis=1)
    cand = np.ascontiguousarray(cand.reshape(3, *grid.shape).astype(np.int64))
    screen = rng.random((op.n_actions, 24, 24)) * 0.5
    got = op.candidate_values(v, lower, blocked, cand, screen, 2)
    on_lattice = np.repeat(np.repeat(cand, 4, axis=1), 4, axis=2)
    chosen = np.take_along_axis(full, on_lattice, axis=0)
    tight = np.take_along_axis(np.repeat(np.repeat(screen, 2, axis=1), 2, axis=2),
                               on_lattice, axis=0)
    expect = np.maximum(chosen, tight) if lower else np.minimum(chosen, tight)
    assert np.allclose(got, expect, rtol=0, atol=1e-6)  # float32 sums in another order
    untightened = op.candidate_values(v, lower, blocked, cand, np.zeros((0, 0, 0)), 2)
    assert np.allclose(untightened, chosen, rtol=0, atol=1e-6)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_candidates_are_the_best_by_worst_screen_then_by_the_step_before_then_by_index(sign):
    rng = np.random.default_rng(9)
    m, ny, nx, h, k = 7, 5, 6, 2, 3
    screen = np.round(rng.random((m, ny * h, nx * h)) * 3) / 3  # many ties
    previous = np.round(rng.random((m, ny, nx)) * 2) / 2
    cand = np.empty((k, ny, nx), np.int64)
    run_split(rank_candidates, ny, screen, h, sign, previous, cand)
    primary = block_reduce(sign * screen, h, np.min)
    for y in range(ny):
        for x in range(nx):
            order = np.lexsort((np.arange(m), -sign * previous[:, y, x], -primary[:, y, x]))
            assert list(cand[:, y, x]) == list(order[:k])


def test_warm_up_compiles_every_loop_signature_a_bounds_solve_uses():
    # a benchmark that calls warm_up first must not time a compilation inside the solve
    from reach_ros.core import compiled
    from reach_ros.core.bounds import solve_bounds

    compiled.warm_up()
    names = [n for n in compiled.__all__ if hasattr(getattr(compiled, n), "signatures")]
    before = {n: set(getattr(compiled, n).signatures) for n in names}
    grid = Grid((0, 0), (1.0, 1.0), (12, 12))
    safe = erode(Box((0, 0), (12, 12)), 0.5) - inflate(Union((Box((5, 0), (6, 7)),)), 0.5)
    target = Box((0, 9), (3, 12)) & safe
    for problem, mode, path in (("reach_avoid_max", "both", "swept"),
                                ("reach_avoid_min", "both", "landing"),
                                ("invariance_max", "lower", "swept")):
        solve_bounds(
            ContinuousInstance.of(problem, ROBOT, safe, target, grid, 2),
            path=path,
            mode=mode,
            settings=BoundSettings(4, 96, 1),
        )
    added = {n: set(getattr(compiled, n).signatures) - before[n] for n in names}
    assert not any(added.values()), added
