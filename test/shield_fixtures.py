"""The coarse unicycle room the shield tests share (1 m cells, 16 yaw bins, horizon 40)."""

from __future__ import annotations

from pathlib import Path

from reach_ros.config import load_params_file

REPO = Path(__file__).resolve().parents[1]
#: config/unicycle_room.yaml coarsened: seconds to compute. The shield's logic is tested at a
#: 0.5 s step (a closed-loop episode of 40 steps is 20 s of simulated time; the shipped 3 s
#: decision period is the same code with another ``dt``, run by ``bench --suite shield``)
COARSE = {"grid.resolution": 1.0, "grid.yaw_bins": 16, "horizon": 40, "default_horizon": 40,
          "system.dt": 0.5, "plan.step_period": 0.5}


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
