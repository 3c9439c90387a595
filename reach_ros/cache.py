"""On-disk cache of solved tables, keyed by the hash of everything a table depends on.

A table of one problem is stored as ``<dir>/<problem>-<key>.npz`` where ``key`` is
:func:`reach_ros.model.table_key` (configuration, environment map, package version). A file is
served only if it loads as a valid :class:`ValueTable`, its metadata names the same problem and
``config_hash`` equals the key, and (when given) its safe/target masks equal the model's;
anything else is reported through ``log`` and treated as a miss, so the caller recomputes and
the next :meth:`TableCache.store` replaces the bad file. Writes go through
:meth:`ValueTable.save`, which is atomic (temporary file + fsync + rename): a crash mid-write
leaves at most a hidden ``.*.tmp`` file that is never read.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .core.tables import TableFormatError, ValueTable

Log = Callable[[str], None]
_LOGGER = logging.getLogger(__name__)


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/reach_ros``, or ``~/.cache/reach_ros``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "reach_ros"


class TableCache:
    """Tables on disk under ``directory`` (created on the first store)."""

    def __init__(self, directory: str | os.PathLike | None = None, log: Log | None = None):
        self.directory = Path(directory) if directory else default_cache_dir()
        self._log = log or _LOGGER.warning

    def path(self, problem: str, key: str) -> Path:
        """Where the table of ``problem`` with cache key ``key`` lives."""
        return self.directory / f"{problem}-{key}.npz"

    def load(
        self,
        problem: str,
        key: str,
        safe_mask: np.ndarray | None = None,
        target_mask: np.ndarray | None = None,
    ) -> ValueTable | None:
        """The cached table, or None on a miss or a defective file (reason logged)."""
        path = self.path(problem, key)
        if not path.exists():
            return None
        try:
            table = ValueTable.load(path)
        except TableFormatError as exc:
            self._log(f"cache: ignoring defective file ({exc}); recomputing")
            return None
        meta = table.metadata
        reason = None
        if meta.get("config_hash") != key:
            reason = f"its config_hash {str(meta.get('config_hash'))[:16]}... is not the key"
        elif meta.get("problem") != problem:
            reason = f"it holds problem {meta.get('problem')!r}, not {problem!r}"
        elif safe_mask is not None and not np.array_equal(table.safe_mask, safe_mask):
            reason = "its safe set differs from the configured one"
        elif target_mask is not None and not np.array_equal(table.target_mask, target_mask):
            reason = "its target set differs from the configured one"
        if reason is not None:
            self._log(f"cache: ignoring {path}: {reason}; recomputing")
            return None
        return table

    def store(self, problem: str, key: str, table: ValueTable) -> Path | None:
        """Write ``table`` atomically; returns the path, or None (reason logged) on failure."""
        if table.metadata.get("config_hash") != key:
            raise ValueError("table metadata config_hash does not match the cache key")
        path = self.path(problem, key)
        try:
            return table.save(path)
        except OSError as exc:
            self._log(f"cache: cannot write {path} ({exc}); continuing without caching")
            return None
