"""The coarse unicycle room the shield tests share (1 m cells, 16 yaw bins, horizon 40)."""

from __future__ import annotations

from pathlib import Path

from reach_ros.config import load_params_file

REPO = Path(__file__).resolve().parents[1]
#: config/unicycle_room.yaml coarsened: seconds to compute
COARSE = {"grid.resolution": 1.0, "grid.yaw_bins": 16, "horizon": 40, "default_horizon": 40}


def coarse_config(**changes):
    """The coarse unicycle room's validated configuration (with ``changes``)."""
    cfg = load_params_file(REPO / "config" / "unicycle_room.yaml")
    return cfg.replace(**{**COARSE, **changes})


def coarse_shield_tables(**changes):
    """(model, ShieldTables) of the coarse room's reach_avoid_max table."""
    from reach_ros.model import build_model, solve
    from reach_ros.shield.query import OneStep
    from reach_ros.shield.shield import ShieldTables

    model = build_model(coarse_config(**changes))
    table = solve(model, "reach_avoid_max")
    return model, ShieldTables(table, OneStep(model.kernel), model.system.actions)
