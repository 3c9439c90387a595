"""Serving hardening without a ROS graph: yaw wrapping of any finite yaw, deadlines rounded
down in integer nanoseconds, bounded ERROR lines of failed handlers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from nav_msgs.srv import GetPlan
from yaw_reference import true_bin

from reach_ros.core.grid import Grid, heading_grid
from reach_ros.ros.guard import Faults, WarningLimiter, guarded, limited
from reach_ros.ros.headings import heading_view, yaw_bin
from reach_ros.ros.plan import PlanError, wrap_yaw
from reach_ros.ros.server import Settings, plan_horizon

HUGE_YAWS = (1e308, -1e308, 1.7976931348623157e308, 1e300, 1e20, -3.3e17,
             123456789.123, 64 * math.pi + 0.5)


def _heading_grid(bins: int) -> Grid:
    return Grid(origin=(0.0, 0.0, -math.pi), resolution=(1.0, 1.0, 2 * math.pi / bins),
                counts=(3, 2, bins), periodic=(False, False, True))


@pytest.mark.parametrize("bins", [8, 72])
@pytest.mark.parametrize("yaw", HUGE_YAWS)
def test_any_finite_yaw_falls_in_the_bin_of_its_exact_heading(yaw, bins):
    assert yaw_bin(_heading_grid(bins), yaw) == true_bin(yaw, bins)


def test_random_huge_yaws_fall_in_the_bins_of_their_exact_headings():
    rng = np.random.default_rng(7)
    yaws = rng.uniform(1, 2, 200) * 10.0 ** rng.integers(3, 308, 200) * rng.choice([-1, 1], 200)
    grid = _heading_grid(16)
    assert [yaw_bin(grid, float(y)) for y in yaws] == [true_bin(float(y), 16) for y in yaws]


def test_a_wrapped_yaw_is_the_same_heading_within_an_ulp():
    for yaw in HUGE_YAWS:
        wrapped = wrap_yaw(yaw)
        assert -math.pi <= wrapped <= math.pi
        assert math.isclose(math.cos(wrapped), math.cos(yaw), abs_tol=1e-15)
        assert math.isclose(math.sin(wrapped), math.sin(yaw), abs_tol=1e-15)
    assert wrap_yaw(2 * math.pi + 0.1) == 2 * math.pi + 0.1  # small yaws: binned directly


@pytest.mark.parametrize("yaw", [math.nan, math.inf, -math.inf])
def test_a_non_finite_yaw_is_refused_with_a_value_error(yaw):
    with pytest.raises(ValueError, match="not finite"):
        yaw_bin(_heading_grid(8), yaw)


def test_a_huge_yaw_slices_the_heading_table_at_its_bin():
    values = np.arange(8 * 2 * 3, dtype=float).reshape(8, 2, 3)
    view = heading_view(values, _heading_grid(8), "reach_avoid_max", 1e308, None)
    assert np.array_equal(view, values[true_bin(1e308, 8)])


# -- deadlines ------------------------------------------------------------------------------
def _deadline(start_ns: int, goal_ns: int) -> GetPlan.Request:
    req = GetPlan.Request()
    req.start.header.stamp.sec, req.start.header.stamp.nanosec = divmod(start_ns, 10**9)
    req.goal.header.stamp.sec, req.goal.header.stamp.nanosec = divmod(goal_ns, 10**9)
    return req


@pytest.mark.parametrize("step, steps", [(1.0, 20), (0.1, 20), (0.05, 7), (1 / 3, 20),
                                         (0.5, 100), (0.001, 3)])
def test_a_deadline_one_nanosecond_short_of_h_steps_gives_h_minus_one(step, steps):
    settings = Settings("map", 10, 0.9, step)
    step_ns = round(step * 1e9)
    start = 100 * 10**9 + 123
    exact = start + steps * step_ns
    assert plan_horizon(_deadline(start, exact), settings, 100) == steps
    assert plan_horizon(_deadline(start, exact - 1), settings, 100) == steps - 1
    assert plan_horizon(_deadline(start, exact + step_ns - 1), settings, 100) == steps


def test_a_deadline_written_as_float_seconds_still_gives_its_whole_steps():
    """A client that writes start + 20 x 0.1 s through floats: the stamp lands on the exact
    nanosecond or above it, never below, and gives 20."""
    settings = Settings("map", 10, 0.9, 0.1)
    start = 1_700_000_000 * 10**9
    goal = start + round(sum([0.1] * 20) * 1e9)
    assert plan_horizon(_deadline(start, goal), settings, 100) == 20


def test_a_deadline_before_the_start_is_refused():
    with pytest.raises(PlanError, match="horizon -1"):
        plan_horizon(_deadline(10**10, 10**10 - 1), Settings("map", 10, 0.9, 1.0), 100)


# -- bounded ERROR lines ----------------------------------------------------------------------
def test_a_handler_that_keeps_failing_writes_a_bounded_number_of_error_lines():
    now = [0.0]
    limiter = WarningLimiter(burst=10, rate=1.0, period=10.0, clock=lambda: now[0])
    lines: list[str] = []
    faults = Faults()

    def broken(request, response):
        raise AttributeError(f"no attribute for request {request}")

    handler = guarded("p/query_map", broken, lambda response: "failed", faults,
                      limited(limiter, "p/query_map (errors)", lines.append))
    assert [handler(i, None) for i in range(2000)] == ["failed"] * 2000
    assert faults.count == 2000 and len(lines) == 10
    assert all(line.startswith("internal error") for line in lines)
    now[0] = 5.0
    handler(-1, None)
    assert len(lines) == 11 and "1990 similar warnings suppressed" in lines[-1]
    assert limiter.admit("p/query_map", "a warning of the same service") is not None


def test_failed_computations_started_by_clients_write_a_bounded_number_of_error_lines():
    """Each accepted set_map starts a job; 100 of them failing write the burst, not 100."""
    from reach_ros.ros.node import ReachServing
    from reach_ros.ros.server import ServingState
    from reach_ros.ros.worker import Job

    serving = ReachServing.__new__(ReachServing)
    serving.limiter = WarningLimiter(burst=10, rate=1.0, period=10.0, clock=lambda: 0.0)
    serving.state = ServingState(Settings("map", 5, 0.9, 1.0))
    serving._fatal_start_up = True
    lines: list[str] = []
    serving._error = lines.append
    for generation in range(2, 102):
        serving._on_error(Job(generation, None, None, "set_map"), f"failure {generation}")
    assert len(lines) == 10 and "generation 101 (set_map)" in serving._last_error


def test_table_lookups_put_any_finite_yaw_in_the_bin_of_its_exact_heading():
    """``Grid.cell_index`` (every ValueTable / ChunkedTable lookup) reduces a huge yaw exactly,
    where a float ``mod`` by the float 2 pi lands whole bins away, or off the grid."""
    n = 72
    grid = heading_grid(Grid((0.0, 0.0), (1.0, 1.0), (2, 2)), n)
    yaws = [1e17, 1e20, 3.3e100, -7.7e250, 1e308, -1e308, 12345.678]
    cells = grid.cell_index(np.array([[0.5, 0.5, y] for y in yaws]))
    assert (cells >= 0).all()
    assert [int(c) // 4 for c in cells] == [true_bin(y, n) for y in yaws]
