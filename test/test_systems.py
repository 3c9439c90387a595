"""Every configurable system declares what it supports, and every refusal comes from that
declaration: the parameters' validation, the engine choice and the sound bounds all read the
system's :class:`reach_ros.core.systems.Capabilities`."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ros.config import SYSTEM_TYPES, ConfigError, validate
from reach_ros.core.bounds import BoundError, check_bounds_system
from reach_ros.core.systems import SYSTEMS, CallableSystem, system_spec
from reach_ros.limits import configured_engine, grid_counts
from reach_ros.model import build_grid, build_model, build_system, solve

TINY = {"grid.size": [4.0, 3.0], "grid.resolution": 1.0, "grid.yaw_bins": 4, "horizon": 2,
        "default_horizon": 2, "kernel.samples": 50, "rbf.centres": [3, 3], "rbf.states": 30,
        "rbf.inputs": 2, "rbf.noise_samples": 2}


def tiny(name: str, **changes) -> dict:
    return {**TINY, "system.type": name, **changes}


def test_every_configurable_system_is_registered_with_the_schema():
    assert SYSTEM_TYPES == tuple(SYSTEMS)
    assert {"heading_robot", "double_integrator", "unicycle", "point_robot"} <= set(SYSTEMS)


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_each_system_builds_from_its_defaults_and_solves(name):
    cfg = validate(tiny(name))
    spec = system_spec(name)
    system = build_system(cfg)
    assert isinstance(system, spec.model)
    assert system.n_actions == spec.count_actions(cfg)
    grid = build_grid(cfg)
    assert grid.counts == grid_counts(cfg)
    assert (grid.ndim == 3) == spec.capabilities.heading_axis
    table = solve(build_model(cfg), "reach_avoid_max")
    assert table.values.shape == (3, *grid.shape)
    assert table.action_units is spec.capabilities.action_units


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_each_declared_kernel_method_builds_and_the_others_are_refused(name):
    caps = system_spec(name).capabilities
    for method in ("auto", "stencil", "monte_carlo", "quadrature"):
        if method in caps.kernel_methods:
            assert build_model(validate(tiny(name, **{"kernel.method": method}))).kernel
        else:
            with pytest.raises(ConfigError, match=f"kernel.method.*{name}"):
                validate(tiny(name, **{"kernel.method": method}))


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_rbf_bounds_and_blocked_dp_are_refused_exactly_where_declared(name):
    caps = system_spec(name).capabilities
    asks = {"rbf": ("method", {"method": "rbf"}),
            "bounds": ("bounds.mode", {"bounds.mode": "lower", "safety.path": "landing"})}
    for feature, (param, changes) in asks.items():
        why = caps.refusal(feature)
        if why is None:
            validate(tiny(name, **changes))
        else:
            with pytest.raises(ConfigError, match=param) as err:
                validate(tiny(name, **changes))
            assert why in str(err.value)
    blocked = validate(tiny(name, **{"compute.engine": "blocked"}))
    if caps.refusal("blocked_dp") is None:
        assert configured_engine(blocked, 12) == "blocked"
    else:
        with pytest.raises(ConfigError, match="compute.engine") as err:
            configured_engine(blocked, 12)
        assert caps.refusal("blocked_dp") in str(err.value)


def test_sound_bounds_refuse_a_callable_system_with_its_declared_reason():
    system = CallableSystem(lambda x, u, w: x + u, lambda rng, n: np.zeros((n, 2)),
                            [[0.0, 0.0]])
    with pytest.raises(BoundError) as err:
        check_bounds_system(system)
    assert CallableSystem.capabilities.refusal("bounds") in str(err.value)


def test_an_unknown_feature_is_a_programming_error():
    with pytest.raises(ValueError, match="unknown feature"):
        system_spec("point_robot").capabilities.refusal("teleport")


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_the_shield_is_refused_exactly_where_declared(name):
    pytest.importorskip("rclpy")
    from reach_ros.ros.shield_node import check_table_config

    why = system_spec(name).capabilities.refusal("shield")
    cfg = validate(tiny(name))
    if why is None:
        check_table_config(cfg)
    else:
        with pytest.raises(ConfigError, match="system.type") as err:
            check_table_config(cfg)
        assert why in str(err.value)


def test_only_the_unicycle_and_no_callable_system_supports_the_shield():
    supported = {n for n in SYSTEMS if system_spec(n).capabilities.refusal("shield") is None}
    assert supported == {"unicycle"}
    assert CallableSystem.capabilities.refusal("shield")
