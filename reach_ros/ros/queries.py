"""``query_map`` requests: ``map_url`` strings such as ``safe_set?p=0.99&horizon=20``.

Grammar: ``<layer>[?<key>=<value>[&<key>=<value>...]]`` with layer ``risk`` (alias
``risk_map``) or ``safe_set``; keys ``horizon`` (integer steps remaining, 0..N; default: the
``default_horizon`` parameter) and, for ``safe_set`` only, ``p`` (threshold in [0, 1]; default:
the ``threshold`` parameter), and for both ``bound`` (``nominal``, the default: the table's V;
``lower``: the certified V_low; ``upper``: V_up; docs/bounds.md). :func:`parse_map_url`
raises :class:`QueryError` whose ``kind`` is ``"unknown_layer"`` or ``"bad_argument"``; the
node answers those with LoadMap's
``RESULT_MAP_DOES_NOT_EXIST`` and ``RESULT_INVALID_MAP_METADATA``. A ``bound`` the served table
does not have (``bounds.mode`` none, or ``upper`` with ``lower``) is checked by the server
against the table, and answered ``RESULT_MAP_DOES_NOT_EXIST`` (the map does not exist there).

On an (x, y, yaw) table (``heading_table``; docs/node.md, "Robots with a heading") both layers
also take ``yaw`` (radians, REP 103, any finite value: it wraps; the slice of its yaw bin) or
``heading`` (``best``, the default, or ``worst``: the reduction over yaw of
:mod:`reach_ros.ros.headings`), not both; a 2-D table refuses them (``bad_argument``).

Numbers are plain ASCII: ``int()`` and ``float()`` would also take other scripts' digits
(``'١٠'``) and underscores (``'1_0'``), which no other ROS tool reads as numbers.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .headings import HEADINGS
from .layers import BOUNDS, LAYERS


class QueryError(ValueError):
    """A ``map_url`` that names no layer (``kind="unknown_layer"``) or has bad arguments."""

    def __init__(self, kind: str, reason: str):
        super().__init__(reason)
        self.kind = kind
        self.reason = reason


@dataclass(frozen=True)
class MapQuery:
    """A parsed query: canonical layer name, horizon, threshold and which bound; on a heading
    table either a ``yaw`` (radians) or a ``heading`` reduction (``best`` / ``worst``)."""

    layer: str
    horizon: int
    p: float
    bound: str = "nominal"
    yaw: float | None = None
    heading: str | None = None


_INTEGER = re.compile(r"[+-]?[0-9]+\Z", re.ASCII)
_NUMBER = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?\Z", re.ASCII)
_SPECIAL = frozenset({"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity",
                      "-infinity"})


def _shown(text: str, limit: int = 40) -> str:
    return repr(text) if len(text) <= limit else f"{text[:limit]!r}... ({len(text)} chars)"


def parse_horizon(text: str, max_horizon: int) -> int:
    """An integer horizon in [0, max_horizon] from text, else :class:`QueryError`."""
    t = text.strip()
    if not _INTEGER.match(t) or len(t) > 20:
        raise QueryError("bad_argument",
                         f"horizon must be an integer (ASCII digits), got {_shown(text)}")
    h = int(t)
    if not 0 <= h <= max_horizon:
        raise QueryError("bad_argument", f"horizon must be in [0, {max_horizon}], got {h}")
    return h


def parse_p(text: str) -> float:
    """A threshold in [0, 1] from text, else :class:`QueryError`."""
    t = text.strip()
    if not (_NUMBER.match(t) or t.lower() in _SPECIAL) or len(t) > 64:
        raise QueryError("bad_argument", f"p must be a number (ASCII), got {_shown(text)}")
    p = float(t)
    if not (math.isfinite(p) and 0.0 <= p <= 1.0):
        raise QueryError("bad_argument", f"p must be in [0, 1], got {t}")
    return p


def parse_yaw(text: str) -> float:
    """A finite yaw in radians from text, else :class:`QueryError`."""
    t = text.strip()
    if not _NUMBER.match(t) or len(t) > 64 or not math.isfinite(float(t)):
        raise QueryError("bad_argument",
                         f"yaw must be a finite number of radians (ASCII), got {_shown(text)}")
    return float(t)


def parse_map_url(url: str, default_horizon: int, default_p: float, max_horizon: int,
                  heading_table: bool = False) -> MapQuery:
    """Parse a ``map_url`` (see the module docstring); ``heading_table``: the table has a yaw
    axis (``yaw`` / ``heading`` allowed, ``heading`` defaulting to ``best``)."""
    layer_text, _, query = url.strip().partition("?")
    layer = LAYERS.get(layer_text.strip())
    if layer is None:
        known = ", ".join(sorted(LAYERS))
        raise QueryError("unknown_layer",
                         f"unknown layer {_shown(layer_text)}; known: {known}")
    args: dict[str, str] = {}
    for part in query.split("&") if query else []:
        key, eq, value = part.partition("=")
        key = key.strip()
        if not eq or not key:
            raise QueryError("bad_argument", f"argument {_shown(part)} is not key=value")
        if key in args:
            raise QueryError("bad_argument", f"argument {_shown(key)} given twice")
        args[key] = value
    allowed = {"horizon", "p", "bound"} if layer == "safe_set" else {"horizon", "bound"}
    if heading_table:
        allowed |= {"yaw", "heading"}
    extra = sorted(set(args) - allowed)
    if extra:
        why = ("; yaw and heading need an (x, y, yaw) table" if extra[0] in ("yaw", "heading")
               else "")
        raise QueryError(
            "bad_argument",
            f"layer {layer!r} takes {', '.join(sorted(allowed))}, not {_shown(extra[0])}{why}",
        )
    yaw = heading = None
    if heading_table:
        if "yaw" in args and "heading" in args:
            raise QueryError("bad_argument", "give yaw (a slice) or heading (best / worst), "
                             "not both")
        if "yaw" in args:
            yaw = parse_yaw(args["yaw"])
        else:
            heading = args.get("heading", "best").strip()
            if heading not in HEADINGS:
                raise QueryError("bad_argument", f"heading must be one of "
                                 f"{', '.join(HEADINGS)}, got {_shown(args['heading'])}")
    bound = args.get("bound", "nominal").strip()
    if bound not in BOUNDS:
        raise QueryError("bad_argument", f"bound must be one of {', '.join(BOUNDS)}, got "
                         f"{_shown(args['bound'])}")
    horizon = parse_horizon(args["horizon"], max_horizon) if "horizon" in args else default_horizon
    p = parse_p(args["p"]) if "p" in args else default_p
    return MapQuery(layer, horizon, p, bound, yaw, heading)
