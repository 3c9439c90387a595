"""The gridded MDP exported to Storm (stormpy) gives the same values as our DP.

Schmid & Lygeros's gridding (section 4.1) turns the system into a finite MDP; Storm checks the
bounded reach-avoid / reach / invariance properties on that MDP independently of our DP. The
export's structure is tested without stormpy; the agreement tests need stormpy (the 'bench'
extra) and are skipped with the install command when it is missing.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from reach_ros.config import load_params_file
from reach_ros.core.grid import Grid
from reach_ros.core.kernels import monte_carlo_kernel
from reach_ros.core.problems import PROBLEMS
from reach_ros.core.regions import Box
from reach_ros.core.systems import double_integrator
from reach_ros.experiments.common import paper_params_file
from reach_ros.experiments.storm import (
    STORM_INSTALL_HINT,
    StormUnavailable,
    import_stormpy,
    mdp_matrix,
    property_for,
    state_labels,
)
from reach_ros.model import build_model


def _have_stormpy() -> bool:
    try:
        import_stormpy()
    except StormUnavailable:
        return False
    return True


HAVE_STORMPY = _have_stormpy()
SKIP_REASON = "stormpy is not installed: pip install 'reach_ros[bench]' (stormpy==2.0.0)"


def needs_storm(test):
    """Mark a test as a Storm cross-check, skipped (with the install command) without stormpy."""
    return pytest.mark.storm(pytest.mark.skipif(not HAVE_STORMPY, reason=SKIP_REASON)(test))


@pytest.fixture(scope="module")
def room25():
    """The paper's room on 2 m cells (Grid25): 625 cells, 18 headings."""
    cfg = load_params_file(paper_params_file()).replace(**{"grid.resolution": 2.0})
    return build_model(cfg)


@pytest.fixture(scope="module")
def integrator():
    """A non-translation-invariant system with a per-cell Monte Carlo kernel (SparseKernel)."""
    system = double_integrator(dt=0.5, noise_std=0.3)
    grid = Grid((-4.0, -2.0), (0.4, 0.25), (20, 16))
    kernel = monte_carlo_kernel(system, grid, samples=200, seed=3)
    safe = Box((-3.5, -1.5), (3.5, 1.5)).mask(grid)
    target = Box((1.0, -0.5), (2.5, 0.5)).mask(grid)
    return kernel, safe, target


def test_matrix_is_row_grouped_stochastic_and_matches_the_kernel(room25):
    kernel = room25.kernel
    n, m = kernel.grid.n_cells, kernel.n_actions
    P, starts = mdp_matrix(kernel)
    assert P.shape == (n * m + 1, n + 1)
    np.testing.assert_array_equal(starts, np.append(np.arange(n) * m, n * m))
    np.testing.assert_allclose(np.asarray(P.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert np.all(P.data > 0)
    # sorted columns inside every row (Storm's builder requires it)
    for r in range(0, P.shape[0], 97):
        cols = P.indices[P.indptr[r]:P.indptr[r + 1]]
        assert np.all(np.diff(cols) > 0)
    # row c*m + a is cell c under action a; the sink column holds the lost mass
    dense = P.toarray()
    for a in (0, 5, m - 1):
        ka = kernel.matrices()[a].toarray()
        np.testing.assert_array_equal(dense[a:n * m:m, :n], ka)
        np.testing.assert_allclose(dense[a:n * m:m, n], 1.0 - ka.sum(axis=1), atol=1e-12)
    # the sink is absorbing, and edge cells do lose mass to it
    np.testing.assert_array_equal(dense[-1], np.eye(n + 1)[n])
    assert dense[:-1, n].max() > 0.1


def test_labels_put_the_sink_in_unsafe_only():
    safe = np.array([[True, False], [True, True]])
    target = np.array([[False, False], [True, False]])
    lab = state_labels(safe, target)
    np.testing.assert_array_equal(lab["safe"], [True, False, True, True, False])
    np.testing.assert_array_equal(lab["target"], [False, False, True, False, False])
    np.testing.assert_array_equal(lab["unsafe"], [False, True, False, False, True])
    assert lab["init"].all()
    with pytest.raises(ValueError):
        state_labels(safe, target[:1])


def test_properties_count_steps_and_invariance_uses_the_dual():
    assert property_for("reach_avoid_max", 100) == ('Pmax=? [ "safe" U<=100 "target" ]', False)
    assert property_for("reach_avoid_min", 7) == ('Pmin=? [ "safe" U<=7 "target" ]', False)
    assert property_for("reach_max", 3) == ('Pmax=? [ F<=3 "target" ]', False)
    assert property_for("reach_min", 3) == ('Pmin=? [ F<=3 "target" ]', False)
    # no bounded G in stormpy 2.0's parser: 1 - P[F<=b unsafe] with the opposite direction
    assert property_for("invariance_max", 5) == ('Pmin=? [ F<=5 "unsafe" ]', True)
    assert property_for("invariance_min", 5) == ('Pmax=? [ F<=5 "unsafe" ]', True)
    with pytest.raises(ValueError):
        property_for("reach_max", -1)
    with pytest.raises(ValueError):
        property_for("reach_maximal", 1)


def test_missing_stormpy_names_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "stormpy", None)  # makes `import stormpy` fail
    with pytest.raises(StormUnavailable) as info:
        import_stormpy()
    assert "pip install 'reach_ros[bench]'" in str(info.value)
    assert "stormpy==2.0.0" in STORM_INSTALL_HINT


@needs_storm
def test_storm_agrees_with_dp_on_the_paper_room(room25):
    from reach_ros.experiments.storm import compare_with_storm

    comp = compare_with_storm(room25.kernel, room25.safe_mask, room25.target_mask, 30,
                              PROBLEMS, check_horizons=(0, 1, 7, 30))
    assert [c.problem for c in comp.checks] == list(PROBLEMS)
    for c in comp.checks:
        assert max(c.max_abs_diff) < 1e-12, (c.problem, c.max_abs_diff)
        assert max(c.max_abs_diff_csr) < 1e-12, (c.problem, c.max_abs_diff_csr)
    assert comp.n_transitions == mdp_matrix(room25.kernel)[0].nnz
    assert set(comp.export_seconds) == {"expand", "arrays", "matrix", "model"}


@needs_storm
def test_storm_agrees_on_a_monte_carlo_kernel_of_another_system(integrator):
    from reach_ros.experiments.storm import compare_with_storm

    kernel, safe, target = integrator
    comp = compare_with_storm(kernel, safe, target, 15, PROBLEMS, check_horizons=(1, 15))
    assert comp.worst < 1e-12


@needs_storm
def test_the_check_distinguishes_the_problems(room25):
    """Storm's max and min values differ from each other (so agreement is informative)."""
    from reach_ros.core.solvers.dp import solve_dp
    from reach_ros.experiments.storm import build_storm_mdp, storm_values

    model = build_storm_mdp(room25.kernel, room25.safe_mask, room25.target_mask)
    assert model.n_cells == room25.grid.n_cells and model.n_actions == 18
    inv_max, _ = storm_values(model, "invariance_max", 10)
    inv_min, _ = storm_values(model, "invariance_min", 10)
    ra_max, _ = storm_values(model, "reach_avoid_max", 10)
    ours_min = solve_dp(room25.instance("invariance_min", 10))
    assert np.max(inv_max - inv_min) > 0.1
    assert np.max(np.abs(inv_max - ours_min.values_at(10))) > 0.1
    assert np.all(inv_min >= -1e-15) and np.all(inv_max <= 1 + 1e-15)
    assert np.all(ra_max[room25.target_mask] == 1.0)
    assert np.all(ra_max[~room25.safe_mask & ~room25.target_mask] == 0.0)
