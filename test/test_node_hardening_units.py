"""Issue 11 without a ROS graph: arithmetic that cannot overflow, guarded handlers, thread
health, bounded warnings, int32 stamps, strict numbers, map and grid size limits, parameter
ranges from one source, section errors, plan stop reasons."""

from __future__ import annotations

import math
import sys
import time

import numpy as np
import pytest
from nav_msgs.srv import GetPlan

from reach_ros.config import SPECS, ConfigError, SectionError, load_params_file, validate
from reach_ros.core.grid import Grid
from reach_ros.limits import check_grid, check_map_size, table_bytes
from reach_ros.mapio import MapFormatError, load_map_yaml
from reach_ros.model import build_model, solve
from reach_ros.ros.convert import InputError, occupancy_from_msg
from reach_ros.ros.guard import Faults, ServingThread, WarningLimiter, clip, guarded
from reach_ros.ros.params import descriptor
from reach_ros.ros.plan import STOP_REASONS, PlanError, Planner
from reach_ros.ros.queries import QueryError, parse_map_url
from reach_ros.ros.server import MAX_STAMP_SEC, Settings, plan_horizon

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from ros_helpers import occupancy_grid_msg  # noqa: E402

FINE = {"problems": ["reach_avoid_max"], "horizon": 6, "default_horizon": 6,
        "grid.size": [10.0, 10.0], "grid.resolution": 0.5, "system.num_actions": 4,
        "target.boxes": [0.0, 7.0, 3.0, 10.0], "obstacles.boxes": [5.0, 0.0, 6.0, 6.0]}


@pytest.fixture(scope="module")
def fine():
    model = build_model(validate(FINE))
    table = solve(model, "reach_avoid_max")
    return model, table, Planner(table, model.system, True)


# -- 1: any finite double on any grid -------------------------------------------------------
@pytest.mark.parametrize("x, y", [
    (1e308, 5.0), (-1e308, 5.0), (5.0, 1.7976931348623157e308), (-sys.float_info.max, 1e308),
    (5e-324, -5e-324), (math.inf, 1.0), (math.nan, math.nan), (1e16, 1e16),
])
def test_cell_lookup_of_any_double_is_off_grid_not_an_overflow(fine, x, y):
    _, _, planner = fine
    assert planner.cell(x, y) == -1 or (0 <= x < 10 and 0 <= y < 10)
    with pytest.raises(PlanError, match="off the grid|not finite"):
        planner.plan(x, y, 3)


def test_cells_at_the_grid_edges(fine):
    _, _, planner = fine
    assert planner.cell(0.0, 0.0) == 0
    assert planner.cell(np.nextafter(10.0, 0.0), np.nextafter(10.0, 0.0)) == 20 * 20 - 1
    assert planner.cell(10.0, 5.0) == -1 and planner.cell(-1e-12, 5.0) == -1


def test_guarded_handler_answers_the_fallback_and_counts_the_fault():
    faults, logged = Faults(), []

    def broken(request, response):
        raise OverflowError("cannot convert float infinity to integer")

    handler = guarded("p/get_plan", broken, lambda response: ("empty", response), faults,
                      logged.append)
    assert handler("req", "resp") == ("empty", "resp")
    assert handler("req", "resp2") == ("empty", "resp2")
    assert faults.count == 2 and "OverflowError" in faults.last and "p/get_plan" in faults.last
    assert len(logged) == 2 and "internal error" in logged[0]
    # a logger that itself fails cannot make the handler raise
    handler = guarded("x", broken, lambda r: "failed", faults, lambda text: 1 / 0)
    assert handler("req", "resp") == "failed"


def test_a_serving_thread_that_dies_reports_why():
    def dies():
        raise RuntimeError("wait set broke")

    thread = ServingThread(dies, "t")
    thread.start()
    thread.join(5)
    assert thread.health() == "RuntimeError: wait set broke"
    quiet = ServingThread(lambda: None, "t2")
    quiet.start()
    quiet.join(5)
    assert "returned" in quiet.health()
    stopping = ServingThread(lambda: None, "t3")
    stopping.stopping = True
    stopping.start()
    stopping.join(5)
    assert stopping.health() is None


def test_diagnostics_say_error_when_the_query_thread_is_gone():
    from diagnostic_msgs.msg import DiagnosticStatus

    from reach_ros.ros.node import ReachServing
    from reach_ros.ros.server import ServingState

    serving = ReachServing.__new__(ReachServing)
    serving.state = ServingState(Settings("map", 5, 0.9, 1.0))
    serving._worker = None
    serving._environment, serving._last_error, serving._active = "parameters", "", True
    serving.faults = Faults()
    thread = ServingThread(lambda: None, "t")
    serving._query_thread = thread
    level, message, _ = serving.health()
    assert level == DiagnosticStatus.WARN and "not ready" in message  # not started yet
    thread.start()
    thread.join(5)
    level, message, values = serving.health()
    assert level == DiagnosticStatus.ERROR and "query services stopped" in message
    serving.faults.record("x/get_plan", ValueError("boom"))
    assert serving.health()[2]["handler_errors"] == "1"


# -- 5: echoed input is clipped, repeats are bounded ----------------------------------------
def test_clip_cuts_long_input_and_says_how_long_it_was():
    assert clip("risk") == "'risk'"
    text = clip("x" * 100_000)
    assert len(text) < 100 and "100000 chars" in text


def test_warning_limiter_bounds_repeats_and_bursts():
    now = [0.0]
    limiter = WarningLimiter(burst=3, rate=1.0, period=10.0, clock=lambda: now[0])
    same = [limiter.admit("svc", "same") for _ in range(1000)]
    assert sum(line is not None for line in same) == 1
    distinct = [limiter.admit("svc", f"m{i}") for i in range(1000)]
    assert sum(line is not None for line in distinct) == 2  # the rest of the burst of 3
    assert limiter.admit("other", "same") == "same"  # keyed per service
    now[0] = 11.0
    line = limiter.admit("svc", "same")
    assert line is not None and "998 similar warnings suppressed" in line


# -- 8: stamps, quaternions, numbers ---------------------------------------------------------
def _request(start_sec: int, goal_sec: int = 0) -> GetPlan.Request:
    req = GetPlan.Request()
    req.start.header.stamp.sec = start_sec
    req.goal.header.stamp.sec = goal_sec
    return req


def test_a_horizon_whose_stamps_pass_int32_seconds_is_refused():
    settings = Settings("map", 100, 0.9, 1.0)
    assert plan_horizon(_request(MAX_STAMP_SEC - 100), settings, 100) == 100
    with pytest.raises(PlanError, match="largest Time stamp"):
        plan_horizon(_request(MAX_STAMP_SEC - 99), settings, 100)
    with pytest.raises(PlanError, match="largest Time stamp"):
        plan_horizon(_request(MAX_STAMP_SEC - 5), Settings("map", 10, 0.9, 1.0), 100)
    # a deadline still in range
    assert plan_horizon(_request(MAX_STAMP_SEC - 10, MAX_STAMP_SEC), settings, 100) == 10


def test_an_all_zero_or_non_unit_map_quaternion_is_refused():
    msg = occupancy_grid_msg(4, 4, [0] * 16)
    msg.info.origin.orientation.w = 0.0
    with pytest.raises(InputError, match="not a unit quaternion"):
        occupancy_from_msg(msg, "map")
    msg.info.origin.orientation.w = 2.0
    with pytest.raises(InputError, match="norm 2"):
        occupancy_from_msg(msg, "map")
    msg.info.origin.orientation.w = 1.0
    assert occupancy_from_msg(msg, "map").data.shape == (4, 4)


@pytest.mark.parametrize("url", ["risk?horizon=1_0", "risk?horizon=\u0661\u0660",
                                 "risk?horizon=\uff11", "safe_set?p=0_5",
                                 "safe_set?p=\u0660.5", "risk?horizon=1e1"])
def test_query_numbers_are_plain_ascii(url):
    with pytest.raises(QueryError) as err:
        parse_map_url(url, 5, 0.9, 20)
    assert err.value.kind == "bad_argument"
    assert parse_map_url("risk?horizon=+10", 5, 0.9, 20).horizon == 10
    assert parse_map_url("safe_set?p=.5", 5, 0.9, 20).p == 0.5
    assert parse_map_url("safe_set?p=5e-1", 5, 0.9, 20).p == 0.5


def test_long_query_text_is_clipped_in_the_reason():
    with pytest.raises(QueryError) as err:
        parse_map_url("x" * 100_000, 5, 0.9, 20)
    assert len(err.value.reason) < 200


# -- 6: size limits before allocating --------------------------------------------------------
def test_a_parameters_file_with_tiny_cells_is_refused_with_the_estimate():
    cfg = validate({"grid.resolution": 0.001})
    with pytest.raises(ConfigError) as err:
        check_grid(cfg)
    text = str(err.value)
    assert "grid.resolution" in text and "50000 x 50000 = 2,500,000,000 cells" in text
    assert "GiB" in text and "max_cells" in text
    assert check_grid(validate({})) == 2500
    # under max_cells but beyond the memory of the machine
    with pytest.raises(ConfigError, match="fit in memory.*compute.engine blocked"):
        check_grid(validate({"grid.resolution": 0.05, "max_cells": 10**7,
                             "compute.engine": "memory"}), memory=2**30)
    # the blocked engine (auto's choice there) keeps the tables on disk (issue 13): it needs
    # the later stages' sum and about 170 B per cell plus 1 GiB, not the tables
    assert check_grid(validate({"grid.resolution": 0.05, "max_cells": 10**7}),
                      memory=2**32) == 10**6
    with pytest.raises(ConfigError, match="fit in memory.*1.3 GiB"):
        check_grid(validate({"grid.resolution": 0.05, "max_cells": 10**7}), memory=2**30)
    with pytest.raises(ConfigError, match="fit in memory"):
        check_grid(validate({"grid.resolution": 0.05, "max_cells": 10**7}), memory=2**28)
    assert table_bytes(100, 10, 4, 1) == 100 * (11 * 8 + 10 * 2) + 100 * 8 * 6


def test_maps_above_max_cells_are_refused_from_their_header(tmp_path):
    msg = occupancy_grid_msg(20000, 20000, [])  # the data is not even looked at
    with pytest.raises(InputError, match="20000 x 20000 = 400,000,000 cells .* max_cells"):
        occupancy_from_msg(msg, "map", max_cells=4_000_000)
    with pytest.raises(Exception, match="max_cells"):
        check_map_size((3, 3), 8)
    # a PGM whose header declares a huge image, without the pixels
    (tmp_path / "big.pgm").write_bytes(b"P5\n# comment\n20000 20000\n255\n" + bytes(10))
    (tmp_path / "big.yaml").write_text("image: big.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapFormatError, match="400,000,000 cells is larger than max_cells"):
        load_map_yaml(tmp_path / "big.yaml", max_cells=4_000_000)


# -- 12, 13: one range for default_horizon, section errors -----------------------------------
def test_default_horizon_range_is_the_same_in_descriptor_and_error():
    desc = descriptor(SPECS["default_horizon"], max_horizon=100)
    assert desc.integer_range[0].to_value == 100
    with pytest.raises(ConfigError) as err:
        validate({"horizon": 100, "default_horizon": 101})
    assert "expected an integer in [0, 100] (at most horizon)" in str(err.value)
    with pytest.raises(ConfigError, match=r"\[0, 100\]"):
        validate({"horizon": 100, "default_horizon": 200_000})


def test_a_file_without_this_nodes_section_is_a_section_error(tmp_path, repo_root):
    path = tmp_path / "p.yaml"
    path.write_text("reach_node:\n  ros__parameters:\n    horizon: 5\n    default_horizon: 5\n")
    with pytest.raises(SectionError) as err:
        load_params_file(path, "reach2")
    text = str(err.value)
    assert "no section for node 'reach2'" in text and "'reach_node'" in text
    assert "parameter" not in text and "'/**:'" in text
    # the shipped files apply to any node name
    for name in ("paper_room.yaml", "paper_room_mapfile.yaml"):
        assert load_params_file(repo_root / "config" / name, "reach2")["horizon"] == 100


# -- 14: why a plan stopped ------------------------------------------------------------------
def test_plan_reports_why_it_stopped(fine):
    model, table, planner = fine
    reasons = set()
    grid: Grid = table.grid
    centres = grid.cell_centers() if hasattr(grid, "cell_centers") else None
    xs = np.arange(0.25, 10, 0.5) if centres is None else None
    for x in xs:
        for y in xs:
            if planner.cell(x, y) < 0 or not table.safe_mask.ravel()[planner.cell(x, y)]:
                continue
            for h in (0, 1, 6):
                points, reason = planner.plan_with_reason(float(x), float(y), h)
                assert reason in STOP_REASONS
                assert points == planner.plan(float(x), float(y), h)
                if reason == "horizon":
                    assert len(points) == h + 1
                if reason == "no_action":
                    c = planner.cell(*points[-1][:2])
                    assert table.policy.reshape(6, -1)[6 - (h - len(points) + 1), c] == -1
                reasons.add(reason)
    assert {"horizon", "target", "no_action"} <= reasons
    assert time.monotonic() > 0  # (no timing asserted)


def test_cli_compute_refuses_tiny_cells_up_front(tmp_path, capsys):
    from reach_ros.cli import main

    path = tmp_path / "tiny.yaml"
    path.write_text("/**:\n  ros__parameters:\n    grid:\n      resolution: 0.0001\n")
    assert main(["compute", str(path)]) == 2
    err = capsys.readouterr().err
    assert "grid.resolution" in err and "500000 x 500000" in err
