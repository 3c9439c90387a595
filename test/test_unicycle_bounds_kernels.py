"""The unicycle bound's compiled pieces against direct references (issue 19, item 2):
the window extremes, the screened candidates' product against every action's, the blocked
mass against a check of every noise pair's footprint (which does not assume the footprint is
4-connected) and that assumption itself, its dead-window bits and unsafe rectangles against
the direct masks, the screened robust DP against the unscreened
operator, and the memory estimate against tracemalloc's peak."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from scipy.ndimage import label

from reach_ros.core.bounds import (
    BoundSettings,
    UnicycleBoundOperator,
    block_reduce,
    check_bounds,
    solve_bounds,
)
from reach_ros.core.bounds.unicycle import _rectangles, _window_dead
from reach_ros.core.grid import Grid, heading_grid
from reach_ros.core.systems import Unicycle
from reach_ros.experiments.unicycle_truth import unicycle_config
from reach_ros.model import build_model

GRID = heading_grid(Grid((0.0, 0.0), (1.0, 1.0), (6, 6)), 8)


def _op(dt: float = 2.0, settings: BoundSettings | None = None) -> UnicycleBoundOperator:
    return UnicycleBoundOperator.build(Unicycle(dt=dt), GRID,
                                       settings or BoundSettings(2, 16, 1, 2))


def test_window_extremes_are_the_min_and_max_over_each_wrapped_window():
    op = _op()
    rng = np.random.default_rng(0)
    v = rng.random(op.grid.shape).astype(np.float32)
    r, n_psi = op.reach, op.n_psi
    padded = np.pad(v, [(0, 0), (r, r), (r, r)])
    ys, xs = padded.shape[1:]
    big = np.pad(padded, [(0, 0), (0, 40), (0, 40)])  # beyond the padding: 0
    # every shape of the widest yaw and a sample of the others
    widest = max(w for _, _, w in op.shapes)
    keep = {i for i, s in enumerate(op.shapes) if s[2] == widest}
    keep |= set(rng.choice(len(op.shapes), min(6, len(op.shapes)), replace=False).tolist())
    for lower in (True, False):
        op_ = np.minimum if lower else np.maximum
        seen = []
        for g, ext in op.window_extremes(v, lower):
            for t, i in enumerate(op.group_shapes(g)):
                seen.append(i)
                if i not in keep:
                    continue
                wx, wy, wpsi = op.shapes[i]
                ref = None
                for z in range(min(wpsi, n_psi)):
                    for dy in range(wy):
                        for dx in range(wx):
                            part = np.roll(big, -z, axis=0)[:, dy:dy + ys, dx:dx + xs]
                            ref = part if ref is None else op_(ref, part)
                assert np.array_equal(ext[t], ref), (lower, op.shapes[i])
        assert seen == list(range(len(op.shapes)))


@pytest.mark.parametrize("lower", [True, False])
def test_every_actions_bound_is_the_pair_sum_of_brute_force_window_extremes(lower):
    """The product against an independent sum over the noise pairs (not the merged stencil
    entries, groups or spans): per pair its mass times the min (max) of v over its landing
    window, v = 0 off the grid, yaw wrapping."""
    op = _op()
    rng = np.random.default_rng(3)
    v = (rng.random(op.grid.shape) * (rng.random(op.grid.shape) < 0.9)).astype(np.float32)
    n_psi, ny, nx = op.grid.shape
    pad = 12
    big = np.pad(v.astype(np.float64), [(0, 0), (pad, pad), (pad, pad)])
    reduce = np.minimum if lower else np.maximum
    ext_of: dict[tuple[int, int, int], np.ndarray] = {}

    def window_ext(wx, wy, wz):  # ext[z, y, x]: the extreme over [z, z + wz) x [y, ...) x ...
        if (wx, wy, wz) not in ext_of:
            out = None
            for t in range(min(wz, n_psi)):
                rolled = np.roll(big, -t, axis=0)
                for dy in range(wy):
                    for dx in range(wx):
                        part = np.roll(np.roll(rolled, -dy, axis=1), -dx, axis=2)
                        out = part if out is None else reduce(out, part)
            ext_of[wx, wy, wz] = out
        return ext_of[wx, wy, wz]

    got = op.q_values(v, lower)
    for a in range(op.n_actions):
        mass = op.pair_low[a] if lower else op.pair_up[a]
        for j in range(n_psi):
            ref = np.zeros((ny, nx)) if lower else np.full((ny, nx), op.tail[a])
            for i, (ax, ay, az, wx, wy, wz) in enumerate(op.land[a, j, :len(mass)]):
                ext = window_ext(int(wx), int(wy), int(wz))
                ref += mass[i] * ext[(j + az) % n_psi, pad + ay:pad + ay + ny,
                                     pad + ax:pad + ax + nx]
            ref = np.clip(ref, 0.0, 1.0)
            q = got[a, j].astype(np.float64)
            if lower:  # sound (never above the exact sum) and within the margin of it
                assert (q <= ref).all() and (q >= ref * (1 - 3 * op.margin()) - 1e-7).all()
            else:
                assert (q >= ref).all() and (q <= ref * (1 + 4 * op.margin()) + 1e-7).all()


@pytest.mark.slow
@pytest.mark.parametrize("lower", [True, False])
def test_candidates_are_every_actions_product_tightened_by_the_screen(lower):
    cfg = unicycle_config(1.0, 8, 3, **{"system.dt": 2.0, "grid.size": [6.0, 6.0],
                                        "safe_set.boxes": [0.0, 0.0, 6.0, 6.0],
                                        "obstacles.boxes": [3.0, 0.0, 3.5, 3.0],
                                        "target.boxes": [0.0, 4.0, 2.0, 6.0]})
    model = build_model(cfg)
    op = _op()
    from reach_ros.core.bounds import bound_sets

    (_, ones, cont), _, safe = bound_sets(model.continuous_instance("reach_avoid_max", 3)
                                          .problem, model.safe_region, model.target_region,
                                          op.grid)
    blocked = op.blocked_mass(safe, ones | cont) if lower else None
    rng = np.random.default_rng(1)
    v = (rng.random(op.grid.shape) * (rng.random(op.grid.shape) < 0.8)).astype(np.float32)
    every = op.q_values(v, lower, blocked)
    assert every.dtype == np.float32 and every.shape == (op.n_actions, *op.grid.shape)
    cells = GRID.shape
    cand = np.stack([rng.permutation(op.n_actions)[:2] for _ in range(GRID.n_cells)], axis=1)
    cand = np.ascontiguousarray(cand.reshape(2, *cells).astype(np.int64))
    on_lattice = np.repeat(np.repeat(np.repeat(cand, 2, axis=1), 2, axis=2), 2, axis=3)
    chosen = np.take_along_axis(every, on_lattice, axis=0)
    # no screen: exactly the full product's values of those actions
    assert np.array_equal(op.candidate_values(v, lower, blocked, cand), chosen)
    screen = (rng.random((op.n_actions, *cells)) * 0.6).astype(np.float32)
    got = op.candidate_values(v, lower, blocked, cand, screen, (2, 2))
    tight = np.take_along_axis(np.repeat(np.repeat(np.repeat(screen, 2, axis=1), 2, axis=2),
                                         2, axis=3), on_lattice, axis=0)
    want = np.maximum(chosen, tight) if lower else np.minimum(chosen, tight)
    assert np.array_equal(got, want)
    assert ((got > chosen) if lower else (got < chosen)).any()  # the screen did tighten


def _footprint_offsets(op: UnicycleBoundOperator, a: int, j: int) -> np.ndarray:
    """``(P, 2r + 1, 2r + 1)`` the (x, y) lattice offsets each pair's swept pieces meet."""
    (px, py), (qx, qy) = (np.moveaxis(arr, -1, 0) for arr in op.footprints(a, j))
    r = op.reach
    d = np.arange(-r, r + 1)
    foot = np.zeros((px.shape[0], 2 * r + 1, 2 * r + 1), bool)
    for k in range(px.shape[1]):
        in_x = (px[:, k, None] <= d) & (d < (px[:, k] + qx[:, k])[:, None])
        in_y = (py[:, k, None] <= d) & (d < (py[:, k] + qy[:, k])[:, None])
        foot |= in_y[:, :, None] & in_x[:, None, :]
    return foot


@pytest.mark.parametrize("dt", [0.5, 3.0])
def test_every_swept_footprint_holds_its_start_and_is_4_connected(dt):
    op = _op(dt, BoundSettings(2, 16, 0, 1))
    four = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    r = op.reach
    checked = 0
    for a in range(op.n_actions):
        for j in range(op.n_psi):
            foot = _footprint_offsets(op, a, j)
            for f in foot:
                assert f[r, r]  # the start's own lattice cell
                assert label(f, structure=four)[1] == 1
                checked += 1
    assert checked > 100


def test_blocked_mass_is_the_direct_check_of_every_pairs_footprint():
    op = _op(2.0, BoundSettings(2, 16, 0, 1))
    rng = np.random.default_rng(4)
    n_psi, ny, nx = op.grid.shape
    safe = np.ones((ny, nx), bool)
    safe[3:5, 6:8] = False  # a block, a thin wall and isolated cells (any shape)
    safe[8, 1:6] = False
    safe[rng.integers(0, ny, 3), rng.integers(0, nx, 3)] = False
    live = np.broadcast_to(safe, op.grid.shape).copy()
    live[rng.random(live.shape) < 0.05] = False
    fast = op.blocked_mass(safe, live)
    r = op.reach
    unsafe = np.pad(~safe, r, constant_values=True)
    dead = np.pad(~live, [(0, 0), (r, r), (r, r)], constant_values=True)
    margin = 4 * (max(len(p) for p in op.pairs) + 2) * float(np.finfo(float).eps)
    worst = 0.0
    for a in (2, 7, 9, 14):  # turning and straight, slow and fast
        for j in (0, 3):
            foot = _footprint_offsets(op, a, j)
            land = op.land[a, j, :len(op.pairs[a])]
            for y in range(ny):
                for x in range(nx):
                    near = unsafe[y:y + 2 * r + 1, x:x + 2 * r + 1]
                    hit = (foot & near[None]).any(axis=(1, 2))
                    if not live[:, y, x].any() or not hit.any():  # nothing to charge
                        assert fast[a * n_psi + j, y, x] == 0
                        continue
                    total = 0.0
                    for i in np.flatnonzero(hit):
                        ax, ay, az, wx, wy, wz = land[i]
                        zs = np.mod(j + az + np.arange(wz), n_psi)
                        win = dead[zs][:, r + y + ay:r + y + ay + wy, r + x + ax:r + x + ax + wx]
                        if not win.any():
                            total += op.pair_low[a][i]
                    ref = total * (1 + margin)
                    got = float(fast[a * n_psi + j, y, x])
                    if live[:, y, x].any() and (~safe[max(0, y - r):y + r + 1,
                                                     max(0, x - r):x + r + 1]).any():
                        assert got >= ref
                        worst = max(worst, got - ref)
    assert worst < 1e-6
    assert fast.max() > 0.3  # the walls block a good share somewhere


def test_dead_window_bits_and_rectangles_are_the_direct_masks():
    rng = np.random.default_rng(7)
    dead = rng.random((5, 9, 70)) < 0.08
    shapes = [(1, 1, 1), (3, 2, 1), (2, 1, 5), (8, 3, 2), (6, 4, 4)]
    bits = _window_dead(dead, shapes)
    n_psi, n_y, n_x = dead.shape
    for s, (wx, wy, wpsi) in enumerate(shapes):
        got = np.unpackbits(bits[s].view(np.uint8), axis=2, bitorder="little")[..., :n_x]
        for z in range(n_psi):
            zs = np.mod(z + np.arange(wpsi), n_psi)
            for y in range(n_y - wy + 1):
                for x in range(n_x - wx + 1):
                    assert got[z, y, x] == dead[zs, y:y + wy, x:x + wx].any()
    mask = dead[0]
    cover = np.zeros(mask.shape, int)
    for y0, y1, x0, x1 in _rectangles(mask):
        cover[y0:y1 + 1, x0:x1 + 1] += 1
    assert np.array_equal(cover, mask.astype(int))  # disjoint, covering exactly the mask


def _small_cfg(**changes):
    base = {"system.dt": 2.0, "grid.size": [6.0, 6.0], "safe_set.boxes": [0.0, 0.0, 6.0, 6.0],
            "obstacles.boxes": [3.0, 0.0, 3.5, 3.0], "target.boxes": [0.0, 4.0, 2.0, 6.0],
            "robot.radius": 0.25}
    base.update(changes)
    return unicycle_config(0.5, 16, 4, **base)


@pytest.mark.slow
def test_screened_lower_bound_is_the_chosen_actions_unscreened_bound_tightened():
    model = build_model(_small_cfg(**{"grid.yaw_bins": 8}))
    inst = model.continuous_instance("reach_avoid_max", 1)
    settings = BoundSettings(2, 32, 1, 2)
    raw = solve_bounds(inst, "swept", settings, "lower")
    op = UnicycleBoundOperator.build(model.system, model.grid, settings)
    half = UnicycleBoundOperator.build(model.system, model.grid, BoundSettings(1, 32, 0, 1))
    from reach_ros.core.bounds import bound_sets

    (final, ones, cont), _, safe = bound_sets(inst.problem, model.safe_region,
                                              model.target_region, op.grid)
    f = (2, 2, 2)
    v = final.astype(float)
    every = op.q_values(v, True, op.blocked_mass(safe, ones | cont))
    screen = half.q_values(block_reduce(v, f, np.min), True, half.blocked_mass(
        block_reduce(safe, f, np.all), block_reduce(ones | cont, f, np.all)))
    chosen = np.repeat(np.repeat(np.repeat(raw.policy[0], 2, 0), 2, 1), 2, 2).astype(int)
    value = np.maximum(np.take_along_axis(every, chosen[None], 0)[0],
                       np.take_along_axis(np.repeat(np.repeat(np.repeat(screen, 2, 1), 2, 2),
                                                    2, 3), chosen[None], 0)[0])
    lattice = np.where(ones, 1.0, np.where(cont, value, 0.0))
    assert np.array_equal(raw.values_lower[0], block_reduce(lattice, f, np.min))
    assert (raw.values_lower[0] > 0).sum() > (raw.values_lower[1] > 0).sum()  # it reaches


@pytest.mark.slow
def test_memory_estimate_bounds_the_measured_peak_of_small_solves():
    for changes, settings, mode in (({"grid.yaw_bins": 8}, BoundSettings(2, 32, 1, 2), "both"),
                                    ({"grid.resolution": 1.0, "grid.yaw_bins": 8},
                                     BoundSettings(4, 32, 0, 1), "lower")):
        model = build_model(_small_cfg(**changes))
        inst = model.continuous_instance("reach_avoid_max", 3)
        _, need = check_bounds(model.system, model.grid, 3, settings, "swept", mode,
                               memory=2 ** 40)
        tracemalloc.start()
        solve_bounds(inst, "swept", settings, mode)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak <= need, (settings, peak, need)
        assert need - 64 * 2 ** 20 <= 8 * peak, (settings, peak, need)  # not far above


def test_compiled_running_extremes_equal_scipy_filters_exactly():
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    from reach_ros.core.compiled import slide_axis

    rng = np.random.default_rng(3)
    for _ in range(150):
        shape = tuple(int(s) for s in rng.integers(1, 10, 3))
        a = rng.random(shape).astype(np.float32)
        axis = int(rng.integers(0, 3))
        n = shape[axis]
        w, wrap, lower = int(rng.integers(2, 2 * n + 3)), bool(rng.integers(2)), bool(
            rng.integers(2))
        got = slide_axis(a, w, axis, lower, wrap)
        if wrap and w >= n:  # the whole axis
            red = (np.minimum if lower else np.maximum).reduce(a, axis=axis, keepdims=True)
            ref = np.broadcast_to(red, a.shape)
        else:  # the window [i, i + w - 1]: the filter's centre w // 2 moved back by origin
            filt = minimum_filter1d if lower else maximum_filter1d
            ref = filt(a, w, axis=axis, mode="wrap" if wrap else "constant", cval=0.0,
                       origin=-(w // 2))
        assert got.dtype == np.float32 and np.array_equal(got, ref), (shape, axis, w, wrap)
    assert slide_axis(a, 1, 0, True, True) is a


def test_the_lightest_noise_pairs_are_left_out_and_counted_in_the_upper_tail():
    from reach_ros.core.bounds import unicycle as uni

    robot = Unicycle(dt=2.0)
    settings = BoundSettings(2, 16, 1, 2)
    budget_op = UnicycleBoundOperator.build(robot, GRID, settings)
    saved = uni.TAIL_MASS
    try:
        uni.TAIL_MASS = 0.0
        exact = UnicycleBoundOperator.build(robot, GRID, settings)
    finally:
        uni.TAIL_MASS = saved
    assert len(budget_op.shapes) < len(exact.shapes)
    assert len(budget_op.e_sid) < len(exact.e_sid)
    for a in range(robot.n_actions):
        kept = {tuple(p) for p in budget_op.pairs[a]}
        every = [tuple(p) for p in exact.pairs[a]]
        left = np.array([p not in kept for p in every])
        # the kept pairs are the heavier ones, the left-out ones sum to at most the budget
        assert kept <= set(every)
        assert exact.pair_up[a][left].sum() <= uni.TAIL_MASS
        if left.any() and (~left).any():
            assert exact.pair_up[a][left].max() <= exact.pair_up[a][~left].min()
        # V_up's tail covers them: the kept upper masses and the tail sum to at least 1
        assert budget_op.pair_up[a].sum() + budget_op.tail[a] >= 1.0
        assert budget_op.tail[a] >= exact.tail[a] + math.fsum(exact.pair_up[a][left])
        assert budget_op.pair_low[a].sum() <= 1.0


def _reference_runs(cand: np.ndarray, m: int, gap: int) -> dict:
    """Per (action, cz, cy) the runs (start, length) of its candidate cells, gaps of at most
    ``gap`` cells bridged, from a boolean mask."""
    k, nz, ny, nx = cand.shape
    out = {}
    for cz in range(nz):
        for cy in range(ny):
            for a in range(m):
                xs = np.flatnonzero((cand[:, cz, cy] == a).any(axis=0))
                runs, i = [], 0
                while i < len(xs):
                    start, end = int(xs[i]), int(xs[i]) + 1
                    i += 1
                    while i < len(xs) and xs[i] - end <= gap:
                        end, i = int(xs[i]) + 1, i + 1
                    runs.append((start, end - start))
                out[a, cz, cy] = runs
    return out


def test_candidate_runs_are_each_actions_candidate_cells_with_short_gaps_bridged():
    from reach_ros.core.compiled import candidate_runs

    rng = np.random.default_rng(4)
    for _ in range(30):
        m, k = int(rng.integers(1, 6)), int(rng.integers(1, 4))
        nz, ny, nx = (int(x) for x in rng.integers(1, 8, 3))
        cand = rng.integers(0, m, (k, nz, ny, nx)).astype(np.int64)  # repeats included
        gap = int(rng.integers(0, 4))
        ptr, x0, n = candidate_runs(cand, m, gap)
        for (a, cz, cy), runs in _reference_runs(cand, m, gap).items():
            q = (a * nz + cz) * ny + cy
            assert list(zip(x0[ptr[q]:ptr[q + 1]].tolist(), n[ptr[q]:ptr[q + 1]].tolist())) == runs


def test_first_best_is_numpys_first_argmax_and_argmin():
    from reach_ros.core.compiled import first_best

    q = np.random.default_rng(5).integers(0, 4, (7, 3, 5, 2100)).astype(float)  # many ties
    assert np.array_equal(first_best(q, 1.0), np.argmax(q, axis=0))
    assert np.array_equal(first_best(q, -1.0), np.argmin(q, axis=0))
