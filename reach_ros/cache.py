"""On-disk cache of solved tables, keyed by the hash of everything a table depends on.

A table of one problem is stored as ``<dir>/<problem>-<key>.npz`` where ``key`` is
:func:`reach_ros.model.table_key` (configuration, environment map, package version).

Reading. A file is served only if it is plausible *before* anything is allocated (a zip of
exactly the table's members, stored or deflated, whose ``.npy`` headers declare the expected
dtypes and the expected shapes: the model's grid, horizon and action count, and never more
bytes than the member holds), then loads as a valid :class:`ValueTable` whose metadata names
the same problem and ``config_hash`` equals the key, and whose safe/target masks equal the
model's. A file that cannot be read or is implausible, whatever the exception, is logged and
*moved aside* (``<name>.corrupt``, kept for inspection, evicted first) so that the caller
recomputes and a restart does not meet it again; a valid table of another configuration is
logged and simply replaced by the next :meth:`TableCache.store`.

Writing is atomic: :meth:`ValueTable.save` writes a temporary file and renames it, inside a
staging directory ``.staging-<pid>`` of this process; the finished file is then renamed into
place. A crash leaves at most that staging directory, which :meth:`TableCache.clean_stale`
removes at the next start (its process is gone), along with temporaries of older versions
(``.<table>.<random>.tmp`` in the cache directory, after ``stale_after`` seconds). Files and
directories are created as ``open()`` and ``mkdir()`` create them (0666 / 0777 less the
umask), so that other users of the machine can read the tables.

What the cache owns. The directory may be shared with other files (a user's folder): the cache
reads, evicts and cleans only the names it writes itself (:func:`owned_kind`): tables
``<problem>-<64 hex digits>.npz`` / ``.zarr`` and their ``.corrupt`` copies, staging
directories ``.staging-<digits>``, and the temporaries of those tables
(``.<table>.<random>.tmp``, ``.<table>.zarr.<pid>.<random>.tmp``, ``.<table>.zarr.old-<pid>``);
everything else is never touched, and symbolic links are never followed.

Chunked tables (issue 13, :mod:`reach_ros.core.chunked`) live beside them as
``<dir>/<problem>-<key>.zarr`` directories, written in place by
:func:`reach_ros.large.solve_chunked` (a temporary directory ``.<name>.<pid>.*.tmp``, published by
a rename; :meth:`TableCache.clean_stale` removes those of dead writers, and puts back an
older table that a writer killed between the two renames of the publication had set aside) and
read by
:meth:`TableCache.load_chunked`: the store must be complete, every chunk must pass its CRC
(:meth:`reach_ros.core.chunked.ChunkedTable.verify`) and the metadata and masks must match as
for ``.npz``; a defective store is moved aside like a file, so it is recomputed, not served.

The blocked engine needs a writable directory for its chunked tables; where the cache
directory is not writable, :meth:`TableCache.chunked_directory_for_writing` falls back (once,
logged) to a temporary directory of this process, removed by :meth:`TableCache.close`.

Size. With ``max_bytes``, :meth:`TableCache.trim` evicts the least recently used tables (by
modification time; a hit touches its file) until the cache's own files fit, never the tables
named in ``keep`` and never a chunked table open in this process
(:func:`reach_ros.core.chunked.open_table_paths`: one still being served).
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from .core.chunked import ChunkedTable, open_table_paths
from .core.problems import PROBLEMS
from .core.tables import (
    OPTIONAL_KEYS,
    TABLE_KEYS,
    TableFormatError,
    ValueTable,
    create_temp_dir,
)

Log = Callable[[str], None]
_LOGGER = logging.getLogger(__name__)
#: largest metadata string accepted (characters)
MAX_METADATA_CHARS = 1 << 20
#: suffix of files moved aside
CORRUPT_SUFFIX = ".corrupt"
_STAGING = ".staging-"

_TABLE = rf"(?:{'|'.join(PROBLEMS)})-[0-9a-f]{{64}}"
#: the names the cache writes, by kind (matched against the whole name)
_OWNED = {
    "table": re.compile(rf"{_TABLE}\.(?:npz|zarr)"),
    "corrupt": re.compile(rf"{_TABLE}\.(?:npz|zarr){re.escape(CORRUPT_SUFFIX)}"),
    "staging": re.compile(rf"{re.escape(_STAGING)}(?P<pid>[0-9]+)"),
    "file_tmp": re.compile(rf"\.{_TABLE}\.npz\.[A-Za-z0-9_]+\.tmp"),
    "store_tmp": re.compile(rf"\.{_TABLE}\.zarr\.(?P<pid>[0-9]+)\.[A-Za-z0-9_]+\.tmp"),
    "store_aside": re.compile(rf"\.(?P<table>{_TABLE}\.zarr)\.old-(?P<pid>[0-9]+)"),
}


def owned_kind(name: str) -> tuple[str, re.Match] | None:
    """What a directory entry called ``name`` is, if the cache wrote it: its kind (a key of
    the patterns above) and the match; None for anything else, which the cache never
    touches."""
    for kind, pattern in _OWNED.items():
        match = pattern.fullmatch(name)
        if match is not None:
            return kind, match
    return None


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/reach_ros``, or ``~/.cache/reach_ros``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "reach_ros"


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # a directory of ours found at start-up is left from a previous life
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def check_members(
    path: Path,
    grid_shape: tuple[int, ...] | None = None,
    horizon: int | None = None,
    n_actions: int | None = None,
) -> None:
    """Raise :class:`TableFormatError` unless ``path`` is a plausible table file (module
    docstring); reads only the zip directory and the ``.npy`` headers."""
    expected_kind = {"values": "f", "policy": "i", "actions": "f", "safe_mask": "b",
                     "target_mask": "b", "metadata": "U", "values_lower": "f",
                     "values_upper": "f", "policy_robust": "i"}
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
        names = sorted(i.filename for i in infos)
        required = {f"{k}.npy" for k in TABLE_KEYS}
        if not required <= set(names) <= required | {f"{k}.npy" for k in OPTIONAL_KEYS} \
                or len(names) != len(set(names)):
            raise TableFormatError(f"members {names[:8]} are not a table's")
        for info in infos:
            key = info.filename[: -len(".npy")]
            if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                raise TableFormatError(f"member {key} has compression {info.compress_type}")
            with zf.open(info) as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                elif version in ((2, 0), (3, 0)):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise TableFormatError(f"member {key}: npy format {version}")
            if dtype.hasobject or dtype.kind != expected_kind[key]:
                raise TableFormatError(f"member {key} has dtype {dtype}")
            nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
            if nbytes > info.file_size:
                raise TableFormatError(f"member {key} declares shape {shape} ({nbytes} bytes) "
                                       f"but holds {info.file_size} bytes")
            _check_shape(key, tuple(shape), dtype, grid_shape, horizon, n_actions)


def _check_shape(key, shape, dtype, grid_shape, horizon, n_actions) -> None:
    want: tuple | None = None
    if key in ("safe_mask", "target_mask") and grid_shape is not None:
        want = grid_shape
    elif key in ("values", "values_lower", "values_upper") and grid_shape is not None \
            and horizon is not None:
        want = (horizon + 1, *grid_shape)
    elif key in ("policy", "policy_robust") and grid_shape is not None and horizon is not None:
        want = (horizon, *grid_shape)
    elif key == "actions":
        if len(shape) != 2 or shape[1] > 16 or (n_actions is not None and shape[0] != n_actions):
            raise TableFormatError(f"member actions has shape {shape}")
    elif key == "metadata" and (shape != () or dtype.itemsize > 4 * MAX_METADATA_CHARS):
        raise TableFormatError(f"member metadata has shape {shape}, dtype {dtype}")
    if want is not None and shape != tuple(want):
        raise TableFormatError(f"member {key} has shape {shape}, expected {tuple(want)}")


class TableCache:
    """Tables on disk under ``directory`` (created on the first store)."""

    def __init__(self, directory: str | os.PathLike | None = None, log: Log | None = None,
                 max_bytes: int | None = None, stale_after: float = 600.0):
        self.directory = Path(directory) if directory else default_cache_dir()
        self._log = log or _LOGGER.warning
        self.max_bytes = max_bytes or None
        self.stale_after = stale_after
        self._fallback: Path | None = None

    def path(self, problem: str, key: str) -> Path:
        """Where the table of ``problem`` with cache key ``key`` lives."""
        return self.directory / f"{problem}-{key}.npz"

    def chunked_path(self, problem: str, key: str) -> Path:
        """Where the chunked table of ``problem`` with cache key ``key`` lives (in the
        temporary directory once the cache directory proved unwritable)."""
        return (self._fallback or self.directory) / f"{problem}-{key}.zarr"

    def chunked_path_for_writing(self, problem: str, key: str) -> Path:
        """Where the blocked engine writes the chunked table of ``problem`` with cache key
        ``key``: in the cache directory if a directory can be made there, else (logged,
        once) in a temporary directory of this process, so that the blocked engine runs
        without a writable cache as ``.npz`` tables do; :meth:`close` removes it."""
        if self._fallback is None:
            reason = self._unwritable_reason(f".{problem}-{key}.zarr.{os.getpid()}.")
            if reason is not None:
                self._fallback = create_temp_dir(Path(tempfile.gettempdir()), "reach_ros-tables-")
                self._log(f"cache: {self.directory} is not writable ({reason}); chunked "
                          f"tables of this run go to the temporary directory {self._fallback}"
                          " (removed at shutdown)")
        return self.chunked_path(problem, key)

    def _unwritable_reason(self, prefix: str) -> str | None:
        """Why no directory can be made in the cache directory, or None if one can (tried
        with a temporary store's name, which :meth:`clean_stale` removes if it is left)."""
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            create_temp_dir(self.directory, prefix, ".tmp").rmdir()
        except OSError as exc:
            return exc.strerror or str(exc)
        return None

    def close(self) -> None:
        """Remove the temporary directory of chunked tables, if one was needed; the tables
        in it must no longer be served."""
        if self._fallback is not None:
            shutil.rmtree(self._fallback, ignore_errors=True)
            self._fallback = None

    # -- reading --------------------------------------------------------------------------
    def load(
        self,
        problem: str,
        key: str,
        safe_mask: np.ndarray | None = None,
        target_mask: np.ndarray | None = None,
        horizon: int | None = None,
        n_actions: int | None = None,
    ) -> ValueTable | None:
        """The cached table, or None on a miss or a defective file (reason logged; an
        unreadable or implausible file is moved aside)."""
        path = self.path(problem, key)
        grid_shape = None if safe_mask is None else tuple(np.shape(safe_mask))

        def open_table() -> ValueTable:
            check_members(path, grid_shape, horizon, n_actions)
            return ValueTable.load(path)

        return self._read(path, "file", open_table, problem, key, safe_mask, target_mask)

    def load_chunked(
        self,
        problem: str,
        key: str,
        safe_mask: np.ndarray | None = None,
        target_mask: np.ndarray | None = None,
        horizon: int | None = None,
        n_actions: int | None = None,
    ) -> ChunkedTable | None:
        """The cached chunked table, or None on a miss or a defective store (reason logged;
        an incomplete, inconsistent or corrupt store is moved aside)."""
        path = self.chunked_path(problem, key)
        grid_shape = None if safe_mask is None else tuple(np.shape(safe_mask))

        def open_table() -> ChunkedTable:
            table = ChunkedTable(path, grid_shape=grid_shape)
            if horizon is not None and table.horizon != horizon:
                raise TableFormatError(f"horizon {table.horizon}, expected {horizon}")
            if n_actions is not None and len(table.actions) != n_actions:
                raise TableFormatError(f"{len(table.actions)} actions, expected {n_actions}")
            table.verify()
            return table

        return self._read(path, "chunked table", open_table, problem, key, safe_mask,
                          target_mask)

    def _read(self, path: Path, what: str, open_table, problem: str, key: str,
              safe_mask: np.ndarray | None, target_mask: np.ndarray | None):
        """``open_table()`` of a cached ``path``: None on a miss, on any defect (logged, the
        file moved aside) or on a table that does not match the request (logged)."""
        if not path.exists():
            return None
        try:
            table = open_table()
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:  # noqa: BLE001 - any defect of a file is a miss
            detail = str(exc).replace(f"{path}: ", "")
            if len(detail) > 300:
                detail = detail[:300] + "..."
            self._log(f"cache: ignoring defective {what} {path} ({type(exc).__name__}: "
                      f"{detail}); {self._move_aside(path)}; recomputing")
            return None
        reason = _mismatch(table, problem, key, safe_mask, target_mask)
        if reason is not None:
            self._log(f"cache: ignoring {path}: {reason}; recomputing")
            return None
        self._touch(path)
        return table

    def _move_aside(self, path: Path) -> str:
        aside = path.with_name(path.name + CORRUPT_SUFFIX)
        try:
            if aside.is_dir():
                shutil.rmtree(aside)
            os.replace(path, aside)
        except OSError as exc:
            try:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
            except OSError:
                return f"could not move it aside ({exc})"
            return "removed it"
        return f"moved it aside to {aside.name}"

    @staticmethod
    def _touch(path: Path) -> None:
        try:
            os.utime(path)
        except OSError:
            pass

    # -- writing --------------------------------------------------------------------------
    def store(self, problem: str, key: str, table: ValueTable) -> Path | None:
        """Write ``table`` atomically; returns the path, or None (reason logged) on failure."""
        if table.metadata.get("config_hash") != key:
            raise ValueError("table metadata config_hash does not match the cache key")
        path = self.path(problem, key)
        staging = self.directory / f"{_STAGING}{os.getpid()}"
        try:
            staged = table.save(staging / path.name)
            os.replace(staged, path)
        except OSError as exc:
            self._log(f"cache: cannot write {path} ({exc}); continuing without caching")
            return None
        finally:
            try:
                staging.rmdir()
            except OSError:
                pass
        return path

    # -- housekeeping ---------------------------------------------------------------------
    def clean_stale(self) -> list[Path]:
        """Remove what crashed writers of this cache left (module docstring, "What the cache
        owns"): staging directories and chunked tables' temporary stores of processes that
        are gone, old temporary files, and tables set aside by a publication that was cut
        short (put back where the table itself is missing); the paths removed. Nothing else
        in the directory is touched, and no entry stops the others from being cleaned."""
        removed: list[Path] = []
        try:
            entries = sorted(self.directory.iterdir())
        except OSError:
            return removed
        for entry in entries:
            try:
                if self._clean_entry(entry):
                    removed.append(entry)
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as exc:  # noqa: BLE001 - one odd entry must not stop a start-up
                self._log(f"cache: cannot remove stale {entry} ({type(exc).__name__}: {exc})")
        if removed:
            self._log(f"cache: removed {len(removed)} stale temporary file(s) left by an "
                      f"interrupted write: {', '.join(p.name for p in removed[:5])}")
        return removed

    def _clean_entry(self, entry: Path) -> bool:
        """Remove ``entry`` if it is a leftover of a crashed writer of this cache; whether it
        was removed."""
        owned = owned_kind(entry.name)
        if owned is None or entry.is_symlink():
            return False
        kind, match = owned
        if kind == "file_tmp":
            if entry.is_file() and time.time() - entry.stat().st_mtime > self.stale_after:
                entry.unlink()
                return True
            return False
        if kind not in ("staging", "store_tmp", "store_aside") or not entry.is_dir() \
                or _pid_alive(int(match["pid"])):
            return False
        if kind == "store_aside":
            table = entry.with_name(match["table"])
            if not table.exists():
                os.replace(entry, table)  # the last published table, checked when loaded
                self._log(f"cache: put back {table.name}, set aside by a publication that "
                          "did not finish")
                return False
        shutil.rmtree(entry)
        return True

    def files(self) -> list[tuple[Path, int, float]]:
        """(path, bytes, mtime) of the cached and moved-aside tables (``.npz`` files and
        chunked ``.zarr`` directories) of the cache directory and of its temporary one; only
        names the cache writes, no symbolic links."""
        out = []
        for directory in dict.fromkeys(d for d in (self.directory, self._fallback) if d):
            try:
                entries = list(directory.iterdir())
            except OSError:
                continue
            for entry in entries:
                owned = owned_kind(entry.name)
                if owned is None or owned[0] not in ("table", "corrupt") or entry.is_symlink():
                    continue
                try:
                    st = entry.stat()
                    size = sum(f.stat().st_size for f in entry.rglob("*") if f.is_file()) \
                        if entry.is_dir() else st.st_size
                except OSError:
                    continue
                out.append((entry, size, st.st_mtime))
        return out

    def trim(self, keep: Iterable[Path] = ()) -> list[Path]:
        """Evict least recently used tables until the cache fits ``max_bytes``; never
        ``keep`` and never a chunked table open in this process (one being served).
        Moved-aside files go first. The paths evicted."""
        if self.max_bytes is None:
            return []
        keep_set = {Path(p).absolute() for p in keep} | open_table_paths()
        files = self.files()
        total = sum(size for _, size, _ in files)
        evicted: list[Path] = []
        order = sorted(files, key=lambda f: (not f[0].name.endswith(CORRUPT_SUFFIX), f[2]))
        for path, size, _ in order:
            if total <= self.max_bytes:
                break
            if path.absolute() in keep_set:
                continue
            try:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
            except OSError as exc:
                self._log(f"cache: cannot evict {path} ({exc})")
                continue
            total -= size
            evicted.append(path)
        if evicted:
            self._log(f"cache: evicted {len(evicted)} least recently used file(s) to stay "
                      f"within {self.max_bytes / 2**20:g} MiB")
        if total > self.max_bytes:
            self._log(f"cache: the tables in use take {total / 2**20:.1f} MiB, more than the "
                      f"bound of {self.max_bytes / 2**20:g} MiB")
        return evicted


def _mismatch(table, problem: str, key: str, safe_mask: np.ndarray | None,
              target_mask: np.ndarray | None) -> str | None:
    """Why a readable table is not the one asked for, or None."""
    meta = table.metadata
    if meta.get("config_hash") != key:
        return f"its config_hash {str(meta.get('config_hash'))[:16]}... is not the key"
    if meta.get("problem") != problem:
        return f"it holds problem {meta.get('problem')!r}, not {problem!r}"
    if safe_mask is not None and not np.array_equal(table.safe_mask, safe_mask):
        return "its safe set differs from the configured one"
    if target_mask is not None and not np.array_equal(table.target_mask, target_mask):
        return "its target set differs from the configured one"
    return None
