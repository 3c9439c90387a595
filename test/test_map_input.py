"""Map input: the map loader refuses every malformed value with a message naming the file and
the field, inflation is exact and its cost is checked before it runs, maps written by the
package read back as the same numbers, and a map defines the grid unless the user sets one."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from scipy.ndimage import binary_dilation

from reach_ros.config import ConfigError, flatten, load_params_file, validate
from reach_ros.core.grid import Grid
from reach_ros.core.regions import OccupancyRegion, inflation_work
from reach_ros.experiments.node_process import SMALL, write_params
from reach_ros.limits import SizeError, check_inflation
from reach_ros.mapio import (
    MapFormatError,
    OccupancyMap,
    float32_decimal,
    load_map_yaml,
    write_map_yaml,
)
from reach_ros.model import build_model, build_regions, environment_config

VALID_YAML = {
    "image": "room.pgm", "mode": "trinary", "resolution": 0.5, "origin": [-1.0, 2.0, 0.0],
    "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.25,
}


def _room(tmp_path, doc=None, pgm: bytes | None = None):
    """A 6 x 4 map_server map (P5, a wall column) under ``tmp_path``; the YAML's path."""
    if pgm is None:
        img = np.full((4, 6), 254, np.uint8)
        img[:, 3] = 0
        pgm = b"P5\n6 4\n255\n" + img.tobytes()
    (tmp_path / "room.pgm").write_bytes(pgm)
    path = tmp_path / "room.yaml"
    path.write_text(yaml.safe_dump(VALID_YAML if doc is None else doc, sort_keys=False))
    return path


# -- malformed values (issue 22, item 6) -------------------------------------------------------
@pytest.mark.parametrize("field, value", [
    ("origin", ["a", 0, 0]),
    ("origin", [0, 0, "x"]),
    ("origin", [math.nan, 0, 0]),
    ("origin", [0, math.inf, 0]),
    ("origin", [True, 0, 0]),
    ("resolution", math.inf),
    ("resolution", math.nan),
    ("resolution", "0.05"),
    ("negate", 2),
    ("negate", "yes"),
    ("occupied_thresh", math.nan),
    ("free_thresh", 1.5),
    ("free_thresh", 0.9),
    ("mode", 5),
    ("image", ["room.pgm"]),
])
def test_malformed_yaml_values_are_refused_naming_the_file_and_field(tmp_path, field, value):
    doc = {**VALID_YAML, field: value}
    path = _room(tmp_path, doc)
    with pytest.raises(MapFormatError) as err:
        load_map_yaml(path)
    assert str(path) in str(err.value) and f"'{field}'" in str(err.value)


def test_a_p2_pgm_with_a_word_among_its_pixels_is_refused(tmp_path):
    path = _room(tmp_path, pgm=b"P2\n2 2\n255\n0 254\nabc 254\n")
    with pytest.raises(MapFormatError, match=r"room\.yaml: field 'image': .*room\.pgm.*'abc'"):
        load_map_yaml(path)


def _mutations(rng: np.random.Generator, yaml_text: str, pgm: bytes):
    """(yaml text, pgm bytes) variants: fields replaced by odd values, bytes flipped, cut or
    inserted, PGM header tokens replaced."""
    odd = [None, "", "abc", -1, 0, 1, 2, 0.5, -0.5, 1e308, -1e308, ".nan", ".inf", "-.inf",
           True, [], [1], [0, 0], [0, 0, 0, 0], {"a": 1}, "room.pgm", "/nonexistent.pgm",
           "room.yaml", "x" * 300, "\u0661\u0660", "1_0"]
    doc = yaml.safe_load(yaml_text)
    for _ in range(150):  # one field replaced, or removed
        name = str(rng.choice(list(doc) + ["extra"]))
        variant = dict(doc)
        if rng.random() < 0.15:
            variant.pop(name, None)
        else:
            pick = odd[rng.integers(len(odd))]
            if isinstance(pick, str) and pick.startswith((".", "-.")):
                text = yaml.safe_dump(variant, sort_keys=False) + ""
                text = "\n".join(line for line in text.splitlines()
                                 if not line.startswith(f"{name}:"))
                yield f"{text}\n{name}: {pick}\n", pgm
                continue
            variant[name] = pick
        if rng.random() < 0.3:
            origin = [float(v) for v in doc["origin"]]
            origin[rng.integers(3)] = odd[rng.integers(len(odd))]
            variant["origin"] = origin
        yield yaml.safe_dump(variant, sort_keys=False), pgm
    for _ in range(150):  # the YAML's bytes damaged
        raw = bytearray(yaml_text.encode())
        for _ in range(rng.integers(1, 4)):
            i = rng.integers(len(raw))
            raw[i] = rng.integers(256)
        cut = rng.integers(len(raw) + 1) if rng.random() < 0.3 else len(raw)
        yield bytes(raw[:cut]).decode("latin-1"), pgm
    for _ in range(200):  # the PGM damaged
        raw = bytearray(pgm)
        kind = rng.integers(4)
        if kind == 0:
            raw = raw[: rng.integers(len(raw))]
        elif kind == 1:
            for _ in range(rng.integers(1, 6)):
                raw[rng.integers(len(raw))] = rng.integers(256)
        elif kind == 2:
            tokens = bytes(raw).split(b"\n", 3)
            tokens[rng.integers(1, 3)] = bytes(str(odd[rng.integers(len(odd))]), "utf-8")
            raw = bytearray(b"\n".join(tokens))
        else:
            ascii_pgm = b"P2\n6 4\n255\n" + b" ".join(str(v).encode() for v in pgm[11:])
            tokens = ascii_pgm.split()
            tokens[rng.integers(len(tokens))] = str(odd[rng.integers(len(odd))]).encode()
            raw = bytearray(b" ".join(tokens[:1]) + b"\n" + b" ".join(tokens[1:]))
        yield yaml_text, bytes(raw)


def test_fuzzed_map_files_load_or_raise_a_map_format_error_naming_the_file(tmp_path):
    """Hundreds of mutated map YAML / PGM pairs: each loads, or raises MapFormatError whose
    message names the YAML and a field; never any other exception."""
    path = _room(tmp_path)
    yaml_text, pgm = path.read_text(), (tmp_path / "room.pgm").read_bytes()
    rng = np.random.default_rng(22)
    loaded = refused = 0
    for text, image in _mutations(rng, yaml_text, pgm):
        path.write_bytes(text.encode("latin-1", errors="replace"))
        (tmp_path / "room.pgm").write_bytes(image)
        try:
            occ = load_map_yaml(path, max_cells=10_000)
        except MapFormatError as exc:
            refused += 1
            assert str(path) in str(exc), str(exc)
            assert "field '" in str(exc) or "YAML" in str(exc) or "mapping" in str(exc), str(exc)
            continue
        loaded += 1
        assert occ.data.dtype == np.int8 and np.all((occ.data >= -1) & (occ.data <= 100))
        assert all(math.isfinite(v) for v in (*occ.grid.origin, *occ.grid.resolution))
    assert loaded > 20 and refused > 200


# -- inflation (issue 22, item 2) -------------------------------------------------------------
def _square_rule(region: OccupancyRegion, radius: float) -> np.ndarray:
    """The definition, by dilation with the disc of offsets whose square is within radius."""
    res = np.asarray(tuple(reversed(region.grid.resolution)))
    reach = np.ceil(radius / res + 0.5).astype(int)
    axes = np.meshgrid(*[np.arange(-k, k + 1) for k in reach], indexing="ij")
    gap = [np.maximum(np.abs(o) - 0.5, 0.0) * h for o, h in zip(axes, res)]
    disc = np.sqrt(sum(g * g for g in gap)) <= radius
    free = region.free.reshape(region.grid.shape)
    pad = [(int(k), int(k)) for k in reach]
    blocked = binary_dilation(np.pad(~free, pad, constant_values=True), structure=disc)
    return ~blocked[tuple(slice(int(k), -int(k)) for k in reach)]


def test_inflation_keeps_exactly_the_cells_farther_than_r_from_every_blocked_square():
    rng = np.random.default_rng(2)
    for _ in range(200):
        w, h = (int(v) for v in rng.integers(1, 25, 2))
        rx = float(rng.choice([0.05, 0.1, 0.25, 1.0]))
        ry = rx if rng.random() < 0.7 else float(rng.choice([0.05, 0.2, 0.5]))
        occ = np.where(rng.random((h, w)) < 0.3 * rng.random(), 100, 0).astype(np.int8)
        occ[rng.random((h, w)) < 0.05] = -1
        radius = float(rng.choice([0.05, 0.1, 0.25, 0.5, 1.0, 1.5 * rx, 0.5 * rx]))
        region = OccupancyRegion(occ, Grid((0.0, 0.0), (rx, ry), (w, h)))
        got = region.inflated(radius).free.reshape(h, w)
        assert np.array_equal(got, _square_rule(region, radius)), (w, h, rx, ry, radius)
    # columns so fine that the reach along a row passes 255 cells
    occ = np.zeros((6, 400), np.int8)
    occ[2, 100], occ[4, 390] = 100, -1
    region = OccupancyRegion(occ, Grid((0.0, 0.0), (0.0015, 1.0), (400, 6)))
    got = region.inflated(0.5).free.reshape(6, 400)
    assert np.array_equal(got, _square_rule(region, 0.5))


def test_inflation_work_grows_with_the_rows_within_reach_not_the_disc_area():
    # the one-cell map at 5 mm: 203 row passes over one cell, not 203^4 operations
    assert inflation_work((1, 1), (0.005, 0.005), 0.5) == 203
    assert inflation_work((2000, 2000), (0.05, 0.05), 0.5) == 4_000_000 * 23
    assert inflation_work((10, 10), (0.05, 0.05), 0.0) == 0


def test_a_footprint_beyond_max_cells_is_refused_before_inflating():
    with pytest.raises(SizeError, match="robot.radius 0.5 m covers 100003 x 100003"):
        check_inflation((1, 1), (1e-5, 1e-5), 0.5, 4_000_000)
    with pytest.raises(SizeError, match="row passes per cell"):
        check_inflation((2000, 2000), (0.01, 0.01), 0.5, 4_000_000)
    assert check_inflation((2000, 2000), (0.05, 0.05), 0.5, 4_000_000) == 92_000_000


def test_build_regions_names_robot_radius_when_the_map_is_too_fine_for_the_footprint():
    cfg = validate({**flatten(SMALL), "robot.radius": 0.5})
    occ = OccupancyMap(np.zeros((1, 1), np.int8), Grid((0.0, 0.0), (1e-5, 1e-5), (1, 1)))
    with pytest.raises(ConfigError, match=r"parameter 'robot.radius'.*max_cells"):
        build_regions(cfg, occ)


# -- maps written by the package (issue 21, item 8) -------------------------------------------
@pytest.mark.parametrize("unknown", [False, True])
def test_written_map_reads_back_as_the_same_occupancy_values(tmp_path, unknown):
    data = np.arange(101, dtype=np.int8).repeat(2)[None, :].repeat(3, axis=0)
    if unknown:
        data[1, ::7] = -1
    grid = Grid((1.5, -2.0), (float(np.float32(0.05)),) * 2, data.shape[::-1])
    path = write_map_yaml(tmp_path / "risk.yaml", OccupancyMap(data, grid))
    back = load_map_yaml(path)
    assert np.array_equal(back.data, data)
    text = path.read_text()
    assert ("mode: raw" if unknown else "mode: scale") in text
    assert "resolution: 0.05\n" in text
    assert text.startswith("# mode ")  # the YAML says how its pixels read back


def test_a_map_written_into_a_missing_folder_creates_it(tmp_path):
    grid = Grid((0.0, 0.0), (1.0, 1.0), (2, 2))
    path = write_map_yaml(tmp_path / "out" / "omega.yaml",
                          OccupancyMap(np.zeros((2, 2), np.int8), grid))
    assert path.exists() and path.with_suffix(".pgm").exists()
    assert np.array_equal(load_map_yaml(path).data, np.zeros((2, 2), np.int8))


def test_float32_resolution_is_written_as_its_shortest_decimal():
    assert float32_decimal(float(np.float32(0.05))) == 0.05
    assert float32_decimal(float(np.float32(0.025))) == 0.025
    assert float32_decimal(0.1) == 0.1  # not a float32: kept as it is


# -- the map defines the grid (issue 21, item 3) ----------------------------------------------
def _map_params(tmp_path, **grid):
    """A parameters file on a 12 x 8 map at 0.5 m with its origin at (-1, 2)."""
    img = np.full((16, 24), 254, np.uint8)
    img[:, 12] = 0
    _room(tmp_path, {**VALID_YAML, "image": "site.pgm"})
    (tmp_path / "site.pgm").write_bytes(b"P5\n24 16\n255\n" + img.tobytes())
    params = {k: v for k, v in SMALL.items() if k not in ("grid", "obstacles", "target")}
    params.update({"map": {"yaml_file": "room.yaml"}, "target": {"boxes": [-1, 2, 1, 4]}})
    if grid:
        params["grid"] = grid
    return load_params_file(write_params(tmp_path / "params.yaml", params))


def test_a_map_without_grid_parameters_defines_the_grid(tmp_path):
    model = build_model(_map_params(tmp_path))
    assert model.grid == Grid((-1.0, 2.0), (0.5, 0.5), (24, 16))
    assert model.safe_mask.sum() == 23 * 16 and model.target_mask.any()
    assert model.warnings == ()


def test_grid_resolution_alone_coarsens_the_maps_grid(tmp_path):
    model = build_model(_map_params(tmp_path, resolution=1.0))
    assert model.grid == Grid((-1.0, 2.0), (1.0, 1.0), (12, 8))


def test_an_explicit_grid_that_misses_the_map_says_so(tmp_path):
    cfg = _map_params(tmp_path, origin=[100.0, 100.0], size=[10.0, 10.0], resolution=1.0)
    with pytest.raises(ConfigError, match="do not overlap"):
        build_model(cfg)


def test_an_empty_target_is_a_warning_of_the_model(tmp_path):
    cfg = _map_params(tmp_path).replace(**{"target.boxes": [50.0, 50.0, 51.0, 51.0]})
    assert environment_config(cfg, load_map_yaml(tmp_path / "room.yaml"))["grid.size"] == \
        [12.0, 8.0]
    model = build_model(cfg)
    assert any("target set is empty" in w for w in model.warnings)
