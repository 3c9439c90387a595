"""``compute.engine: auto`` picks the blocked DP where it was measured faster and smaller
(docs/benchmarks.md, "The default engine"), only where the blocked DP applies, and says which
engine it chose and why: in the node's log (test_crop_visibility), on the command line and in
the table's metadata."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from reach_ros.cli import main as cli_main
from reach_ros.config import load_params_file
from reach_ros.limits import (
    BLOCKED_FROM_BYTES,
    choose_engine,
    configured_decision,
    engine_decision,
    in_memory_bytes,
)
from reach_ros.model import build_model, solve

REPO = Path(__file__).resolve().parents[1]
PLENTY = 512 * 2**30  # more memory than any case here needs: the choice is by speed and size


def test_auto_picks_the_blocked_dp_for_a_large_site_whatever_the_memory():
    # the site: 3162 x 3162 cells at 0.5 m, N = 100, 18 headings (14 GB in memory)
    assert choose_engine("auto", 3162 * 3162, 100, 18, memory=PLENTY) == "blocked"
    engine, why = engine_decision("auto", 3162 * 3162, 100, 18, memory=PLENTY)
    assert why.startswith("auto: the in-memory DP would hold 13.4 GiB (9,998,244 cells, N = 100)")
    assert "faster and smaller" in why


def test_auto_keeps_small_tables_in_memory():
    assert choose_engine("auto", 100_000, 100, 18, memory=PLENTY) == "memory"
    assert choose_engine("auto", 400_000, 50, 18, memory=PLENTY) == "memory"
    engine, why = engine_decision("auto", 2500, 100, 18, memory=PLENTY)
    assert engine == "memory" and "as fast" in why


def test_the_crossover_is_at_the_measured_estimate():
    cells = 1_000_000
    below = next(n for n in range(200, 0, -1) if in_memory_bytes(cells, n, 18)
                 < BLOCKED_FROM_BYTES)
    assert choose_engine("auto", cells, below, 18, memory=PLENTY) == "memory"
    assert choose_engine("auto", cells, below + 1, 18, memory=PLENTY) == "blocked"


def test_auto_falls_back_to_blocked_when_memory_is_short():
    engine, why = engine_decision("auto", 100_000, 100, 18, memory=2**27)
    assert engine == "blocked" and "more than half the" in why


def test_an_explicit_engine_is_kept():
    assert engine_decision("memory", 10**8, 100, 18, memory=PLENTY) == (
        "memory", "compute.engine is memory")
    with pytest.raises(ValueError, match="compute.engine"):
        choose_engine("gpu", 10, 1, 1)


def _paper(**changes):
    return load_params_file(REPO / "config" / "paper_room.yaml").replace(**changes)


@pytest.mark.parametrize(("changes", "reason"), [
    ({"system.type": "double_integrator"}, "needs a stencil kernel"),
    ({"kernel.method": "monte_carlo"}, "needs a stencil kernel"),
    ({"bounds.mode": "lower"}, "sound bounds"),
    ({"method": "lp"}, "no blocked form"),
])
def test_auto_keeps_what_the_blocked_dp_cannot_compute_in_memory(changes, reason):
    engine, why = configured_decision(_paper(**changes), 10**7, memory=PLENTY)
    assert engine == "memory" and reason in why


def test_heading_tables_stay_in_memory():
    cfg = load_params_file(REPO / "config" / "unicycle_room.yaml")
    assert configured_decision(cfg, 10**8, memory=PLENTY)[0] == "memory"


def test_the_table_metadata_says_the_engine_and_the_rule():
    cfg = _paper(**{"grid.resolution": 5.0, "horizon": 4, "default_horizon": 4})
    table = solve(build_model(cfg), "reach_avoid_max")
    assert table.metadata["engine"] == "memory"
    assert table.metadata["engine_rule"].startswith("auto: the in-memory DP would hold ")


def _params_file(tmp_path: Path, **changes) -> Path:
    doc = yaml.safe_load((REPO / "config" / "paper_room.yaml").read_text())
    ros = doc["/**"]["ros__parameters"]
    ros["grid"]["resolution"] = 5.0
    ros["horizon"] = ros["default_horizon"] = 4
    ros["compute"] = changes
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.slow
def test_compute_without_out_runs_the_rules_engine_and_says_so(tmp_path, capsys,
                                                               monkeypatch):
    monkeypatch.chdir(tmp_path)
    params = _params_file(tmp_path, engine="blocked")
    assert cli_main(["compute", str(params)]) == 0
    captured = capsys.readouterr()
    assert "reach-ros: engine blocked: compute.engine is blocked" in captured.err
    assert "engine       blocked (compute.engine rule: compute.engine is blocked)" in \
        captured.out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.yaml"]  # the scratch is gone


def test_compute_to_npz_where_the_rule_says_blocked_notes_it(tmp_path, capsys):
    params = _params_file(tmp_path, engine="blocked")
    assert cli_main(["compute", str(params), "--out", str(tmp_path / "t.npz")]) == 0
    captured = capsys.readouterr()
    assert "compute.engine chooses the blocked DP here" in captured.err
    assert "engine       memory" in captured.out and (tmp_path / "t.npz").is_file()


def _worker_log(cache, cfg) -> list[str]:
    import threading

    from reach_ros.ros.worker import Worker

    lines: list[str] = []
    done = threading.Event()
    worker = Worker(cache, lambda snap: done.set(), lambda job, why: (lines.append(why),
                                                                     done.set()), lines.append)
    try:
        worker.request(cfg, None, "test", use_cache=False)
        assert done.wait(120)
    finally:
        worker.stop()
    return lines


def test_the_node_runs_the_blocked_dp_where_auto_chooses_it_and_says_why(tmp_path, monkeypatch):
    from reach_ros.cache import TableCache

    monkeypatch.setattr("reach_ros.limits.BLOCKED_FROM_BYTES", 0)  # every site is "large"
    cfg = _paper(**{"grid.resolution": 5.0, "horizon": 4, "default_horizon": 4,
                    "problems": ["reach_avoid_max"]})
    lines = _worker_log(TableCache(tmp_path / "cache", log=lambda m: None), cfg)
    assert any("blocked engine: auto: the in-memory DP would hold" in ln for ln in lines), lines
    assert list((tmp_path / "cache").glob("reach_avoid_max-*.zarr"))
    # without a cache there is nowhere to write a chunked table: in memory, and the log says so
    lines = _worker_log(None, cfg)
    assert any("memory engine: auto: the blocked DP needs the table cache" in ln
               for ln in lines), lines


def test_compute_to_zarr_says_the_suffix_chose_the_blocked_dp(tmp_path, capsys):
    params = _params_file(tmp_path, engine="auto")
    assert cli_main(["compute", str(params), "--out", str(tmp_path / "t.zarr")]) == 0
    err = capsys.readouterr().err
    assert "engine blocked, for the chunked table --out asks for (compute.engine alone would " \
        "choose memory: auto: " in err
