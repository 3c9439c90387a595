"""Solver settings objects: one dataclass per solver, overridable by keyword."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any, TypeVar

__all__ = ["resolve_settings"]

S = TypeVar("S")


def resolve_settings(cls: type[S], settings: S | None, overrides: dict[str, Any]) -> S:
    """``settings`` (default ``cls()``) with some of its fields replaced.

    Parameters
    ----------
    cls : type
        The settings dataclass.
    settings : object or None
        An instance of ``cls``, or None for the defaults.
    overrides : dict
        Field name -> new value (``TypeError`` for a name that is not a field).

    Returns
    -------
    object
        The resolved settings (a new instance where anything was overridden).
    """
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise TypeError(f"unknown {cls.__name__} field {unknown[0]!r}; expected one of "
                        f"{', '.join(sorted(names))}")
    base = settings if settings is not None else cls()
    return replace(base, **overrides) if overrides else base
