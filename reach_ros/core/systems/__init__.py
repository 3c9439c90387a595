"""Discrete-time stochastic systems x' = f(x, u, w) with a finite action set.

One module per model, each declaring what it supports (:class:`Capabilities`, on the class)
and, where the parameters file can name it, how it is built (its ``SPEC``,
:class:`SystemSpec`). :data:`SYSTEMS` lists the configurable ones by ``system.type``; a new
model is a new module here plus one entry in it (docs/design.md, "Adding a system").

Models keep their own conventions (the heading robot the paper's heading theta);
:mod:`reach_ros.frames` converts at the interface.
"""

from __future__ import annotations

from . import heading_robot, linear, point_robot, unicycle
from .base import FEATURES, Capabilities, System, SystemSpec
from .callable import CallableSystem
from .heading_robot import HeadingRobot
from .linear import DoubleIntegrator, LinearGaussian, double_integrator
from .point_robot import PointRobot
from .unicycle import Unicycle

__all__ = [
    "FEATURES",
    "SYSTEMS",
    "CallableSystem",
    "Capabilities",
    "DoubleIntegrator",
    "HeadingRobot",
    "LinearGaussian",
    "PointRobot",
    "System",
    "SystemSpec",
    "Unicycle",
    "double_integrator",
    "system_spec",
]

#: the models a parameters file can name, by ``system.type``
SYSTEMS: dict[str, SystemSpec] = {
    spec.name: spec
    for spec in (heading_robot.SPEC, linear.SPEC, unicycle.SPEC, point_robot.SPEC)
}


def system_spec(name: str) -> SystemSpec:
    """The configurable system named ``name`` (a ``system.type`` value).

    Parameters
    ----------
    name : str
        One of :data:`SYSTEMS`.

    Returns
    -------
    SystemSpec
        Its declaration.

    Raises
    ------
    KeyError
        An unknown name (the parameters' validation refuses it first).
    """
    return SYSTEMS[name]
