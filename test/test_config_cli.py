"""Parameters files and the reach-ros CLI: good files compute, bad files name the field."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from reach_ros.cli import main
from reach_ros.config import ConfigError, load_params_file, validate
from reach_ros.core.tables import ValueTable
from reach_ros.model import build_model


def write(tmp_path, body: str, name: str = "params.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


def test_paper_room_file_describes_the_papers_example(repo_root):
    cfg = load_params_file(repo_root / "config" / "paper_room.yaml")
    model = build_model(cfg)
    assert model.grid.counts == (50, 50) and model.grid.resolution == (1.0, 1.0)
    assert model.system.n_actions == 18 and model.system.step_length == 3.0
    np.testing.assert_allclose(model.system.heading_noise_std, np.pi / 5)
    assert cfg["kernel.samples"] == 1000 and cfg["horizon"] == 100
    # three interior walls, target in the top-left corner; the paper's point robot
    bare = build_model(cfg.replace(**{"robot.radius": 0.0, "safety.path": "landing"}))
    assert 0 < (~bare.safe_mask).sum() < 0.1 * bare.grid.n_cells
    rows, cols = np.nonzero(bare.target_mask)
    assert rows.min() >= 40 and cols.max() < 10
    # the served robot is a 0.5 m disc whose motion is checked: every wall is three cells
    # thick, the outer ring of cells is unsafe, and the target is cut to the safe set
    assert cfg["safety.path"] == "swept" and cfg["robot.radius"] == 0.5
    assert not model.safe_mask[:, 0].any() and not model.safe_mask[0, :].any()
    assert not model.safe_mask[33:36, 1:30].any() and model.safe_mask[32, 1:31].all()
    assert np.array_equal(model.target_mask, bare.target_mask & model.safe_mask)


@pytest.mark.parametrize(
    ("body", "field", "expected"),
    [
        ("grid:\n  resolution: -1.0\n", "grid.resolution", "a number in"),
        ("grid:\n  resolution: fine\n", "grid.resolution", "a number"),
        ("horizon: 2.5\n", "horizon", "an integer"),
        ("problems: [reach_everything]\n", "problems", "a list of strings in"),
        ("obstacles:\n  boxes: [1.0, 2.0, 3.0]\n", "obstacles.boxes", "multiple of 4"),
        ("target:\n  polygons: ['0 0; 1 1']\n", "target.polygons", "at least 3 vertices"),
        ("grid:\n  resolutoin: 1.0\n", "grid.resolutoin", "one of the declared parameters"),
        ("default_horizon: 200\n", "default_horizon", "at most horizon"),
        ("kernel:\n  method: magic\n", "kernel.method", "auto, stencil"),
    ],
)
def test_bad_parameter_files_name_the_file_the_field_and_the_expectation(
    tmp_path, body, field, expected
):
    params = "reach_node:\n  ros__parameters:\n" + textwrap.indent(body, "    ")
    path = write(tmp_path, params)
    with pytest.raises(ConfigError) as err:
        load_params_file(path)
    msg = str(err.value)
    assert str(path) in msg and f"'{field}'" in msg and expected in msg


def test_broken_yaml_and_missing_sections_are_reported(tmp_path):
    with pytest.raises(ConfigError, match="valid YAML"):
        load_params_file(write(tmp_path, "reach_node: [unclosed\n"))
    with pytest.raises(ConfigError, match="reach_node"):
        load_params_file(write(tmp_path, "other_node:\n  ros__parameters: {}\n"))
    with pytest.raises(ConfigError, match="readable"):
        load_params_file(tmp_path / "nope.yaml")


def test_integers_are_accepted_where_numbers_are_expected():
    cfg = validate({"grid.resolution": 2, "threshold": 1})
    assert cfg["grid.resolution"] == 2.0 and isinstance(cfg["threshold"], float)


def test_cli_compute_prints_a_summary_and_writes_a_table(repo_root, tmp_path, capsys):
    out = tmp_path / "table.npz"
    rc = main(["compute", str(repo_root / "config" / "paper_room.yaml"), "--problem",
               "reach_avoid_max", "--horizon", "15", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "50 x 50 cells" in text and ">= 0.9:" in text and "kernel" in text
    table = ValueTable.load(out)
    assert table.horizon == 15 and table.problem == "reach_avoid_max"
    assert main(["info", str(out)]) == 0
    assert "reach_avoid_max" in capsys.readouterr().out


@pytest.mark.slow
def test_cli_info_describes_a_chunked_table_and_names_a_corrupt_chunk(tmp_path, capsys):
    from reach_ros.core.chunked import write_chunked
    from reach_ros.experiments.common import paper_config
    from reach_ros.model import solve

    model = build_model(paper_config().replace(**{
        "grid.resolution": 2.0, "horizon": 8, "default_horizon": 8, "kernel.samples": 200}))
    table = solve(model, "reach_avoid_max")
    path = write_chunked(table, tmp_path / "t.zarr", chunk=8)
    assert main(["info", str(path), "--verify"]) == 0
    text = capsys.readouterr().out
    assert "reach_avoid_max" in text and "chunked, chunk 8 cells" in text
    assert "every chunk verified" in text
    summary = table.summary()
    assert f"{summary['frac_safe_V0_ge_0.9']:.3f}" in text
    # one flipped byte in a late chunk: the summary (V_0 only) reads fine, --verify does not
    victim = sorted(f for f in (path / "policy").rglob("*") if f.is_file() and "c" in f.parts)[-1]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    assert main(["info", str(path)]) == 0
    capsys.readouterr()
    assert main(["info", str(path), "--verify"]) == 2
    assert "policy" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_error_exits_non_zero_naming_the_field(tmp_path):
    path = write(tmp_path, "reach_node:\n  ros__parameters:\n    horizon: -3\n")
    proc = subprocess.run([sys.executable, "-m", "reach_ros.cli", "compute", str(path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert str(path) in proc.stderr and "'horizon'" in proc.stderr
