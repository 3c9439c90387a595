"""The shield's pure logic on the coarse unicycle room: Q at a cell, the rules, fail-safes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shield_fixtures import coarse_shield_tables

from reach_ros.shield.rule import next_budget, start_budget
from reach_ros.shield.shield import Command, Settings, Shield, ShieldTables


@pytest.fixture(scope="module")
def room():
    return coarse_shield_tables()


def _shield(room, **settings) -> Shield:
    model, tables = room
    shield = Shield(Settings(**settings), model.system.dt)
    shield.set_tables(tables)
    return shield


def _centre(tables, cell):
    grid = tables.table.grid
    b, i, j = tables.step.cell_of(cell)
    return (grid.origin[0] + (j + 0.5) * grid.resolution[0],
            grid.origin[1] + (i + 0.5) * grid.resolution[1],
            grid.origin[2] + (b + 0.5) * grid.resolution[2])


def _cells_where(tables, mask, n, seed=0):
    cells = np.flatnonzero(mask)
    return np.random.default_rng(seed).choice(cells, size=min(n, len(cells)), replace=False)


def test_q_at_one_cell_is_the_kernels_expectation(room):
    model, tables = room
    h = 20
    v_next = tables.table.values[tables.table.horizon - h + 1]
    full = model.kernel.expectation(v_next).reshape(model.system.n_actions, -1)
    for cell in _cells_where(tables, tables.cont, 60):
        np.testing.assert_allclose(tables.step.q(v_next, cell), full[:, cell], atol=1e-12)


def test_the_best_q_at_a_cell_is_its_value(room):
    _, tables = room
    for h in (1, 7, 40):
        for cell in _cells_where(tables, tables.cont, 40, seed=h):
            assert tables.q(cell, h).max() == pytest.approx(tables.value(cell, h), abs=1e-12)


def test_the_next_steps_q_is_computed_when_the_pose_arrives_not_on_the_command(
        room, monkeypatch):
    model, shared = room
    tables = ShieldTables(shared.table, shared.step, shared.actions)  # a memo of its own
    real = shared.step.q
    calls = []
    monkeypatch.setattr(tables.step, "q", lambda v, cell: calls.append(cell) or real(v, cell))
    shield = Shield(Settings(), model.system.dt)
    shield.set_tables(tables)
    cell = int(_cells_where(tables, tables.cont & (tables.final == 0), 1, seed=5)[0])
    for step, now in enumerate((0.0, 0.5, 1.0)):
        shield.set_pose(*_centre(tables, cell), now)
        computed = len(calls)
        assert computed >= step + 1  # this step's Q, at the pose
        out = shield.filter(Command(0.25, 0.0), now)
        assert out.kind in ("passed", "modified") and len(calls) == computed  # no new Q
    for h in (40, 39, 38):  # what the steps used is what the kernel gives
        np.testing.assert_array_equal(tables.q(cell, h),
                                      real(tables.table.values[tables.table.horizon - h + 1],
                                           cell))


def test_the_distribution_gives_the_same_q(room):
    _, tables = room
    v_next = tables.table.values[tables.table.horizon - 10 + 1].reshape(-1)
    for cell in _cells_where(tables, tables.cont, 20, seed=3):
        q = tables.step.q(v_next, cell)
        for a in range(len(q)):
            cells, p = tables.step.distribution(cell, a)
            assert p.sum() <= 1 + 1e-12
            assert p @ v_next[cells] == pytest.approx(q[a], abs=1e-12)


def test_the_budget_update_keeps_its_expectation_and_stays_below_the_value(room):
    _, tables = room
    h = 15
    v_next = tables.table.values[tables.table.horizon - h + 1].reshape(-1)
    checked = 0
    for cell in _cells_where(tables, tables.cont & (tables.table.values[tables.table.horizon - h]
                                                    .reshape(-1) > 0.3), 30, seed=5):
        q = tables.step.q(v_next, cell)
        b = 0.9 * q.max()
        for a in np.flatnonzero(q >= b):
            cells, p = tables.step.distribution(cell, a)
            after = np.array([next_budget(b, q[a], v_next[c]) for c in cells])
            assert np.all(after <= v_next[cells] + 1e-15)
            assert p @ after == pytest.approx(b, rel=1e-9)
            checked += 1
    assert checked > 10


def test_a_zero_budget_or_zero_q_carries_zero():
    assert next_budget(0.0, 0.5, 1.0) == 0.0
    assert next_budget(0.4, 0.0, 1.0) == 0.0
    assert start_budget(0.9, 0.95) == 0.9
    assert start_budget(0.9, 0.3) == 0.3


def _model_episode(shield, tables, start_cell, steps, rng, commands):
    """One episode of the grid chain under the shield: the pose at the landing cell's centre,
    the driver's command drawn from ``commands``; True when the goal is reached in time."""
    cell = start_cell
    t = 0.0
    for _ in range(steps):
        if tables.ones[cell]:
            return True
        if not tables.cont[cell]:
            return False
        shield.set_pose(*_centre(tables, cell), t)
        v, w = commands[rng.integers(len(commands))]
        out = shield.filter(Command(v, w), t)
        assert out.kind != "stopped", out.reason
        cells, p = tables.step.distribution(cell, out.action)
        u = rng.uniform()
        k = int(np.searchsorted(np.cumsum(p), u, side="right"))
        if k >= len(cells):
            return False
        cell = int(cells[k])
        t += shield.dt
    return bool(tables.ones[cell])


def test_the_budget_rule_keeps_its_promise_in_the_model(room):
    """P(success) >= b_0 for a driver that commands random actions: in the grid chain the
    table solves (the theorem's setting), over episodes from admitted starts."""
    _, tables = room
    horizon, p = 40, 0.8
    v_h = tables.table.values[tables.table.horizon - horizon].reshape(-1)
    starts = _cells_where(tables, tables.cont & (v_h >= p), 25, seed=11)
    rng = np.random.default_rng(7)
    acts = tables.actions
    commands = np.concatenate([acts, [[0.5, 0.0]] * len(acts)])  # a driver keen on full speed
    wins = total = 0
    for start in starts:
        for _ in range(16):
            shield = _shield(room, threshold=p, horizon=horizon)
            wins += _model_episode(shield, tables, int(start), horizon, rng, commands)
            total += 1
    rate = wins / total
    se = math.sqrt(p * (1 - p) / total)
    assert rate >= p - 3 * se, (rate, total)


def test_without_the_shield_the_same_driver_fails_more_often(room):
    """The check above can fail: the same random driver unshielded succeeds far less."""
    _, tables = room
    horizon, p = 40, 0.8
    v_h = tables.table.values[tables.table.horizon - horizon].reshape(-1)
    starts = _cells_where(tables, tables.cont & (v_h >= p), 25, seed=11)
    rng = np.random.default_rng(7)
    wins = total = 0
    for start in starts:
        for _ in range(8):
            shield = _shield(room, threshold=0.0, horizon=horizon)  # admits everything
            wins += _model_episode(shield, tables, int(start), horizon, rng, tables.actions)
            total += 1
    assert wins / total < p - 0.2


def test_an_admissible_command_passes_unchanged(room):
    _, tables = room
    shield = _shield(room, threshold=0.5, horizon=40)
    v_h = tables.table.values[0].reshape(-1)
    cell = int(_cells_where(tables, tables.cont & (v_h > 0.7), 1)[0])
    q = tables.q(cell, 40)
    a = int(np.flatnonzero(q >= 0.5)[0])
    v, w = tables.actions[a]
    shield.set_pose(*_centre(tables, cell), 0.0)
    out = shield.filter(Command(v + 0.01, w - 0.02), 0.0)
    assert out.kind == "passed" and (out.v, out.omega) == (v + 0.01, w - 0.02)
    assert out.q == pytest.approx(q[a])


def test_an_inadmissible_command_becomes_the_nearest_admissible_action(room):
    _, tables = room
    shield = _shield(room, threshold=0.6, horizon=40)
    v_h = tables.table.values[0].reshape(-1)
    found = None
    for cell in _cells_where(tables, tables.cont & (v_h > 0.6), 400, seed=2):
        q = tables.q(int(cell), 40)
        if (q < 0.6 - 1e-9).any() and (q >= 0.6).any():
            found = int(cell), q
            break
    assert found is not None
    cell, q = found
    bad = int(np.flatnonzero(q < 0.6 - 1e-9)[0])
    v, w = tables.actions[bad]
    shield.set_pose(*_centre(tables, cell), 0.0)
    out = shield.filter(Command(v, w), 0.0)
    assert out.kind == "modified"
    d = shield.distance(v, w)
    ok = np.flatnonzero(q >= 0.6 - 1e-12)
    assert out.action == ok[np.argmin(d[ok])]
    assert (out.v, out.omega) == tuple(tables.actions[out.action])
    assert out.q_out >= 0.6 - 1e-12


def test_commands_within_a_step_are_held_to_its_action(room):
    _, tables = room
    shield = _shield(room, threshold=0.0, horizon=40)
    cell = int(_cells_where(tables, tables.cont, 1, seed=4)[0])
    shield.set_pose(*_centre(tables, cell), 0.0)
    first = shield.filter(Command(0.5, 0.0), 0.0)
    again = shield.filter(Command(0.0, 1.0), 0.2)
    assert first.kind == "passed"
    assert again.kind == "modified" and again.action == first.action
    later = shield.filter(Command(0.0, 1.0), 0.5)
    assert later.kind == "passed"


@pytest.mark.parametrize("cmd, why", [
    (Command(math.nan, 0.0), "not finite"),
    (Command(0.1, math.inf), "not finite"),
    (Command(0.1, 0.0, others_finite=False), "not finite"),
    (Command(1e308, 0.0), "speed"),
    (Command(-0.5, 0.0), "speed"),
    (Command(0.25, -3.0), "turn rate"),
])
def test_a_bad_command_stops_the_robot(room, cmd, why):
    _, tables = room
    shield = _shield(room)
    cell = int(_cells_where(tables, tables.cont, 1)[0])
    shield.set_pose(*_centre(tables, cell), 0.0)
    out = shield.filter(cmd, 0.0)
    assert (out.kind, out.v, out.omega) == ("stopped", 0.0, 0.0)
    assert why in out.reason


@pytest.mark.parametrize("pose, now, why", [
    ((25.5, 25.5, 0.0, 0.0), 1.0, "old"),
    ((25.5, 25.5, 0.0, 5.0), 1.0, "future"),
    ((-3.0, 25.5, 0.0, 1.0), 1.0, "off the table's grid"),
    ((1e308, 25.5, 0.0, 1.0), 1.0, "off the table's grid"),
    ((25.5, 25.5, 1e308, 1.0), 1.0, None),  # any finite yaw is a heading
])
def test_an_unusable_pose_stops_the_robot(room, pose, now, why):
    shield = _shield(room, pose_timeout=0.5)
    shield.set_pose(*pose)
    out = shield.filter(Command(0.25, 0.0), now)
    if why is None:
        assert out.kind != "stopped"
    else:
        assert (out.kind, out.v, out.omega) == ("stopped", 0.0, 0.0)
        assert why in out.reason


def test_no_tables_or_no_pose_stops_the_robot(room):
    model, _ = room
    shield = Shield(Settings(), model.system.dt)
    assert shield.filter(Command(0.25, 0.0), 0.0).reason == "tables not ready"
    shield = _shield(room)
    out = shield.filter(Command(0.25, 0.0), 0.0)
    assert out.kind == "stopped" and "no pose" in out.reason
    shield.reject_pose("pose in frame 'odom', expected 'map'")
    assert "odom" in shield.filter(Command(0.25, 0.0), 0.0).reason


def test_a_pose_jump_restarts_the_episode(room):
    _, tables = room
    shield = _shield(room, threshold=0.5, horizon=40)
    v_h = tables.table.values[0].reshape(-1)
    cells = _cells_where(tables, tables.cont & (v_h > 0.6), 2, seed=9)
    shield.set_pose(*_centre(tables, int(cells[0])), 0.0)
    shield.filter(Command(0.25, 0.0), 0.0)
    assert shield.events["episodes"] == 1
    far = _centre(tables, int(cells[1]))
    shield.set_pose(*far, 0.5)
    out = shield.filter(Command(0.25, 0.0), 0.5)
    assert shield.events["episodes"] == 2 and "jumped" in shield.end_reason
    assert out.steps_left == 40


def test_a_landing_next_to_the_sampled_support_is_the_models_step_not_a_jump(room):
    """The stencil is a Monte Carlo sample: a landing one cell (x, y or yaw) beside its
    support is the continuous robot's step and keeps the episode; three cells off is a jump."""
    _, tables = room
    step = tables.step
    v_h = tables.table.values[0].reshape(-1)
    cell = int(_cells_where(tables, tables.cont & (v_h > 0.6), 1, seed=4)[0])
    action = int(np.argmax(tables.table.actions[:, 0]))  # the fastest straight-ish command
    flat, w = step.landing(cell, action)
    support = set(flat[w > 0].tolist())
    n_yaw, ny, nx = tables.table.grid.shape
    beside = far = None
    for c in sorted(support):
        b, i, j = step.cell_of(c)
        for db, di, dj in ((0, 0, 1), (0, 1, 0), (1, 0, 0), (0, 0, -1), (0, -1, 0), (-1, 0, 0)):
            if 0 <= i + di < ny and 0 <= j + dj < nx:
                n = (((b + db) % n_yaw) * ny + i + di) * nx + j + dj
                if n not in support and beside is None:
                    beside = n
    b, i, j = step.cell_of(max(support))
    lo_i = min(step.cell_of(c)[1] for c in support)
    if lo_i - 3 >= 0:
        far = (b * ny + lo_i - 3) * nx + j
    assert beside is not None and far is not None
    assert step.reachable(cell, action, beside)
    assert not step.reachable(cell, action, far)
    assert not step.reachable(cell, action, beside, slack=0)


def test_the_receding_rule_admits_on_the_threshold(room):
    _, tables = room
    shield = _shield(room, rule="receding", threshold=0.7, horizon=10)
    for cell in _cells_where(tables, tables.cont, 50, seed=6):
        q = tables.q(int(cell), 10)
        shield.set_pose(*_centre(tables, int(cell)), 0.0)
        shield._end_episode("next cell")
        out = shield.filter(Command(0.5, 0.0), 0.0)
        if (q >= 0.7 - 1e-12).any():
            assert q[out.action] >= 0.7 - 1e-12
        else:
            assert out.action == int(np.argmax(q))
        assert out.budget is None


def test_a_pose_outside_the_safe_set_stops_the_robot(room):
    """A cell that is not wholly free (on the grid, not in collision perhaps): every Q is 0 and
    the rule would admit anything; the shield sends zero velocity instead."""
    _, tables = room
    shield = _shield(room, threshold=0.8, horizon=40)
    cell = int(_cells_where(tables, ~tables.cont & ~tables.ones, 1, seed=3)[0])
    assert not tables.q(cell, 40).any()
    shield.set_pose(*_centre(tables, cell), 0.0)
    out = shield.filter(Command(0.5, 0.0), 0.0)
    assert (out.kind, out.v, out.omega) == ("stopped", 0.0, 0.0)
    assert "outside the problem's safe set" in out.reason


def test_the_simulated_robot_has_the_models_noise(room):
    """The simulator scales its standard normal draws by the command's deviations: a robot
    told to stand still stays put, one driving straight spreads as Unicycle.noise_std says."""
    from reach_ros.shield.sim import UnicycleSim

    model, _ = room
    system = model.system
    sim = UnicycleSim(system, model.safe_region, model.target_region,
                      np.random.default_rng(0))
    start = np.array([10.5, 25.5, 0.0])
    sim.reset(start)
    sim.advance(0.0, 0.0, 5 * system.dt)
    assert np.array_equal(sim.state, start)
    ends = []
    for _ in range(400):
        sim.reset(start)
        sim.advance(0.5, 0.0, system.dt)
        ends.append(sim.state.copy())
    ends = np.array(ends)
    std_v, std_w = system.noise_std(np.array([[0.5, 0.0]]))[0]
    assert np.std(ends[:, 2]) == pytest.approx(std_w * system.dt, rel=0.15)
    assert np.mean(ends[:, 0]) - start[0] == pytest.approx(0.5 * system.dt, abs=0.01)
    assert np.std(ends[:, 0]) < 2 * std_v * system.dt + 0.01


def test_the_scalar_cell_lookup_is_the_grids(room):
    """The shield's per-command cell lookup agrees with Grid.cell_index everywhere: inside,
    on cell edges, off the grid, yaw far beyond a turn, non-finite."""
    _, tables = room
    grid = tables.table.grid
    rng = np.random.default_rng(2)
    lo, hi = np.array(grid.origin[:2]), np.array(grid.upper[:2])
    pts = np.column_stack([rng.uniform(lo[0] - 2, hi[0] + 2, 3000),
                           rng.uniform(lo[1] - 2, hi[1] + 2, 3000),
                           rng.uniform(-10, 10, 3000)])
    edges = np.column_stack([np.round(pts[:500, 0]), np.round(pts[:500, 1]),
                             np.round(pts[:500, 2] / grid.resolution[2]) * grid.resolution[2]
                             + grid.origin[2]])
    odd = np.array([[hi[0], 5.0, 0.0], [lo[0], lo[1], -math.pi], [5.0, 5.0, math.pi],
                    [5.0, 5.0, 1e308], [5.0, 5.0, -1e300], [math.nan, 5.0, 0.0],
                    [5.0, math.inf, 0.0], [5.0, 5.0, math.nan], [5.0, 5.0, -1e-300]])
    every = np.concatenate([pts, edges, odd])
    expected = grid.cell_index(every)
    got = np.array([tables.cell_index(*p) for p in every])
    assert np.array_equal(got, expected)
    assert (expected == -1).any() and (expected >= 0).any()
