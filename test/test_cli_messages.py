"""What the command line tells its user: a compute ETA from the recent rate (not inflated by
the first step's warm-up), the reproduction's findings in words, and a joint LP that is too
big refused with what would fit."""

from __future__ import annotations

import io
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from reach_ros.cli import main as cli_main
from reach_ros.cli.progress import StderrProgress
from reach_ros.cli.reproduce import finer_grids_finding, format_console
from reach_ros.experiments.reproduce import ErrorCurves, compute_findings

REPO = Path(__file__).resolve().parents[1]


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _etas(text: str) -> list[str]:
    return re.findall(r"eta ([^\n]+)", text)


def test_eta_follows_the_recent_rate_not_the_warm_up():
    clock, out = _Clock(), io.StringIO()
    progress = StderrProgress("p", interval=0.0, stream=out, clock=clock)
    clock.now = 14.0  # the first step compiles loops
    progress(1, 100)
    for done in range(2, 51):
        clock.now += 0.1
        progress(done, 100)
    etas = _etas(out.getvalue())
    assert etas[0] == "unknown"
    assert float(etas[-1].split()[0]) == pytest.approx(50 * 0.1, abs=0.05)


def test_eta_catches_up_with_a_slowdown():
    clock, out = _Clock(), io.StringIO()
    progress = StderrProgress("p", interval=0.0, stream=out, clock=clock)
    for done in range(1, 41):
        clock.now += 0.01 if done <= 20 else 1.0
        progress(done, 60)
    assert float(_etas(out.getvalue())[-1].split()[0]) == pytest.approx(20.0, rel=0.01)


def _curves(grid50: list[float]) -> ErrorCurves:
    return ErrorCurves("Grid100", np.arange(4), {
        "Grid25": np.array([0, 3.0, 4.0, 5.0]),
        "Grid50": np.array([0.0, *grid50]),
        "RBF5": np.array([0, 9.0, 10.0, 11.0]),
        "RBF20": np.array([0, 1.0, 1.1, 1.0]),
    }, 16)


def test_reproduce_says_what_finer_grids_closer_compares_and_where_it_fails():
    bad = _curves([1.0, 4.5, 2.0])
    line = finer_grids_finding(bad, compute_findings(bad).finer_grids_closer)
    assert "finer grids closer to Grid100" in line and "two-norm distance" in line
    assert "no: Grid50 is 4.5 from Grid100 at N - k = 2, Grid25 4" in line
    good = _curves([1.0, 1.5, 2.0])
    assert finer_grids_finding(good, compute_findings(good).finer_grids_closer).endswith(
        "yes (Grid50 < Grid25 at every step)")


def test_reproduce_console_has_no_bare_booleans():
    curves = _curves([1.0, 4.5, 2.0])
    result = SimpleNamespace(settings=SimpleNamespace(quick=True), seconds=1.0, errors=curves,
                             findings=compute_findings(curves), timings=[], storm=[])
    text = format_console(result)
    assert "closer False" not in text and "RBFs False" not in text and "True" not in text
    assert "gridding less sensitive to the density than RBFs (the paper's claim): yes" in text


def test_a_joint_lp_over_the_limit_says_which_horizon_fits(capsys):
    from reach_ros.config import load_params_file
    from reach_ros.core.problems import Problem
    from reach_ros.core.solvers.lp import estimate_joint_size
    from reach_ros.model import build_model

    params = str(REPO / "config" / "paper_room.yaml")
    assert cli_main(["compute", params, "--method", "lp-joint"]) == 2
    err = capsys.readouterr().err
    assert "over lp.max_nonzeros = 60,000,000" in err
    fits = int(re.search(r"a horizon of at most (\d+) steps fits \(--horizon \1", err)[1])
    needed = int(re.search(r"raise lp.max_nonzeros to at least ([\d,]+)", err)[1]
                 .replace(",", ""))
    model = build_model(load_params_file(params))
    size = estimate_joint_size(model.instance(Problem("reach_avoid_max"), fits))
    assert 1 <= fits < 100 and size["nonzeros"] <= 60_000_000 < needed
