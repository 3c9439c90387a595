"""map_server maps (YAML + PGM) read without extra dependencies, as occupancy arrays.

Follows nav2_map_server's conventions: pixel p in 0..255 gives occupancy probability
occ = (255 - p) / 255 (or p / 255 with ``negate: 1``); in ``trinary`` mode (the default)
occ > occupied_thresh is 100, occ < free_thresh is 0, anything else -1 (unknown); ``scale``
mode maps linearly in between. Image row 0 is the top of the map, so rows are flipped to the
OccupancyGrid layout (row 0 at the bottom, docs/design.md, section 3).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .core.grid import Grid
from .limits import SizeError, check_map_size


class MapFormatError(ValueError):
    """A map YAML or image is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class OccupancyMap:
    """An occupancy array (rows, cols) with values 0..100 / -1 on a grid."""

    data: np.ndarray
    grid: Grid

    def __post_init__(self) -> None:
        if self.data.shape != self.grid.shape:
            raise MapFormatError(
                f"map data {self.data.shape} does not match grid {self.grid.shape}"
            )


def read_pgm(path: Path, max_cells: int | None = None) -> np.ndarray:
    """Read a binary (P5) or ASCII (P2) PGM into a uint16 array (rows from the top).

    With ``max_cells``, an image of more pixels is refused (:class:`MapFormatError`) from its
    header, before the pixels are read."""
    if max_cells is not None:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
        try:
            _pgm_header(head, path, max_cells)
        except _Truncated:
            pass  # a header longer than 64 KiB (comments): checked again below
    raw = path.read_bytes()
    magic, width, height, maxval, pos = _pgm_header(raw, path, max_cells)
    if magic == b"P5":
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype("u1")
        body = raw[pos + 1 :]
        need = width * height * dtype.itemsize
        if len(body) < need:
            raise MapFormatError(f"{path}: PGM data truncated ({len(body)} of {need} bytes)")
        img = np.frombuffer(body[:need], dtype).reshape(height, width)
    elif magic == b"P2":
        vals = np.array(raw[pos:].split(), dtype=np.int64)
        if vals.size < width * height:
            raise MapFormatError(f"{path}: PGM data truncated")
        img = vals[: width * height].reshape(height, width)
    else:
        raise MapFormatError(f"{path}: not a PGM file (magic {magic!r}; expected P5 or P2)")
    scale = 255.0 / maxval
    return np.rint(img.astype(float) * scale).astype(np.uint16)


class _Truncated(MapFormatError):
    pass


def _pgm_header(raw: bytes, path: Path,
                max_cells: int | None) -> tuple[bytes, int, int, int, int]:
    """(magic, width, height, maxval, offset of the byte after maxval) of a PGM."""
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while pos < len(raw) and raw[pos : pos + 1].isspace():
            pos += 1
        if pos < len(raw) and raw[pos : pos + 1] == b"#":
            while pos < len(raw) and raw[pos : pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(raw) and not raw[pos : pos + 1].isspace():
            pos += 1
        if start == pos:
            raise _Truncated(f"{path}: truncated PGM header")
        tokens.append(raw[start:pos])
    magic = tokens[0]
    try:
        width, height, maxval = (int(t) for t in tokens[1:4])
    except ValueError:
        raise MapFormatError(f"{path}: PGM header has non-integer size fields") from None
    if width < 1 or height < 1 or not 0 < maxval < 65536:
        raise MapFormatError(f"{path}: PGM size {width}x{height} / maxval {maxval} invalid")
    if max_cells is not None:
        try:
            check_map_size((width, height), max_cells, f"{path}: image")
        except SizeError as exc:
            raise MapFormatError(str(exc)) from None
    return magic, width, height, maxval, pos


def load_map_yaml(path: str | Path, max_cells: int | None = None) -> OccupancyMap:
    """Load a map_server YAML (and its image) as an :class:`OccupancyMap`; an image of more
    than ``max_cells`` pixels is refused from its header."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise MapFormatError(f"{path}: cannot read map YAML ({exc})") from None
    except yaml.YAMLError as exc:
        raise MapFormatError(f"{path}: invalid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise MapFormatError(f"{path}: expected a mapping with image, resolution, origin")

    def field(name: str, kind, default=None):
        if name not in doc:
            if default is None:
                raise MapFormatError(f"{path}: field '{name}' is missing")
            return default
        value = doc[name]
        try:
            return kind(value)
        except (TypeError, ValueError):
            raise MapFormatError(f"{path}: field '{name}' has invalid value {value!r}") from None

    image = field("image", str)
    resolution = field("resolution", float)
    origin = doc.get("origin")
    if not (isinstance(origin, list) and len(origin) == 3):
        raise MapFormatError(f"{path}: field 'origin' must be [x, y, yaw], got {origin!r}")
    negate = field("negate", int, 0)
    occ_t = field("occupied_thresh", float, 0.65)
    free_t = field("free_thresh", float, 0.25)
    mode = field("mode", str, "trinary")
    if not resolution > 0:
        raise MapFormatError(f"{path}: field 'resolution' must be positive, got {resolution}")
    if float(origin[2]) != 0.0:
        raise MapFormatError(f"{path}: field 'origin' yaw must be 0 (rotated maps unsupported)")
    img_path = (path.parent / image) if not Path(image).is_absolute() else Path(image)
    if not img_path.exists():
        raise MapFormatError(f"{path}: field 'image' names a missing file {img_path}")
    if img_path.suffix.lower() != ".pgm":
        raise MapFormatError(f"{path}: field 'image' must be a .pgm file, got {img_path.name}")
    pixels = read_pgm(img_path, max_cells).astype(float)
    occ = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
    if mode == "trinary":
        data = np.full(occ.shape, -1, np.int8)
        data[occ > occ_t] = 100
        data[occ < free_t] = 0
    elif mode == "scale":
        data = np.full(occ.shape, -1, np.int8)
        data[occ > occ_t] = 100
        data[occ < free_t] = 0
        mid = (occ >= free_t) & (occ <= occ_t)
        data[mid] = np.rint(99 * (occ[mid] - free_t) / max(occ_t - free_t, 1e-12)).astype(np.int8)
    elif mode == "raw":
        data = np.where(pixels <= 100, pixels, -1).astype(np.int8)
    else:
        raise MapFormatError(f"{path}: field 'mode' must be trinary, scale or raw, got {mode!r}")
    data = np.flipud(data)
    h, w = data.shape
    grid = Grid((float(origin[0]), float(origin[1])), (resolution, resolution), (w, h))
    return OccupancyMap(np.ascontiguousarray(data), grid)


def write_map_yaml(path: str | Path, occupancy: OccupancyMap) -> Path:
    """Write an occupancy map as map_server YAML + binary PGM (trinary)."""
    path = Path(path)
    pgm = path.with_suffix(".pgm")
    data = np.flipud(occupancy.data)
    img = np.where(data == 100, 0, np.where(data == 0, 254, 205)).astype(np.uint8)
    h, w = img.shape
    pgm.write_bytes(f"P5\n{w} {h}\n255\n".encode() + img.tobytes())
    ox, oy = occupancy.grid.origin
    path.write_text(
        yaml.safe_dump(
            {
                "image": pgm.name,
                "mode": "trinary",
                "resolution": float(occupancy.grid.resolution[0]),
                "origin": [float(ox), float(oy), 0.0],
                "negate": 0,
                "occupied_thresh": 0.65,
                "free_thresh": 0.25,
            },
            sort_keys=False,
        )
    )
    return path
