"""``query_map`` requests: ``map_url`` strings such as ``safe_set?p=0.99&horizon=20``.

Grammar: ``<layer>[?<key>=<value>[&<key>=<value>...]]`` with layer ``risk`` (alias
``risk_map``) or ``safe_set``; keys ``horizon`` (integer steps remaining, 0..N; default: the
``default_horizon`` parameter) and, for ``safe_set`` only, ``p`` (threshold in [0, 1]; default:
the ``threshold`` parameter). :func:`parse_map_url` raises :class:`QueryError` whose ``kind``
is ``"unknown_layer"`` or ``"bad_argument"``; the node answers those with LoadMap's
``RESULT_MAP_DOES_NOT_EXIST`` and ``RESULT_INVALID_MAP_METADATA``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .layers import LAYERS


class QueryError(ValueError):
    """A ``map_url`` that names no layer (``kind="unknown_layer"``) or has bad arguments."""

    def __init__(self, kind: str, reason: str):
        super().__init__(reason)
        self.kind = kind
        self.reason = reason


@dataclass(frozen=True)
class MapQuery:
    """A parsed query: canonical layer name, horizon and threshold."""

    layer: str
    horizon: int
    p: float


def parse_horizon(text: str, max_horizon: int) -> int:
    """An integer horizon in [0, max_horizon] from text, else :class:`QueryError`."""
    try:
        h = int(text.strip())
    except ValueError:
        raise QueryError("bad_argument", f"horizon must be an integer, got {text!r}") from None
    if not 0 <= h <= max_horizon:
        raise QueryError("bad_argument", f"horizon must be in [0, {max_horizon}], got {h}")
    return h


def parse_p(text: str) -> float:
    """A threshold in [0, 1] from text, else :class:`QueryError`."""
    try:
        p = float(text.strip())
    except ValueError:
        raise QueryError("bad_argument", f"p must be a number, got {text!r}") from None
    if not (math.isfinite(p) and 0.0 <= p <= 1.0):
        raise QueryError("bad_argument", f"p must be in [0, 1], got {text.strip()}")
    return p


def parse_map_url(url: str, default_horizon: int, default_p: float, max_horizon: int) -> MapQuery:
    """Parse a ``map_url`` (see the module docstring)."""
    layer_text, _, query = url.strip().partition("?")
    layer = LAYERS.get(layer_text.strip())
    if layer is None:
        known = ", ".join(sorted(LAYERS))
        raise QueryError("unknown_layer", f"unknown layer {layer_text!r}; known: {known}")
    args: dict[str, str] = {}
    for part in query.split("&") if query else []:
        key, eq, value = part.partition("=")
        key = key.strip()
        if not eq or not key:
            raise QueryError("bad_argument", f"argument {part!r} is not key=value")
        if key in args:
            raise QueryError("bad_argument", f"argument {key!r} given twice")
        args[key] = value
    allowed = {"horizon", "p"} if layer == "safe_set" else {"horizon"}
    extra = sorted(set(args) - allowed)
    if extra:
        raise QueryError(
            "bad_argument",
            f"layer {layer!r} takes {' and '.join(sorted(allowed))}, not {extra[0]!r}",
        )
    horizon = parse_horizon(args["horizon"], max_horizon) if "horizon" in args else default_horizon
    p = parse_p(args["p"]) if "p" in args else default_p
    return MapQuery(layer, horizon, p)
