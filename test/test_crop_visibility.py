"""The crop to the continue set is visible: the node's log line, ``/diagnostics`` (and so
``reach-ros status``), ``reach-ros info`` and ``reach-ros compute`` say how many cells a solve
works on, not only how many the grid has, and which engine computed the table."""

from __future__ import annotations

import re
import threading

import pytest

from reach_ros.cli import main as cli_main
from reach_ros.core.solvers.crop import crop_summary, describe_crop
from reach_ros.experiments.bench_maps import bordered_map, map_config
from reach_ros.model import build_model, describe_problem_crop, problem_crop, solve
from reach_ros.ros.worker import Worker

PROBLEM = "reach_avoid_max"


@pytest.fixture(scope="module")
def cropped():
    """A 120 x 120 map of which a 36 x 36 room is known: the solve's box is a small part."""
    occupancy = bordered_map(120, 36)
    cfg = map_config(occupancy, "swept", horizon=6, **{"kernel.samples": 200})
    model = build_model(cfg, occupancy)
    return cfg, occupancy, model, solve(model, PROBLEM)


def _box_cells(model) -> int:
    box = problem_crop(model, PROBLEM)
    assert box is not None
    return box.grid.n_cells


def test_crop_summary_names_the_cells_solved_and_the_grid(cropped):
    _, _, model, table = cropped
    solved = _box_cells(model)
    text = crop_summary(table.metadata)
    assert text.startswith(f"{solved:,} of 14,400 cells (")
    assert text == describe_problem_crop(model, PROBLEM)
    assert describe_crop((120, 120)) == "the whole grid (14,400 cells)"


def test_info_says_the_crop_and_the_engine(cropped, tmp_path, capsys):
    _, _, model, table = cropped
    path = table.save(tmp_path / "t.npz")
    assert cli_main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"solved on    {_box_cells(model):,} of 14,400 cells" in out
    assert re.search(r"engine       memory \(compute\.engine rule: auto: .*\)", out)


def test_node_worker_logs_the_cells_it_solves_on(cropped):
    cfg, occupancy, model, _ = cropped
    lines: list[str] = []
    ready = threading.Event()
    worker = Worker(None, lambda snap: ready.set(), lambda job, why: ready.set(), lines.append)
    try:
        worker.request(cfg.replace(problems=[PROBLEM]), occupancy, "test", use_cache=False)
        assert ready.wait(120)
    finally:
        worker.stop()
    computing = next(line for line in lines if f"computing {PROBLEM}" in line)
    assert f"on {_box_cells(model):,} of 14,400 cells" in computing
    assert "memory engine: auto:" in computing
