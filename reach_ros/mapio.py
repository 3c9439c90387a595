"""map_server maps (YAML + PGM) read without extra dependencies, as occupancy arrays.

Follows nav2_map_server's ``map_io`` conventions: pixel p in 0..255 gives occupancy
occ = (255 - p) / 255 (or p / 255 with ``negate: 1``). ``trinary`` (the default):
occ > occupied_thresh is 100, occ < free_thresh is 0, anything else -1 (unknown). ``scale``:
the same ends, and in between rint(100 (occ - free_thresh) / (occupied_thresh - free_thresh))
(a PGM has no alpha channel, so no cell is unknown). ``raw``: the pixel value itself where it
is 0..100, else -1 (``negate`` ignored). Image row 0 is the top of the map, so rows are flipped
to the OccupancyGrid layout (row 0 at the bottom, docs/design.md, section 3).

Every malformed value (a field of the wrong type, a non-finite number, a rotated origin, a PGM
header or pixel that is not a number in range) raises :class:`MapFormatError` naming the file
and the field; nothing else escapes :func:`load_map_yaml`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .core.grid import Grid
from .limits import SizeError, check_map_size

MODES = ("trinary", "scale", "raw")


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
    """Read a binary (P5) or ASCII (P2) PGM into a uint16 array of 0..255 (rows from the top).

    With ``max_cells``, an image of more pixels is refused (:class:`MapFormatError`) from its
    header, before the pixels are read. A header, pixel or value out of range is a
    :class:`MapFormatError` naming the file."""
    try:
        if max_cells is not None:
            with open(path, "rb") as f:
                head = f.read(1 << 16)
            try:
                _pgm_header(head, path, max_cells)
            except _Truncated:
                pass  # a header longer than 64 KiB (comments): checked again below
        raw = path.read_bytes()
    except OSError as exc:
        raise MapFormatError(f"{path}: cannot read the image ({exc})") from None
    magic, width, height, maxval, pos = _pgm_header(raw, path, max_cells)
    if magic == b"P5":
        img = _p5_pixels(raw[pos + 1 :], width, height, maxval, path)
    elif magic == b"P2":
        img = _p2_pixels(raw[pos:], width, height, path)
    else:
        raise MapFormatError(f"{path}: not a PGM file (magic {magic!r}; expected P5 or P2)")
    if img.size and int(img.max()) > maxval:
        raise MapFormatError(f"{path}: pixel value {int(img.max())} above the header's maxval "
                             f"{maxval}")
    scale = 255.0 / maxval
    return np.rint(img.astype(float) * scale).astype(np.uint16)


def _p5_pixels(body: bytes, width: int, height: int, maxval: int, path: Path) -> np.ndarray:
    dtype = np.dtype(">u2") if maxval > 255 else np.dtype("u1")
    need = width * height * dtype.itemsize
    if len(body) < need:
        raise MapFormatError(f"{path}: PGM data truncated ({len(body)} of {need} bytes)")
    return np.frombuffer(body[:need], dtype).reshape(height, width)


def _p2_pixels(body: bytes, width: int, height: int, path: Path) -> np.ndarray:
    tokens = body.split()
    if len(tokens) < width * height:
        raise MapFormatError(f"{path}: PGM data truncated ({len(tokens)} of {width * height} "
                             "pixels)")
    try:
        img = np.array(tokens[: width * height], dtype=np.int64).reshape(height, width)
    except (ValueError, OverflowError):
        bad = next((t for t in tokens[: width * height] if not (t.isdigit() and t.isascii())),
                   b"(too large)")
        raise MapFormatError(f"{path}: P2 pixel {bad[:20]!r} is not an integer in 0..65535"
                             ) from None
    if img.size and int(img.min()) < 0:
        raise MapFormatError(f"{path}: P2 pixel {int(img.min())} is negative")
    return img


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
    if magic not in (b"P5", b"P2"):
        raise MapFormatError(f"{path}: not a PGM file (magic {magic[:8]!r}; expected P5 or P2)")
    if not all(t.isdigit() and t.isascii() for t in tokens[1:4]):
        raise MapFormatError(f"{path}: PGM header has non-integer size fields")
    width, height, maxval = (int(t) for t in tokens[1:4])
    if width < 1 or height < 1 or not 0 < maxval < 65536:
        raise MapFormatError(f"{path}: PGM size {width}x{height} / maxval {maxval} invalid")
    if max_cells is not None:
        try:
            check_map_size((width, height), max_cells, f"{path}: image")
        except SizeError as exc:
            raise MapFormatError(str(exc)) from None
    return magic, width, height, maxval, pos


@dataclass(frozen=True)
class MapHeader:
    """The fields of a map_server YAML, each checked (finite numbers of the right kind)."""

    image: Path
    resolution: float
    origin: tuple[float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str


def _number(path: Path, name: str, value: Any) -> float:
    """``value`` as a finite float; bools, strings and non-finite numbers are refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapFormatError(f"{path}: field '{name}': expected a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise MapFormatError(f"{path}: field '{name}': expected a finite number, got {value!r}")
    return out


def read_map_header(path: Path, doc: Any) -> MapHeader:
    """The checked fields of a parsed map YAML ``doc`` (``path`` names it in errors).

    Raises
    ------
    MapFormatError
        Naming the field: a missing ``image`` / ``resolution`` / ``origin``, a resolution that
        is not a positive finite number, an origin that is not three finite numbers or has a
        yaw other than 0, thresholds outside [0, 1] or free_thresh above occupied_thresh,
        ``negate`` other than 0 / 1, or an unknown ``mode``.
    """
    if not isinstance(doc, dict):
        raise MapFormatError(f"{path}: expected a mapping with image, resolution, origin")
    for name in ("image", "resolution", "origin"):
        if name not in doc:
            raise MapFormatError(f"{path}: field '{name}' is missing")
    image = doc["image"]
    if not isinstance(image, str) or not image:
        raise MapFormatError(f"{path}: field 'image': expected a file name, got {image!r}")
    resolution = _number(path, "resolution", doc["resolution"])
    if not resolution > 0:
        raise MapFormatError(f"{path}: field 'resolution' must be positive, got {resolution}")
    origin = doc["origin"]
    if not (isinstance(origin, list) and len(origin) == 3):
        raise MapFormatError(f"{path}: field 'origin' must be [x, y, yaw], got {origin!r}")
    ox, oy, yaw = (_number(path, "origin", v) for v in origin)
    if yaw != 0.0:
        raise MapFormatError(f"{path}: field 'origin' yaw must be 0 (rotated maps unsupported)")
    negate = doc.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):
        raise MapFormatError(f"{path}: field 'negate': expected 0 or 1, got {negate!r}")
    occ_t = _number(path, "occupied_thresh", doc.get("occupied_thresh", 0.65))
    free_t = _number(path, "free_thresh", doc.get("free_thresh", 0.25))
    for name, value in (("occupied_thresh", occ_t), ("free_thresh", free_t)):
        if not 0.0 <= value <= 1.0:
            raise MapFormatError(f"{path}: field '{name}': expected a number in [0, 1], "
                                 f"got {value}")
    if free_t > occ_t:
        raise MapFormatError(f"{path}: field 'free_thresh' ({free_t}) is above "
                             f"'occupied_thresh' ({occ_t})")
    mode = doc.get("mode", "trinary")
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise MapFormatError(f"{path}: field 'mode' must be trinary, scale or raw, got {mode!r}")
    img_path = Path(image) if Path(image).is_absolute() else path.parent / image
    return MapHeader(img_path, resolution, (ox, oy), bool(negate), occ_t, free_t, mode.lower())


def occupancy_values(pixels: np.ndarray, header: MapHeader) -> np.ndarray:
    """int8 occupancy (0..100, -1) of 0..255 ``pixels`` under the header's mode and thresholds
    (nav2_map_server's ``map_io`` rules; rows as in the image)."""
    pixels = pixels.astype(float)
    if header.mode == "raw":
        return np.where(pixels <= 100, pixels, -1).astype(np.int8)
    occ = pixels / 255.0 if header.negate else (255.0 - pixels) / 255.0
    occ_t, free_t = header.occupied_thresh, header.free_thresh
    data = np.full(occ.shape, -1, np.int8)
    if header.mode == "scale":
        mid = (occ >= free_t) & (occ <= occ_t)
        span = max(occ_t - free_t, 1e-12)
        data[mid] = np.clip(np.rint(100.0 * (occ[mid] - free_t) / span), 0, 100).astype(np.int8)
    data[occ > occ_t] = 100
    data[occ < free_t] = 0
    return data


def load_map_yaml(path: str | Path, max_cells: int | None = None) -> OccupancyMap:
    """Load a map_server YAML (and its image) as an :class:`OccupancyMap`; an image of more
    than ``max_cells`` pixels is refused from its header. Any malformed content is a
    :class:`MapFormatError` naming the file and the field."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_bytes())
    except OSError as exc:
        raise MapFormatError(f"{path}: cannot read map YAML ({exc})") from None
    except yaml.YAMLError as exc:
        raise MapFormatError(f"{path}: invalid YAML ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise MapFormatError(f"{path}: invalid YAML (nested too deeply)") from None
    header = read_map_header(path, doc)
    img_path = header.image
    if not img_path.is_file():
        raise MapFormatError(f"{path}: field 'image' names a missing file {img_path}")
    if img_path.suffix.lower() != ".pgm":
        raise MapFormatError(f"{path}: field 'image' must be a .pgm file, got {img_path.name}")
    try:
        pixels = read_pgm(img_path, max_cells)
    except MapFormatError as exc:
        raise MapFormatError(f"{path}: field 'image': {exc}") from None
    data = np.flipud(occupancy_values(pixels, header))
    h, w = data.shape
    far = (header.origin[0] + w * header.resolution, header.origin[1] + h * header.resolution)
    if not all(math.isfinite(v) for v in far):
        raise MapFormatError(f"{path}: field 'origin' / 'resolution': the map's far corner "
                             f"{far} is not finite")
    grid = Grid(header.origin, (header.resolution, header.resolution), (w, h))
    return OccupancyMap(np.ascontiguousarray(data), grid)


def float32_decimal(value: float) -> float:
    """The shortest decimal of ``value`` when it is a float32 (an OccupancyGrid's resolution),
    so that 0.05f is written ``0.05``, not ``0.05000000074505806``; ``value`` otherwise."""
    single = np.float32(value)
    if float(single) != float(value):
        return float(value)
    return float(np.format_float_positional(single, unique=True, trim="-"))


def scale_pixels(data: np.ndarray) -> np.ndarray:
    """uint8 pixels that ``mode: scale`` with ``free_thresh: 0``, ``occupied_thresh: 1`` and
    ``negate: 0`` reads back as ``data`` (0..100): p = 255 - round(2.55 v), within 0.2 of the
    middle of v's rounding interval."""
    return (255 - np.rint(2.55 * data.astype(float))).astype(np.uint8)


def write_map_yaml(path: str | Path, occupancy: OccupancyMap) -> Path:
    """Write an occupancy map as map_server YAML + binary PGM that reads back exactly.

    Without unknown cells, ``mode: scale`` with thresholds 0 and 1 (white free, black
    occupied, grey in between: :func:`scale_pixels`); with unknown cells (-1, which a PGM
    cannot carry in scale mode), ``mode: raw`` (pixel = value, 255 unknown). Either way
    nav2_map_server and :func:`load_map_yaml` read the same 0..100 / -1 values back. The
    folder is created where missing (``--out out/omega.yaml`` on a fresh clone)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pgm = path.with_suffix(".pgm")
    data = np.flipud(occupancy.data)
    unknown = data < 0
    if unknown.any():
        mode, img = "raw", np.where(unknown, 255, data).astype(np.uint8)
    else:
        mode, img = "scale", scale_pixels(data)
    h, w = img.shape
    pgm.write_bytes(f"P5\n{w} {h}\n255\n".encode() + img.tobytes())
    ox, oy = occupancy.grid.origin
    note = ("# mode scale, thresholds 0 and 1: the pixels read back as the cells' values 0..100"
            if mode == "scale" else
            "# mode raw: each pixel is the cell's value 0..100, 255 unknown (-1)")
    body = yaml.safe_dump(
        {
            "image": pgm.name,
            "mode": mode,
            "resolution": float32_decimal(occupancy.grid.resolution[0]),
            "origin": [float(ox), float(oy), 0.0],
            "negate": 0,
            "occupied_thresh": 1.0 if mode == "scale" else 0.65,
            "free_thresh": 0.0 if mode == "scale" else 0.25,
        },
        sort_keys=False,
    )
    path.write_text(f"{note}\n{body}")
    return path
