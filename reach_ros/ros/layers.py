"""Map layers published and queried by the node, as int8 occupancy arrays.

Conventions: docs/design.md, section 3.

* ``risk``: ``ceil(100 (1 - V))`` clipped to 0..100, with a tolerance of :data:`RISK_TOL`
  percent so that floating-point noise in V = 1 (``1 - V`` a few ulps above 0) does not turn a
  certain cell into 1 %. Rounding is never in the safe direction beyond that tolerance: the
  published percentage is at least ``100 (1 - V) - RISK_TOL``.
* ``safe_set``: 0 inside Omega(p) = {x : V(x) >= p}, 100 outside (Nav2 keepout-mask style).

Tables with sound bounds (issue 9, docs/bounds.md) serve the same layers of V_low or V_up
(:data:`BOUNDS`, :func:`bound_values`): the *certified* risk map is ``risk_percent(V_low)`` and
the certified safe set Omega_low(p) = {V_low >= p} is ``safe_set_mask(V_low, p)``.
"""

from __future__ import annotations

import numpy as np

#: tolerance of the risk rounding, in percent (1e-9 % = 1e-11 in probability)
RISK_TOL = 1e-9

#: layer names accepted by ``query_map`` (aliases map to the canonical name)
LAYERS = {"risk": "risk", "risk_map": "risk", "safe_set": "safe_set"}

#: which value array a layer is made of: ``query_map``'s ``bound`` argument -> table attribute
BOUNDS = {"nominal": "values", "lower": "values_lower", "upper": "values_upper"}


def bound_values(table, bound: str, horizon: int) -> np.ndarray | None:
    """V (``nominal``), V_low (``lower``) or V_up (``upper``) of ``table`` at ``horizon`` steps
    remaining; None where the table has no such bound (``bounds.mode``)."""
    if bound == "nominal":
        return table.values_at(horizon)  # a chunked table reads one stage (issue 13)
    arr = getattr(table, BOUNDS[bound])
    if arr is None:
        return None
    return arr[table.horizon - horizon]


def risk_percent(values: np.ndarray) -> np.ndarray:
    """Risk map data: round-up of 100 (1 - V), as int8 in 0..100."""
    risk = np.ceil(100.0 * (1.0 - np.asarray(values, float)) - RISK_TOL)
    return np.clip(risk, 0, 100).astype(np.int8)


def safe_set_mask(values: np.ndarray, p: float) -> np.ndarray:
    """Safe-set mask data: 0 where V >= p, 100 elsewhere, as int8."""
    return np.where(np.asarray(values, float) >= p, 0, 100).astype(np.int8)


def layer_data(layer: str, values: np.ndarray, p: float) -> np.ndarray:
    """The int8 data of ``layer`` (a key of :data:`LAYERS`) for the value array ``values``."""
    name = LAYERS[layer]
    return risk_percent(values) if name == "risk" else safe_set_mask(values, p)
