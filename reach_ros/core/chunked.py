"""Chunked value tables on disk (zarr), for sites whose tables outgrow memory (issue 13).

A chunked table is a zarr (v3) directory ``<name>.zarr`` holding

* ``values`` ``(K, ny, nx)``: V_k at the *kept* stages ``k`` (every stage by default, or the
  horizons a user asks for plus the full horizon, so that V_0 is always there), chunks
  ``(1, C, C)``. Stored as float32 **rounded down** (towards 0) from the float64 DP, so that a
  stored probability is never above the computed one: ``0 <= V - V32 <= 2**-24`` (one float32
  ulp below 1, docs/design.md "Chunked tables"); ``float64`` stores the DP's values exactly;
* ``policy`` ``(N, ny, nx)``: mu_0..mu_{N-1}, int8 where the action count allows, else int16;
* ``actions``, ``safe_mask``, ``target_mask`` as in the ``.npz`` format.

The root attributes hold the table's metadata, the kept stages, the format and a CRC-32 of
the decoded bytes of every chunk. A table is written into a temporary directory next to its
final name, its checksums recorded as chunks are written, and published by a rename only when
every stage is in (:meth:`ChunkedTableWriter.publish`); readers refuse a store without the
``complete`` mark. Every chunk is checked against its CRC when read
(:class:`ChunkedTable`), so a corrupt or missing chunk raises :class:`TableFormatError`
instead of being served; :meth:`ChunkedTable.verify` checks them all. Opening a table checks
every declared shape and chunk shape against its metadata's grid (and the caller's grid)
*before* anything is read, so a forged ``zarr.json`` cannot make the reader allocate more than
the table it claims to be. The tables open in a process are known
(:func:`open_table_paths`), so that cache eviction spares those being served.
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import weakref
import zlib
from collections import OrderedDict
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .grid import Grid
from .tables import (
    ActionUnits,
    TableFormatError,
    ValueTable,
    create_temp_dir,
    stage_index,
    table_summary,
)

__all__ = [
    "CHUNKED_FORMAT",
    "ChunkedTable",
    "ChunkedTableWriter",
    "FLOAT32_TOLERANCE",
    "TableStoreError",
    "open_table_paths",
    "round_down_float32",
    "write_chunked",
]

#: the ``format`` attribute of a chunked table (bumped on incompatible changes)
CHUNKED_FORMAT = "reach_ros.chunked/1"
#: largest difference V - stored V of a float32 table (values in [0, 1], rounded down)
FLOAT32_TOLERANCE = 2.0**-24
_VALUE_DTYPES = ("float32", "float64")
#: chunk sides up to this are accepted on any grid (the default); larger ones up to the grid's
#: longer side (the writer clamps to that), so a forged chunk shape cannot make one chunk
#: decode to more than max(512, longer side)^2 cells
_SMALL_CHUNK = 512
#: most actions a table may declare (the policy's int16 indices)
_MAX_ACTIONS = int(np.iinfo(np.int16).max)
#: the chunked tables open in this process (the node's served ones among them)
_OPEN: weakref.WeakSet = weakref.WeakSet()


def open_table_paths() -> set[Path]:
    """The absolute paths of the :class:`ChunkedTable` objects alive in this process.

    Returns
    -------
    set of pathlib.Path
        Tables that something (a served snapshot, a query in flight) still reads lazily.
    """
    return {table.path.absolute() for table in list(_OPEN)}


def _chunk_cap(shape: tuple[int, ...]) -> int:
    """The largest chunk side accepted for a grid of ``shape``."""
    return max(_SMALL_CHUNK, *shape)


class TableStoreError(OSError):
    """A chunked table cannot be written (path not writable, disk full); names the path."""


def round_down_float32(values: np.ndarray) -> np.ndarray:
    """``values`` as float32, each rounded towards 0 (never above the float64 value).

    Parameters
    ----------
    values : numpy.ndarray
        Probabilities in [0, 1] (float64).

    Returns
    -------
    numpy.ndarray
        float32 with ``0 <= values - result <= 2**-24`` (docs/design.md, "Chunked tables").
    """
    v = np.asarray(values, np.float64)
    out = v.astype(np.float32)
    up = out.astype(np.float64) > v
    out[up] = np.nextafter(out[up], np.float32(0.0))
    return out


def _crc(block: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(block).data)


def _chunk_slices(shape: tuple[int, int], chunk: int) -> list[tuple[slice, slice]]:
    return [(slice(r, min(r + chunk, shape[0])), slice(c, min(c + chunk, shape[1])))
            for r in range(0, shape[0], chunk) for c in range(0, shape[1], chunk)]


def _policy_dtype(n_actions: int) -> np.dtype:
    return np.dtype(np.int8 if n_actions <= np.iinfo(np.int8).max else np.int16)


class ChunkedTableWriter:
    """Writes a chunked table stage by stage into a temporary store, then publishes it.

    Parameters
    ----------
    path : str or os.PathLike
        Final location (a ``.zarr`` directory); an existing table there is kept until
        :meth:`publish` replaces it.
    grid : Grid
        The table's grid (2-D).
    horizon : int
        N.
    actions : numpy.ndarray
        The action list, ``(m, d)``.
    safe_mask, target_mask : numpy.ndarray
        A and T, grid-shaped.
    metadata : dict
        The table's metadata (as :class:`reach_ros.core.tables.ValueTable`'s).
    keep_horizons : iterable of int or None
        Horizons whose V is stored (the full horizon N is always added); None: all.
    chunk : int
        Chunk side in cells.
    value_dtype : str
        ``float32`` (rounded down) or ``float64``.

    Raises
    ------
    TableStoreError
        The directory cannot be created or written.
    """

    def __init__(self, path: str | os.PathLike, grid: Grid, horizon: int, actions: np.ndarray,
                 safe_mask: np.ndarray, target_mask: np.ndarray, metadata: dict,
                 keep_horizons: Iterable[int] | None = None, chunk: int = 512,
                 value_dtype: str = "float32"):
        import zarr
        import zarr.codecs

        if grid.ndim != 2:
            raise ValueError(f"chunked tables are 2-D (ny, nx), got a {grid.ndim}-D grid")
        if value_dtype not in _VALUE_DTYPES:
            raise ValueError(f"value_dtype must be one of {_VALUE_DTYPES}, got {value_dtype!r}")
        if int(chunk) < 1:
            raise ValueError(f"chunk must be a positive cell count, got {chunk!r}")
        self.path = Path(path)
        self.grid, self.horizon = grid, int(horizon)
        self.chunk = min(int(chunk), _chunk_cap(grid.shape))
        self.value_dtype = np.dtype(value_dtype)
        self.stages = self._stages(keep_horizons)
        self._slot = {k: i for i, k in enumerate(self.stages)}
        shape = grid.shape
        actions = np.asarray(actions, float)
        actions = actions[:, None] if actions.ndim == 1 else actions
        self.policy_dtype = _policy_dtype(len(actions))
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # the writer's pid in the name: a cache start-up removes those of dead writers
            self.tmp = create_temp_dir(self.path.parent, f".{self.path.name}.{os.getpid()}.",
                                       ".tmp")
        except OSError as exc:
            raise TableStoreError(f"cannot write a chunked table under {self.path.parent}: "
                                  f"{exc.strerror or exc}") from exc
        try:
            self._group = zarr.open_group(str(self.tmp), mode="w")
            comp = zarr.codecs.ZstdCodec(level=1)
            chunks = (1, self.chunk, self.chunk)
            self._values = self._group.create_array(
                "values", shape=(len(self.stages), *shape), chunks=chunks,
                dtype=self.value_dtype, compressors=comp, fill_value=0.0)
            self._policy = self._group.create_array(
                "policy", shape=(self.horizon, *shape), chunks=chunks, dtype=self.policy_dtype,
                compressors=comp, fill_value=-1)
            self._crcs: dict[str, list[list[int] | None]] = {
                "values": [None] * len(self.stages), "policy": [None] * self.horizon}
            small = {"actions": actions, "safe_mask": np.asarray(safe_mask, bool),
                     "target_mask": np.asarray(target_mask, bool)}
            for name, arr in small.items():
                self._group.create_array(name, data=arr, compressors=comp)
                self._crcs[name] = [[_crc(arr)]]
        except OSError as exc:
            self.abort()
            raise TableStoreError(f"cannot write the chunked table {self.tmp}: {exc}") from exc
        self.metadata = dict(metadata)

    def _stages(self, keep_horizons: Iterable[int] | None) -> list[int]:
        n = self.horizon
        if keep_horizons is None:
            return list(range(n + 1))
        hs = {int(h) for h in keep_horizons} | {n}
        bad = sorted(h for h in hs if not 0 <= h <= n)
        if bad:
            raise ValueError(f"table.keep_horizons must lie in [0, {n}] (the horizon), got {bad}")
        return sorted(n - h for h in hs)

    def wants_values(self, k: int) -> bool:
        """Whether stage ``k``'s values are kept.

        Parameters
        ----------
        k : int
            The stage.

        Returns
        -------
        bool
            True if V_k is stored.
        """
        return k in self._slot

    def _write(self, name: str, array, index: int, block: np.ndarray) -> None:
        crcs = []
        try:
            array[index] = block
        except OSError as exc:
            raise TableStoreError(f"cannot write stage {index} of {name} to {self.tmp}: "
                                  f"{exc}") from exc
        for sl in _chunk_slices(block.shape, self.chunk):
            crcs.append(_crc(block[sl]))
        self._crcs[name][index] = crcs

    def write_values(self, k: int, values: np.ndarray) -> None:
        """Store V_k (if kept), rounded down to float32 in a float32 table.

        Parameters
        ----------
        k : int
            The stage, 0..N.
        values : numpy.ndarray
            V_k, grid-shaped float64.
        """
        if k not in self._slot:
            return
        v = np.asarray(values, np.float64)
        block = round_down_float32(v) if self.value_dtype == np.float32 else v
        self._write("values", self._values, self._slot[k], block)

    def write_policy(self, k: int, policy: np.ndarray) -> None:
        """Store mu_k.

        Parameters
        ----------
        k : int
            The stage, 0..N-1.
        policy : numpy.ndarray
            Action indices (-1 where none matters), grid-shaped.
        """
        self._write("policy", self._policy, k, np.asarray(policy).astype(self.policy_dtype))

    def publish(self) -> Path:
        """Mark the store complete and move it to its final name (replacing an older table).

        Returns
        -------
        pathlib.Path
            The published table.

        Raises
        ------
        TableStoreError
            A stage is missing, or the store cannot be finished or renamed.
        """
        missing = [f"{name} {i}" for name, rows in self._crcs.items()
                   for i, row in enumerate(rows) if row is None]
        if missing:
            self.abort()
            raise TableStoreError(f"chunked table {self.path}: stages never written: "
                                  f"{', '.join(missing[:5])}")
        attrs = {"format": CHUNKED_FORMAT, "metadata": self.metadata, "stages": self.stages,
                 "horizon": self.horizon, "chunk": self.chunk,
                 "value_dtype": self.value_dtype.name, "checksums": self._crcs,
                 "complete": True}
        aside = self.path.with_name(f".{self.path.name}.old-{os.getpid()}")
        try:
            self._group.attrs.update({"reach_ros": json.loads(json.dumps(attrs))})
            if self.path.exists():
                os.replace(self.path, aside)
            os.replace(self.tmp, self.path)
        except OSError as exc:
            self.abort()
            if aside.exists() and not self.path.exists():
                os.replace(aside, self.path)  # the last good table stays
            raise TableStoreError(f"cannot publish the chunked table {self.path}: {exc}") \
                from exc
        shutil.rmtree(aside, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Remove the temporary store (the final name is untouched)."""
        shutil.rmtree(self.tmp, ignore_errors=True)


def write_chunked(table: ValueTable, path: str | os.PathLike, chunk: int = 512,
                  value_dtype: str = "float32",
                  keep_horizons: Iterable[int] | None = None) -> Path:
    """Write an in-memory table as a chunked table.

    Parameters
    ----------
    table : ValueTable
        The table (2-D grid).
    path : str or os.PathLike
        The ``.zarr`` directory to publish.
    chunk : int
        Chunk side in cells.
    value_dtype : str
        ``float32`` (rounded down) or ``float64``.
    keep_horizons : iterable of int or None
        Horizons whose V is kept (plus N); None: all.

    Returns
    -------
    pathlib.Path
        The published table.
    """
    writer = ChunkedTableWriter(path, table.grid, table.horizon, table.actions,
                                table.safe_mask, table.target_mask, table.metadata,
                                keep_horizons, chunk, value_dtype)
    try:
        for k in range(table.horizon + 1):
            writer.write_values(k, table.values[k])
        for k in range(table.horizon):
            writer.write_policy(k, table.policy[k])
    except BaseException:
        writer.abort()
        raise
    return writer.publish()


class ChunkedTable:
    """A chunked table read lazily, with :class:`ValueTable`'s lookup API.

    Chunks are read on demand, checked against their CRC (a mismatch raises
    :class:`TableFormatError`) and kept in an LRU cache bounded in bytes (a plan of N steps
    reads a chunk or two of each of N stages); :meth:`values_at` of one horizon reads one
    stage, never the whole table.

    Parameters
    ----------
    path : str or os.PathLike
        A published ``.zarr`` table.
    cache_bytes : int
        Bytes of decoded chunks kept in memory.
    grid_shape : tuple of int or None
        The grid the caller expects (the model's); None: the table's own metadata decides.

    Raises
    ------
    TableFormatError
        Not a complete chunked table, or its structure is inconsistent (checked before
        anything is read).
    """

    values_lower = None
    values_upper = None
    policy_robust = None

    def __init__(self, path: str | os.PathLike, cache_bytes: int = 256 * 2**20,
                 grid_shape: tuple[int, ...] | None = None):
        import zarr

        self.path = Path(path)
        try:
            group = zarr.open_group(str(self.path), mode="r")
            attrs = dict(group.attrs).get("reach_ros")
            arrays = {name: group[name] for name in
                      ("values", "policy", "actions", "safe_mask", "target_mask")}
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise TableFormatError(f"{self.path}: not a readable chunked table ({exc})") \
                from exc
        if not isinstance(attrs, dict) or attrs.get("format") != CHUNKED_FORMAT \
                or attrs.get("complete") is not True:
            raise TableFormatError(f"{self.path}: not a complete {CHUNKED_FORMAT} table")
        self._arrays = arrays
        try:
            self._crcs = dict(attrs["checksums"])
            self.metadata = dict(attrs["metadata"])
            self.stages = [int(k) for k in attrs["stages"]]
            self.chunk = int(attrs["chunk"])
            n = int(attrs["horizon"])
            shape = Grid.from_dict(self.metadata["grid"]).shape
        except (KeyError, TypeError, ValueError) as exc:
            raise TableFormatError(f"{self.path}: unreadable chunked table attributes "
                                   f"({type(exc).__name__}: {exc})") from exc
        self._check_structure(n, shape, grid_shape)
        self._slot = {k: i for i, k in enumerate(self.stages)}
        self._cache: OrderedDict = OrderedDict()
        self._lock = threading.Lock()  # the node's service threads share one table
        self._cache_bytes = int(cache_bytes)
        self._cached = 0
        self._stage_cache: tuple[int, np.ndarray] | None = None
        self.actions = self._read_small("actions").astype(float)
        self.safe_mask = self._read_small("safe_mask").astype(bool)
        self.target_mask = self._read_small("target_mask").astype(bool)
        self.action_units = ActionUnits(self.metadata.get("action_units", ActionUnits.INDEX))
        _OPEN.add(self)

    def _check_structure(self, n: int, shape: tuple[int, ...],
                         grid_shape: tuple[int, ...] | None) -> None:
        """Refuse a store whose declared shapes, chunks or checksums disagree with its grid
        ``shape`` and horizon ``n`` (and with ``grid_shape``, the caller's grid), or whose
        small arrays miss a chunk; reads nothing but the metadata, so that a forged shape
        is refused before anything is allocated."""
        problems = self._shape_problems(n, shape)
        if grid_shape is not None and tuple(grid_shape) != shape:
            problems.insert(0, f"grid {shape}, expected {tuple(grid_shape)}")
        if not self.stages or self.stages[0] != 0 or any(not 0 <= k <= n for k in self.stages):
            problems.append(f"stages {self.stages[:5]}")
        if int(self.metadata.get("horizon", n)) != n:
            problems.append("horizon")
        if not problems:
            problems = self._checksum_problems(n, shape)
        if problems:
            raise TableFormatError(f"{self.path}: inconsistent chunked table "
                                   f"({', '.join(problems)}; grid {shape}, N = {n})")

    def _shape_problems(self, n: int, shape: tuple[int, ...]) -> list[str]:
        """The arrays whose declared dtype, shape or chunk shape is not the table's."""
        arrays, problems = self._arrays, []
        big = {"values": ((len(self.stages), *shape), _VALUE_DTYPES),
               "policy": ((n, *shape), ("int8", "int16"))}
        if len(shape) != 2 or not 1 <= self.chunk <= _chunk_cap(shape):
            return [f"grid {shape} with chunk {self.chunk}"]
        for name, (want, dtypes) in big.items():
            arr = arrays[name]
            if arr.shape != want or arr.dtype.name not in dtypes \
                    or tuple(arr.chunks) != (1, self.chunk, self.chunk):
                problems.append(f"{name} {arr.shape} {arr.dtype} chunks {arr.chunks}")
        for name in ("safe_mask", "target_mask"):
            if arrays[name].shape != shape or arrays[name].dtype != np.bool_:
                problems.append(f"{name} {arrays[name].shape} {arrays[name].dtype}")
        acts = arrays["actions"]
        if acts.ndim != 2 or not 1 <= acts.shape[0] <= _MAX_ACTIONS \
                or not 1 <= acts.shape[1] <= 16 or acts.dtype.kind != "f":
            problems.append(f"actions {acts.shape} {acts.dtype}")
        for name in ("actions", "safe_mask", "target_mask"):
            arr = arrays[name]
            if any(c > max(d, 1) for c, d in zip(arr.chunks, arr.shape, strict=True)):
                problems.append(f"{name} chunks {arr.chunks}")
        return problems

    def _checksum_problems(self, n: int, shape: tuple[int, ...]) -> list[str]:
        """The arrays whose checksum lists do not match their chunks."""
        problems = []
        per_stage = len(_chunk_slices(shape, self.chunk))
        for name, count in (("values", len(self.stages)), ("policy", n)):
            rows = self._crcs.get(name, [])
            if not isinstance(rows, list) or len(rows) != count \
                    or any(not isinstance(r, list) or len(r) != per_stage for r in rows):
                problems.append(f"{name} checksums")
        for name in ("actions", "safe_mask", "target_mask"):
            rows = self._crcs.get(name)
            if not (isinstance(rows, list) and len(rows) == 1 and isinstance(rows[0], list)
                    and len(rows[0]) == 1):
                problems.append(f"{name} checksum")
        return problems

    def _read_small(self, name: str) -> np.ndarray:
        arr = self._arrays[name][...]
        if _crc(arr) != self._crcs[name][0][0]:
            raise TableFormatError(f"{self.path}: {name} fails its checksum")
        return arr

    # -- structure ------------------------------------------------------------------------
    @property
    def horizon(self) -> int:
        """N, the number of steps of the problem."""
        return int(self._arrays["policy"].shape[0])

    @property
    def grid(self) -> Grid:
        return Grid.from_dict(self.metadata["grid"])

    @property
    def problem(self) -> str:
        return str(self.metadata.get("problem", ""))

    @property
    def kept_horizons(self) -> list[int]:
        """The horizons whose V is stored, ascending."""
        return sorted(self.horizon - k for k in self.stages)

    def nbytes_on_disk(self) -> int:
        """Bytes of the store's files.

        Returns
        -------
        int
            The sum of the file sizes under :attr:`path`.
        """
        return sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())

    # -- chunk access -----------------------------------------------------------------------
    def _read_checked(self, name: str, index: int, ci: int) -> np.ndarray:
        shape = self._arrays[name].shape[1:]
        rs, cs = _chunk_slices(shape, self.chunk)[ci]
        try:
            block = self._arrays[name][index, rs, cs]
        except (OSError, ValueError, RuntimeError) as exc:
            raise TableFormatError(f"{self.path}: chunk {ci} of {name}[{index}] unreadable "
                                   f"({exc})") from exc
        if _crc(block) != self._crcs[name][index][ci]:
            raise TableFormatError(f"{self.path}: chunk {ci} of {name}[{index}] fails its "
                                   "checksum (corrupt or missing)")
        return block

    def _chunk(self, name: str, index: int, ci: int) -> np.ndarray:
        key = (name, index, ci)
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                return hit
        block = self._read_checked(name, index, ci)
        block.flags.writeable = False
        with self._lock:
            if key not in self._cache:
                self._cache[key] = block
                self._cached += block.nbytes
            while self._cached > self._cache_bytes and len(self._cache) > 1:
                self._cached -= self._cache.popitem(last=False)[1].nbytes
        return block

    def _stage_array(self, name: str, index: int, dtype) -> np.ndarray:
        shape = self._arrays[name].shape[1:]
        out = np.empty(shape, dtype)
        for ci, (rs, cs) in enumerate(_chunk_slices(shape, self.chunk)):
            out[rs, cs] = self._chunk(name, index, ci)
        return out

    def _gather(self, name: str, index: int, cells: np.ndarray) -> np.ndarray:
        """Entries at flat cell indices (all valid), reading only the chunks they fall in."""
        ny, nx = self._arrays[name].shape[1:]
        rows, cols = np.divmod(cells, nx)
        per_row = -(-nx // self.chunk)
        cid = (rows // self.chunk) * per_row + cols // self.chunk
        out = np.empty(len(cells), self._arrays[name].dtype)
        for ci in np.unique(cid):
            sel = cid == ci
            block = self._chunk(name, index, int(ci))
            out[sel] = block[rows[sel] % self.chunk, cols[sel] % self.chunk]
        return out

    def _stage(self, horizon: int, need_action: bool = False) -> int:
        return stage_index(horizon, self.horizon, need_action)

    def _value_slot(self, horizon: int) -> int:
        k = self._stage(horizon)
        if k not in self._slot:
            raise ValueError(f"V at horizon {int(horizon)} is not kept in {self.path.name}; "
                             f"kept horizons: {self.kept_horizons}")
        return self._slot[k]

    # -- lookups (ValueTable's API) ---------------------------------------------------------
    def values_at(self, horizon: int) -> np.ndarray:
        """V at ``horizon`` steps remaining, float64 (the last stage read is kept).

        Parameters
        ----------
        horizon : int
            Steps remaining, a kept horizon.

        Returns
        -------
        numpy.ndarray
            Grid-shaped (read-only).
        """
        slot = self._value_slot(horizon)
        if self._stage_cache is None or self._stage_cache[0] != slot:
            arr = self._stage_array("values", slot, np.float64)
            arr.flags.writeable = False
            self._stage_cache = (slot, arr)
        return self._stage_cache[1]

    def policy_at(self, horizon: int) -> np.ndarray:
        """The action indices (int16) to apply with ``horizon`` >= 1 steps remaining.

        Parameters
        ----------
        horizon : int
            Steps remaining.

        Returns
        -------
        numpy.ndarray
            Grid-shaped.
        """
        return self._stage_array("policy", self._stage(horizon, True), np.int16)

    def value_at(self, points: np.ndarray, horizon: int, outside: float = 0.0) -> np.ndarray:
        """V at continuous points (value of the containing cell); ``outside`` off the grid.

        Parameters
        ----------
        points : numpy.ndarray
            ``(n, 2)`` or ``(2,)`` states.
        horizon : int
            A kept horizon.
        outside : float
            The value off the grid.

        Returns
        -------
        numpy.ndarray
            One value per point (float64).
        """
        slot = self._value_slot(horizon)
        idx = np.asarray(self.grid.cell_index(points))
        flat = idx.reshape(-1)
        out = np.full(flat.shape, float(outside))
        ok = flat >= 0
        if ok.any():
            out[ok] = self._gather("values", slot, flat[ok])
        return out.reshape(idx.shape)

    def action_index_at(self, points: np.ndarray, horizon: int) -> np.ndarray:
        """Optimal action index at continuous points; -1 off the grid or where none matters.

        Parameters
        ----------
        points : numpy.ndarray
            ``(n, 2)`` or ``(2,)`` states.
        horizon : int
            Steps remaining, >= 1.

        Returns
        -------
        numpy.ndarray
            int64 action indices.
        """
        k = self._stage(horizon, need_action=True)
        idx = np.asarray(self.grid.cell_index(points))
        flat = idx.reshape(-1)
        out = np.full(flat.shape, -1, np.int64)
        ok = flat >= 0
        if ok.any():
            out[ok] = self._gather("policy", k, flat[ok])
        return out.reshape(idx.shape)

    def policy_entry(self, k: int, cell: int) -> int:
        """mu_k at one flat cell index (the plan's lookup: one cached chunk per stage).

        Parameters
        ----------
        k : int
            The stage, 0..N-1.
        cell : int
            Flat index ``row * nx + col``.

        Returns
        -------
        int
            The action index, -1 where none matters.
        """
        nx = self._arrays["policy"].shape[2]
        row, col = divmod(int(cell), nx)
        c = self.chunk
        ci = (row // c) * (-(-nx // c)) + col // c
        return int(self._chunk("policy", int(k), ci)[row % c, col % c])

    def level_set(self, p: float, horizon: int) -> np.ndarray:
        """Omega(p) = {x : V(x) >= p} at ``horizon`` as a boolean grid mask.

        Parameters
        ----------
        p : float
            Threshold in [0, 1].
        horizon : int
            A kept horizon.

        Returns
        -------
        numpy.ndarray
            Boolean, grid-shaped.
        """
        if not (np.isfinite(p) and 0.0 <= p <= 1.0):
            raise ValueError(f"threshold p must be in [0, 1], got {p}")
        return self.values_at(horizon) >= p

    def summary(self) -> dict:
        """The headline numbers of :meth:`ValueTable.summary`, from V_0.

        Returns
        -------
        dict
            Problem, horizon, grid shape, set sizes, max V_0 and the safe fractions.
        """
        return table_summary(self.problem, self.horizon, self.values_at(self.horizon),
                             self.safe_mask, self.target_mask)

    def verify(self) -> None:
        """Read every chunk and check its CRC.

        Raises
        ------
        TableFormatError
            The first corrupt or missing chunk.
        """
        for name in ("values", "policy"):
            arr = self._arrays[name]
            per_stage = len(_chunk_slices(arr.shape[1:], self.chunk))
            for index in range(arr.shape[0]):
                for ci in range(per_stage):
                    self._read_checked(name, index, ci)
