"""``ValueTable``: value functions, policies, masks and metadata of one solved problem.

Layout (docs/design.md, section 3): ``values[k]`` is V_k, k = 0..N, shaped like the grid
(rows = y); interfaces speak of the horizon h = N - k, so V at horizon h is ``values[N - h]``.
``policy[k]`` is mu_k as an index into ``actions`` (-1 where no action matters).

Files are ``.npz`` with exactly the keys ``values``, ``policy``, ``actions``, ``safe_mask``,
``target_mask`` and ``metadata`` (a JSON string). Tables with sound bounds
(docs/bounds.md) also hold the optional ``values_lower``, ``values_upper`` and ``policy_robust``;
files without them load as before. Writes are atomic (temporary file in the same
directory, fsync, rename), so a crash mid-write never leaves a half file under the final name.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import secrets
import zipfile
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from .grid import Grid, axis_description

__all__ = [
    "ActionUnits",
    "OPTIONAL_KEYS",
    "TABLE_KEYS",
    "TableFormatError",
    "ValueTable",
    "base_metadata",
    "package_version",
    "stage_index",
    "table_summary",
]

TABLE_KEYS = ("values", "policy", "actions", "safe_mask", "target_mask", "metadata")
#: optional members: sound bounds V_low / V_up and the robust policy that attains them
OPTIONAL_KEYS = ("values_lower", "values_upper", "policy_robust")


class ActionUnits(StrEnum):
    """What a table's ``actions`` rows are (stored as ``metadata["action_units"]``)."""

    #: commanded headings as yaw in radians (from +x, counter-clockwise)
    YAW_RAD = "yaw_rad"
    #: the system's own inputs (e.g. accelerations)
    INPUT = "input"
    #: bare action indices
    INDEX = "index"


class TableFormatError(ValueError):
    """A table file is missing, truncated, corrupt or inconsistent."""


def package_version() -> str:
    """The installed ``reach_ros`` version.

    Returns
    -------
    str
        The version string.
    """
    from .. import __version__

    return __version__


def base_metadata(grid: Grid, problem: str, horizon: int, method: str) -> dict:
    """The metadata every solver writes: grid, axes, problem, horizon, method, version, time.

    ``axes`` names each state axis with its unit and periodicity
    (:func:`reach_ros.core.grid.axis_description`); ``values`` is laid out with these axes
    reversed after the stage axis, e.g. ``(N + 1, n_yaw, n_y, n_x)``.

    Parameters
    ----------
    grid : Grid
        The table's grid.
    problem : str
        The problem name.
    horizon : int
        N.
    method : str
        The solver (``dp``, ``lp``, ``lp-joint``, ``rbf``).

    Returns
    -------
    dict
        JSON-serialisable metadata.
    """
    return {
        "grid": grid.to_dict(),
        "axes": axis_description(grid),
        "problem": problem,
        "horizon": int(horizon),
        "method": method,
        "package_version": package_version(),
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def _fresh_name(directory: Path, prefix: str, suffix: str, create) -> Path:
    """``create(path)`` for a new random ``prefix<hex>suffix`` in ``directory``; the path."""
    for _ in range(100):
        path = Path(directory) / f"{prefix}{secrets.token_hex(6)}{suffix}"
        try:
            create(path)
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"no free temporary name {prefix}*{suffix} in {directory}")


def create_temp_file(directory: Path, prefix: str, suffix: str = "") -> tuple[int, Path]:
    """A new file in ``directory`` opened for writing, and its path. Unlike
    :func:`tempfile.mkstemp` (mode 0600) it is created as ``open()`` creates files, 0666 less
    the umask, so that the table it becomes is readable by the machine's other users."""
    box: list[int] = []
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    path = _fresh_name(directory, prefix, suffix, lambda p: box.append(os.open(p, flags, 0o666)))
    return box[0], path


def create_temp_dir(directory: Path, prefix: str, suffix: str = "") -> Path:
    """A new directory in ``directory``, created as ``mkdir()`` creates them (0777 less the
    umask, unlike :func:`tempfile.mkdtemp`'s 0700), for chunked tables' temporary stores."""
    return _fresh_name(directory, prefix, suffix, lambda p: os.mkdir(p, 0o777))


@dataclass
class ValueTable:
    """One solved problem: V_0..V_N, mu_0..mu_{N-1}, the actions and the sets it was solved on.

    ``action_units`` says what the rows of ``actions`` are; it is kept in
    ``metadata["action_units"]`` so that it survives :meth:`save`/:meth:`load` (None: read
    it from the metadata, default :attr:`ActionUnits.INDEX`).
    """

    values: np.ndarray
    policy: np.ndarray
    actions: np.ndarray
    safe_mask: np.ndarray
    target_mask: np.ndarray
    metadata: dict = field(default_factory=dict)
    action_units: ActionUnits | None = None
    #: certified bounds (:mod:`reach_ros.core.bounds`), shaped like ``values``
    values_lower: np.ndarray | None = None
    values_upper: np.ndarray | None = None
    #: the robust policy (shaped like ``policy``) that the lower bound's guarantee is for
    policy_robust: np.ndarray | None = None

    def __post_init__(self) -> None:
        units = self.action_units or self.metadata.get("action_units", ActionUnits.INDEX)
        try:
            self.action_units = ActionUnits(units)
        except ValueError:
            raise TableFormatError(f"unknown action_units {units!r}; expected one of "
                                   f"{[u.value for u in ActionUnits]}") from None
        self.metadata["action_units"] = self.action_units.value
        self.values = np.asarray(self.values, float)
        self.policy = np.asarray(self.policy, np.int16)
        self.actions = np.asarray(self.actions, float)
        if self.actions.ndim == 1:
            self.actions = self.actions[:, None]
        self.safe_mask = np.asarray(self.safe_mask, bool)
        self.target_mask = np.asarray(self.target_mask, bool)
        for name in ("values_lower", "values_upper"):
            if getattr(self, name) is not None:
                setattr(self, name, np.asarray(getattr(self, name), float))
        if self.policy_robust is not None:
            self.policy_robust = np.asarray(self.policy_robust, np.int16)
        self.validate()

    # -- structure ------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise :class:`TableFormatError` unless shapes, ranges and metadata are consistent."""
        if self.values.ndim < 2:
            raise TableFormatError(f"values must be (N+1, *grid), got shape {self.values.shape}")
        shape = self.values.shape[1:]
        n = self.values.shape[0] - 1
        if self.policy.shape != (n, *shape):
            raise TableFormatError(
                f"policy shape {self.policy.shape} does not match values {self.values.shape}"
            )
        for name in ("safe_mask", "target_mask"):
            if getattr(self, name).shape != shape:
                raise TableFormatError(f"{name} shape {getattr(self, name).shape} != grid {shape}")
        if not np.all(np.isfinite(self.values)):
            raise TableFormatError("values contain NaN or infinity")
        if self.values.size and (self.values.min() < 0.0 or self.values.max() > 1.0):
            raise TableFormatError("values lie outside [0, 1]")
        m = len(self.actions)
        if self.policy.size and (self.policy.min() < -1 or self.policy.max() >= m):
            raise TableFormatError(f"policy indices outside [-1, {m - 1}]")
        for name in ("values_lower", "values_upper"):
            arr = getattr(self, name)
            if arr is None:
                continue
            if arr.shape != self.values.shape:
                raise TableFormatError(f"{name} shape {arr.shape} != values {self.values.shape}")
            if not np.all(np.isfinite(arr)) or (arr.size and (arr.min() < 0 or arr.max() > 1)):
                raise TableFormatError(f"{name} must be finite and within [0, 1]")
        if self.policy_robust is not None and (
                self.policy_robust.shape != self.policy.shape or (self.policy_robust.size and (
                    self.policy_robust.min() < -1 or self.policy_robust.max() >= m))):
            raise TableFormatError("policy_robust must be shaped like policy with indices in "
                                   f"[-1, {m - 1}]")
        if "grid" in self.metadata:
            grid = Grid.from_dict(self.metadata["grid"])
            if grid.shape != shape:
                raise TableFormatError(f"metadata grid {grid.shape} does not match values {shape}")

    @property
    def horizon(self) -> int:
        """N, the number of steps of the problem."""
        return self.values.shape[0] - 1

    @property
    def grid(self) -> Grid:
        return Grid.from_dict(self.metadata["grid"])

    @property
    def problem(self) -> str:
        return str(self.metadata.get("problem", ""))

    def _stage(self, horizon: int, need_action: bool = False) -> int:
        return stage_index(horizon, self.horizon, need_action)

    def values_at(self, horizon: int) -> np.ndarray:
        """V at ``horizon`` steps remaining, ``values[N - horizon]``."""
        return self.values[self._stage(horizon)]

    def policy_at(self, horizon: int) -> np.ndarray:
        """The action indices to apply with ``horizon`` >= 1 steps remaining."""
        return self.policy[self._stage(horizon, need_action=True)]

    # -- lookups --------------------------------------------------------------------------
    def value_at(self, points: np.ndarray, horizon: int, outside: float = 0.0) -> np.ndarray:
        """V at continuous points (value of the containing cell); ``outside`` off the grid."""
        idx = self.grid.cell_index(points)
        flat = self.values_at(horizon).reshape(-1)
        return np.where(idx >= 0, flat[np.maximum(idx, 0)], outside)

    def action_index_at(self, points: np.ndarray, horizon: int) -> np.ndarray:
        """Optimal action index at continuous points; -1 off the grid or where none matters."""
        idx = self.grid.cell_index(points)
        flat = self.policy_at(horizon).reshape(-1)
        return np.where(idx >= 0, flat[np.maximum(idx, 0)], -1)

    def level_set(self, p: float, horizon: int) -> np.ndarray:
        """Omega(p) = {x : V(x) >= p} at ``horizon`` as a boolean grid mask."""
        if not (np.isfinite(p) and 0.0 <= p <= 1.0):
            raise ValueError(f"threshold p must be in [0, 1], got {p}")
        return self.values_at(horizon) >= p

    # -- persistence ----------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the table atomically as ``.npz`` (see module docstring)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = create_temp_file(path.parent, f".{path.name}.", ".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(
                    fh,
                    values=self.values,
                    policy=self.policy,
                    actions=self.actions,
                    safe_mask=self.safe_mask,
                    target_mask=self.target_mask,
                    metadata=np.array(json.dumps(self.metadata, sort_keys=True)),
                    **{k: getattr(self, k) for k in OPTIONAL_KEYS
                       if getattr(self, k) is not None},
                )
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ValueTable:
        """Read and validate a table; any defect raises :class:`TableFormatError`."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                keys = set(data.files)
                if not set(TABLE_KEYS) <= keys <= set(TABLE_KEYS) | set(OPTIONAL_KEYS):
                    raise TableFormatError(
                        f"{path}: keys {sorted(keys)} differ from the expected {list(TABLE_KEYS)}"
                        f" (and optionally {list(OPTIONAL_KEYS)})"
                    )
                arrays = {k: data[k] for k in sorted(keys)}
        except TableFormatError:
            raise
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
            raise TableFormatError(f"{path}: not a readable table file ({exc})") from exc
        try:
            metadata = json.loads(str(arrays.pop("metadata")))
        except json.JSONDecodeError as exc:
            raise TableFormatError(f"{path}: metadata is not valid JSON ({exc})") from exc
        if not isinstance(metadata, dict):
            raise TableFormatError(f"{path}: metadata must be a JSON object")
        try:
            return cls(metadata=metadata, **arrays)
        except TableFormatError as exc:
            raise TableFormatError(f"{path}: {exc}") from exc

    def summary(self) -> dict:
        """Fractions of the safe set with V_0 >= 0.5 / 0.9 / 0.99, and other headline numbers."""
        return table_summary(self.problem, self.horizon, self.values[0], self.safe_mask,
                             self.target_mask)


def table_summary(problem: str, horizon: int, v0: np.ndarray, safe: np.ndarray,
                  target: np.ndarray) -> dict:
    """The headline numbers of a table (in memory or chunked) from its V_0.

    Parameters
    ----------
    problem : str
        The problem's name.
    horizon : int
        N.
    v0 : numpy.ndarray
        V_0, grid-shaped.
    safe, target : numpy.ndarray
        The safe and target masks.

    Returns
    -------
    dict
        Problem, horizon, grid shape, set sizes, max V_0 and the fractions of the safe set
        with V_0 >= 0.5 / 0.9 / 0.99.
    """
    n_safe = max(1, int(safe.sum()))
    return {
        "problem": problem,
        "horizon": horizon,
        "grid_shape": list(v0.shape),
        "safe_cells": int(safe.sum()),
        "target_cells": int(target.sum()),
        "max_value": float(v0.max()) if v0.size else 0.0,
        **{f"frac_safe_V0_ge_{p}": float(((v0 >= p) & safe).sum() / n_safe)
           for p in (0.5, 0.9, 0.99)},
    }


def stage_index(horizon: int, n: int, need_action: bool = False) -> int:
    """The stage k = N - h of ``horizon`` h (steps remaining), checked against N.

    Parameters
    ----------
    horizon : int
        Steps remaining, 0..N (1..N where an action is asked for).
    n : int
        The table's horizon N.
    need_action : bool
        Whether the stage must have a policy (h >= 1).

    Returns
    -------
    int
        The stage index into ``values`` (and, for h >= 1, ``policy``).
    """
    if isinstance(horizon, bool) or int(horizon) != horizon:
        raise ValueError(f"horizon must be an integer, got {horizon!r}")
    h = int(horizon)
    low = 1 if need_action else 0
    if not low <= h <= n:
        raise ValueError(f"horizon must be in [{low}, {n}], got {h}")
    return n - h
