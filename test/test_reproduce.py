"""``reach-ros reproduce --quick``: outputs and the qualitative findings of the paper's example.

Schmid & Lygeros (section 5) report value maps, the two-norm distance of coarser grids and of
RBF approximations to Grid100 over 20 steps, and 20-step timings. The quick reproduction runs
once per module (well under a minute); the tests check the shape of what it writes and the
findings documented in docs/paper_reproduction.md. Where our numbers disagree with the paper
(finer grids are *not* uniformly closer to Grid100 here, see the document), the test pins our
finding.
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from reach_ros.cli import main
from reach_ros.cli import reproduce as cli
from reach_ros.config import load_params_file
from reach_ros.core.grid import Grid
from reach_ros.core.tables import ValueTable
from reach_ros.experiments.common import cold_and_warm
from reach_ros.experiments.reproduce import (
    PAPER_SECONDS,
    ErrorCurves,
    MethodTiming,
    RbfSampling,
    ReproSettings,
    compute_findings,
    paper_params_file,
    rbf_config,
    run_reproduction,
    snapped_walls,
    two_norm_errors,
)


@pytest.fixture(scope="module")
def quick_result():
    """The quick reproduction, computed once for the module, without the fresh-process
    timings (six Python processes that re-solve every method; the measurement itself is
    pinned by ``test_cold_and_warm_times_a_build_and_two_solves_in_a_fresh_process``)."""
    return run_reproduction(replace(ReproSettings.quick_settings(), cold_timing=False))


@pytest.fixture(scope="module")
def quick(quick_result, tmp_path_factory):
    """``reach-ros reproduce --quick`` on the cached result: (out dir, summary, exit code)."""
    out = tmp_path_factory.mktemp("reproduce")
    mp = pytest.MonkeyPatch()
    mp.setattr(cli, "run_reproduction", lambda settings, log: quick_result)
    try:
        rc = main(["reproduce", "--quick", "--out", str(out)])
    finally:
        mp.undo()
    summary = json.loads((out / "summary.json").read_text())
    return out, summary, rc


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# -- the quick run ------------------------------------------------------------------------


@pytest.mark.slow
def test_quick_run_writes_every_output(quick):
    out, summary, rc = quick
    assert rc == 0
    for name in ("value_maps.npz", "errors.csv", "errors_aligned_walls.csv", "timings.csv",
                 "summary.json", "report.md"):
        assert (out / name).is_file(), name
    assert summary["settings"]["quick"] is True


@pytest.mark.slow
def test_quick_run_draws_the_figures(quick):
    out, summary, _ = quick
    if not summary["figures"]:
        pytest.skip("matplotlib is not installed (pip install 'reach_ros[plot]')")
    for name in ("value_maps.png", "errors.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) < 300_000


@pytest.mark.slow
def test_value_maps_have_the_paper_layout(quick):
    out, summary, _ = quick
    settings = summary["settings"]
    with np.load(out / "value_maps.npz") as vm:
        steps = list(vm["steps"])
        assert steps == [h for h in settings["map_steps"] if h <= settings["map_horizon"]]
        titles = list(vm["titles"])
        assert titles[0].startswith("discretisation") and titles[1].startswith("RBF")
        grid_row, rbf_row = vm["row0"], vm["row1"]
    assert grid_row.shape == rbf_row.shape == (len(steps), 50, 50)
    for row in (grid_row, rbf_row):
        assert row.min() >= 0.0 and row.max() <= 1.0
    # the reach-avoid value grows with the steps to go, and the target is worth 1 throughout
    cfg = load_params_file(paper_params_file()).with_paper_semantics()
    from reach_ros.model import build_model

    target = build_model(cfg).target_mask
    assert np.all(grid_row[:, target] == 1.0)
    assert np.all(np.diff(grid_row.mean(axis=(1, 2))) > 0)
    assert rbf_row[-1].mean() > rbf_row[0].mean()


@pytest.mark.slow
def test_error_figure_shape_and_findings(quick):
    out, summary, _ = quick
    rows = _csv(out / "errors.csv")
    h = summary["settings"]["error_horizon"]
    names = ["Grid25", "Grid50", "Grid75"] + [f"RBF{n}" for n in summary["settings"]["rbf_centres"]]
    assert [int(r["steps_to_go"]) for r in rows] == list(range(h + 1))
    assert list(rows[0])[1:] == names
    err = {n: np.array([float(r[n]) for r in rows]) for n in names}
    assert summary["errors"]["n_points"] == 100 * 100
    # at N - k = 0 every grid holds the target's indicator exactly (it is aligned to all cells)
    for n in ("Grid25", "Grid50", "Grid75"):
        assert err[n][0] == 0.0
    # errors grow with N - k (the paper's figure) over the first ten steps
    for n in names:
        assert err[n][-1] > err[n][1], n
    f = summary["findings"]
    assert all(f["errors_grow"].values())
    # our finding (differs from the paper): Grid50 nests in Grid100 and is the closest grid;
    # Grid75 (2/3 m cells, 3 m = 4.5 cells) is farther than Grid50; Grid25 loses two walls
    assert f["finer_grids_closer"] is False
    assert f["best_grid"] == "Grid50"
    assert np.all(err["Grid50"][1:] < err["Grid75"][1:])
    assert np.all(err["Grid75"][1:] < err["Grid25"][1:])
    # with the walls snapped to the 2 m lattice, the order by density is the same
    aligned = {n: np.array(v) for n, v in summary["aligned_errors"].items()}
    assert np.all(aligned["Grid50"][1:] < aligned["Grid75"][1:])
    assert np.all(aligned["Grid75"][1:] < aligned["Grid25"][1:])
    # more centres help the RBFs, but every RBF is farther from Grid100 than Grid50
    assert f["rbf_density_helps"] is True
    for n in names[3:]:
        assert np.all(err[n][1:] > err["Grid50"][1:]), n
    # the paper's "gridding is less sensitive to the density than RBFs": holds for the spread
    # (max - min) of the mean errors, not for their ratio (Grid50 is nearly exact)
    assert f["grid_less_sensitive"] is True
    assert f["grid_spread"] < f["rbf_spread"]
    assert f["grid_ratio"] > f["rbf_ratio"]
    means = f["mean_errors"]
    assert f["grid_spread"] == pytest.approx(
        max(means[n] for n in names[:3]) - min(means[n] for n in names[:3]))


@pytest.mark.slow
def test_timing_table_lists_every_method_next_to_the_paper(quick):
    out, summary, _ = quick
    rows = {r["method"]: r for r in _csv(out / "timings.csv")}
    timings = {t["name"]: t for t in summary["timings"]}
    expected = ["Grid25", "Grid50", "Grid75", "Grid100"] + [
        f"RBF{n}" for n in summary["settings"]["rbf_centres"]]
    assert list(rows) == expected
    for name, row in rows.items():
        assert float(row["total_s"]) > 0
        assert int(row["steps"]) == summary["settings"]["error_horizon"]
        if name in PAPER_SECONDS:
            assert float(row["paper_reported_s"]) == PAPER_SECONDS[name]
            exact = timings[name]
            ours = exact["paper_path_seconds"] or exact["total_seconds"]
            assert exact["like_for_like_seconds"] == ours
            assert exact["ratio"] == pytest.approx(PAPER_SECONDS[name] / ours)
            assert float(row["paper_over_ours"]) == pytest.approx(exact["ratio"], rel=5e-3)
            assert exact["ratio_configured"] == pytest.approx(
                PAPER_SECONDS[name] / exact["total_seconds"])
        else:
            assert row["paper_reported_s"] == "" and row["paper_over_ours"] == ""
            assert row["paper_over_ours_configured"] == ""


@pytest.mark.slow
def test_storm_section_agrees_or_says_why_it_was_skipped(quick):
    out, summary, _ = quick
    if summary["storm_skipped"]:
        assert "reach_ros[bench]" in summary["storm_skipped"]
        pytest.skip(f"Storm was not run: {summary['storm_skipped']}")
    rows = _csv(out / "storm.csv")
    assert {r["grid"] for r in rows} == {"Grid25", "Grid50"}
    assert len(rows) == 2 * 6
    for r in rows:
        assert float(r["max_abs_diff"]) < 1e-12 and float(r["max_abs_diff_csr"]) < 1e-12
    phases = _csv(out / "storm_phases.csv")
    assert [int(p["states"]) for p in phases] == [25 * 25 + 1, 50 * 50 + 1]
    assert [int(p["choices"]) for p in phases] == [25 * 25 * 18 + 1, 50 * 50 * 18 + 1]


# -- the building blocks ------------------------------------------------------------------


def _table(values: np.ndarray, grid: Grid) -> ValueTable:
    n = values.shape[0] - 1
    shape = values.shape[1:]
    return ValueTable(values, np.full((n, *shape), -1), np.zeros((1, 1)), np.ones(shape, bool),
                      np.zeros(shape, bool), {"grid": grid.to_dict()})


def test_two_norm_errors_look_up_coarse_cells_at_the_reference_centres():
    ref_grid = Grid((0.0, 0.0), (1.0, 1.0), (4, 4))
    coarse_grid = Grid((0.0, 0.0), (2.0, 2.0), (2, 2))
    ref = np.zeros((3, 4, 4))
    ref[1] = 0.5
    ref[0, :2, :2] = 1.0  # rows 0-1 / columns 0-1 = the lower-left coarse cell
    coarse = np.zeros((3, 2, 2))
    coarse[1] = 0.25
    coarse[0, 0, 0] = 1.0
    errs = two_norm_errors(_table(coarse, coarse_grid), _table(ref, ref_grid), 2)
    # h = 0 is values[2] (both zero); h = 1 is values[1]: 16 points off by 0.25; h = 2 exact
    np.testing.assert_allclose(errs, [0.0, np.sqrt(16 * 0.25**2), 0.0])


def test_findings_follow_the_curves():
    h = np.arange(4)
    curves = ErrorCurves("Grid100", h, {
        "Grid25": np.array([0, 3.0, 4.0, 5.0]),
        "Grid50": np.array([0, 1.0, 1.5, 2.0]),
        "Grid75": np.array([0, 0.5, 0.4, 1.0]),
        "RBF5": np.array([0, 9.0, 10.0, 11.0]),
        "RBF20": np.array([0, 1.0, 1.1, 1.0]),
    }, 16)
    f = compute_findings(curves)
    assert f.finer_grids_closer is True
    assert f.errors_grow == {"Grid25": True, "Grid50": True, "Grid75": True, "RBF5": True,
                             "RBF20": False}
    assert f.errors_monotone["Grid50"] is True and f.errors_monotone["Grid75"] is False
    assert f.mean_errors["Grid25"] == pytest.approx(4.0)
    assert f.mean_errors["RBF20"] == pytest.approx(3.1 / 3)
    assert f.peak_step == {"Grid25": 3, "Grid50": 3, "Grid75": 3, "RBF5": 3, "RBF20": 2}
    assert f.grid_spread == pytest.approx(4.0 - 1.9 / 3)
    assert f.rbf_spread == pytest.approx(10.0 - 3.1 / 3)
    assert f.grid_ratio == pytest.approx(4.0 / (1.9 / 3))
    assert f.rbf_ratio == pytest.approx(10.0 / (3.1 / 3))
    assert f.grid_spread_last == pytest.approx(4.0) and f.rbf_spread_last == pytest.approx(10.0)
    assert f.grid_less_sensitive is True and f.rbf_density_helps is True
    assert (f.best_grid, f.best_rbf) == ("Grid75", "RBF20")
    curves.errors["RBF20"] = np.array([0, 20.0, 20.0, 20.0])
    f = compute_findings(curves)
    assert f.rbf_density_helps is False and f.best_rbf == "RBF5"
    curves.errors["Grid50"] = np.array([0, 0.2, 0.3, 0.9])
    assert compute_findings(curves).finer_grids_closer is False


def test_walls_snap_outwards_and_rbf_eps_scales_with_the_centres():
    cfg = load_params_file(paper_params_file())
    snapped = snapped_walls(cfg, 2.0)
    assert len(snapped) == len(cfg["obstacles.boxes"])
    for orig, new in zip(np.reshape(cfg["obstacles.boxes"], (-1, 4)), np.reshape(snapped, (-1, 4))):
        assert new[0] <= orig[0] and new[1] <= orig[1] and new[2] >= orig[2] and new[3] >= orig[3]
        assert np.allclose(np.mod(new, 2.0), 0.0)
        assert np.all(new[2:] - new[:2] - (orig[2:] - orig[:2]) < 4.0)
    rc = rbf_config(cfg, 10, 100, RbfSampling(states=5, inputs=2, noise_samples=3, seed=4))
    assert rc["rbf.centres"] == [10, 10] and rc["rbf.epsilon"] == pytest.approx(0.2)
    assert rc["grid.resolution"] == pytest.approx(0.5)
    assert (rc["rbf.states"], rc["rbf.inputs"], rc["rbf.noise_samples"], rc["rbf.seed"]) == (
        5, 2, 3, 4)
    # the paper's own setting: 15 x 15 centres, eps = 15 / 50
    assert rbf_config(cfg, 15, 50, RbfSampling())["rbf.epsilon"] == pytest.approx(0.3)


def test_timing_ratio_is_like_for_like():
    t = MethodTiming("Grid100", "grid", 100, 20, kernel_seconds=0.5, solve_seconds=0.5,
                     paper_seconds=90.0)
    assert t.ratio == pytest.approx(90.0)
    t.paper_path_kernel_seconds, t.paper_path_solve_seconds = 40.0, 5.0
    assert t.like_for_like_seconds == pytest.approx(45.0) and t.ratio == pytest.approx(2.0)
    assert MethodTiming("Grid50", "grid", 50, 20, 1.0, 1.0).ratio is None


def test_quick_settings_are_a_reduction_of_the_full_ones():
    full, quick = ReproSettings.full(), ReproSettings.quick_settings()
    assert full.map_steps == (3, 20, 30, 40, 100) and full.map_horizon == 100
    assert full.rbf_centres == (5, 10, 15, 20) and full.grid_cells == (25, 50, 75)
    assert full.storm_cells == (50, 100) and full.storm_horizon == 100
    assert (full.map_rbf_sampling.states, full.map_rbf_sampling.inputs,
            full.map_rbf_sampling.noise_samples) == (800, 30, 15)
    assert quick.quick and quick.rbf_sampling.states < full.rbf_sampling.states
    assert quick.error_horizon < full.error_horizon


@pytest.mark.slow
def test_without_matplotlib_the_data_is_written_and_the_install_command_named(
    quick_result, tmp_path, monkeypatch, capsys
):
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes `import matplotlib` fail
    monkeypatch.setattr(cli, "run_reproduction", lambda settings, log: quick_result)
    assert main(["reproduce", "--quick", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "pip install 'reach_ros[plot]'" in err and "matplotlib==3.11.2" in err
    assert (tmp_path / "errors.csv").is_file() and (tmp_path / "timings.csv").is_file()
    assert not (tmp_path / "value_maps.png").exists()
    assert json.loads((tmp_path / "summary.json").read_text())["figures"] is False


@pytest.mark.slow
def test_cold_and_warm_times_a_build_and_two_solves_in_a_fresh_process():
    out = cold_and_warm(paper_params_file(), {"grid.resolution": 2.0}, "reach_avoid_max", 5,
                        "dp")
    assert out["cold_s"] == pytest.approx(out["kernel_s"] + out["first_solve_s"])
    assert out["kernel_s"] > 0 and out["first_solve_s"] > 0 and out["warm_s"] > 0
