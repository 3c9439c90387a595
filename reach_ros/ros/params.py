"""The parameter schema as ROS 2 parameters: descriptors, declaration, reading, file checks.

Every entry of :data:`reach_ros.config.PARAMETERS` is declared with a ``ParameterDescriptor``
(description, read-only where a change would need a recompute, integer/floating-point ranges,
the expected type and choices as ``additional_constraints``). All are declared with
``dynamic_typing=True`` so that ``1`` for a double (or ``[0, 0]`` for a list of doubles) in a
parameters file is not rejected by rclpy; instead the values are checked by
:func:`reach_ros.config.validate`, whose :class:`ConfigError` names the parameter. rcl reads an
empty list (``[]``) in a parameters file as "not set"; an array parameter that is not set is
``[]``.

Before ``rclpy.init`` the node checks each ``--params-file`` itself with
:func:`reach_ros.config.load_params_file`, which rclpy does not do: rclpy silently ignores an
unknown (e.g. misspelt) name, and a file without a section for the node.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..config import (
    BOUNDED_BY,
    NODE_NAME,
    PARAMETERS,
    SPECS,
    ConfigError,
    ParamSpec,
    ReachConfig,
    SectionError,
    bounded_expected,
    flatten,
    load_params_file,
    validate,
)

__all__ = ["SectionError", "ParamsFiles", "check_params_files", "declare", "descriptor"]

_INT_BOUND = 2**63 - 1
#: the configuration's source text when no parameters file is given
DEFAULT_SOURCE = "ROS parameters"


def descriptor(spec: ParamSpec, max_horizon: int | None = None) -> ParameterDescriptor:
    """The ROS descriptor of one schema entry (``max_horizon`` caps ``default_horizon``)."""
    notes = [f"expected {spec.expected()}"]
    if spec.read_only:
        notes.append("read-only: changing it needs a restart (the tables depend on it)")
    else:
        notes.append("can be changed at run time")
    desc = ParameterDescriptor(
        name=spec.name,
        description=spec.description,
        read_only=spec.read_only,
        dynamic_typing=True,
    )
    if spec.kind in ("int", "double") and (spec.minimum is not None or spec.maximum is not None):
        lo, hi = spec.minimum, spec.maximum
        if spec.name in BOUNDED_BY and max_horizon is not None:
            hi = max_horizon
        if spec.kind == "int":
            desc.integer_range = [IntegerRange(
                from_value=int(lo) if lo is not None else -_INT_BOUND,
                to_value=int(hi) if hi is not None else _INT_BOUND,
                step=0,
            )]
        else:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(lo) if lo is not None else -sys.float_info.max,
                to_value=float(hi) if hi is not None else sys.float_info.max,
                step=0.0,
            )]
    desc.additional_constraints = "; ".join(notes)
    return desc


def _plain(spec: ParamSpec, value: Any) -> Any:
    """A declared parameter's value as plain Python (None for arrays: [])."""
    if value is None:
        return [] if spec.kind.endswith("_array") else spec.default
    if spec.kind.endswith("_array") and not isinstance(value, (str, bytes)):
        try:
            return list(value)
        except TypeError:
            return value
    return value


def declare(node: Node, source: str) -> dict[str, Any]:
    """Declare every schema parameter on ``node``; their values (overrides applied)."""
    values: dict[str, Any] = {}
    for spec in PARAMETERS:
        max_h = values.get("horizon") if isinstance(values.get("horizon"), int) else None
        default = None if spec.kind.endswith("_array") and not spec.default else spec.default
        try:
            param = node.declare_parameter(spec.name, default, descriptor(spec, max_h))
        except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
            override = getattr(node, "_parameter_overrides", {}).get(spec.name)
            expected = spec.expected()
            if spec.name in BOUNDED_BY and max_h is not None:
                expected = bounded_expected(spec, max_h)
            raise ConfigError(source, spec.name, expected,
                              override.value if override is not None else str(exc)) from None
        values[spec.name] = _plain(spec, param.value)
    return values


def read_config(node: Node, source: str, base_dir: Path) -> ReachConfig:
    """Declare the parameters and validate them into a :class:`ReachConfig`."""
    return validate(declare(node, source), source, base_dir)


def parameter_values(params: Sequence[Parameter]) -> dict[str, Any]:
    """``{name: plain value}`` of parameters being set (for validation)."""
    out = {}
    for p in params:
        spec = SPECS.get(p.name)
        out[p.name] = _plain(spec, p.value) if spec is not None else p.value
    return out


def ros_args(argv: Sequence[str]) -> list[str]:
    """The arguments inside ``--ros-args ... [--]`` blocks."""
    out: list[str] = []
    inside = False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
        elif arg == "--" and inside:
            inside = False
        elif inside:
            out.append(arg)
    return out


def params_files(argv: Sequence[str]) -> list[Path]:
    """The ``--params-file`` paths given in the ROS arguments."""
    args = ros_args(argv)
    return [Path(args[i + 1]) for i, a in enumerate(args[:-1]) if a == "--params-file"]


def node_name(argv: Sequence[str]) -> str:
    """The node name after a ``-r [node:]__node:=name`` remap, else :data:`NODE_NAME`."""
    args = ros_args(argv)
    name = NODE_NAME
    for i, a in enumerate(args[:-1]):
        if a in ("-r", "--remap"):
            lhs, _, rhs = args[i + 1].partition(":=")
            if lhs.split(":")[-1] == "__node" and rhs:
                name = rhs
    return name


@dataclass(frozen=True)
class ParamsFiles:
    """What the ``--params-file`` arguments hold for this node."""

    source: str  # text naming the files (for messages)
    base_dir: Path  # where relative paths in the parameters resolve
    names: frozenset[str]  # the parameters the files set
    sections: tuple[str, ...] = ()  # the section keys that held them


def _section_names(path: Path, node: str) -> tuple[str | None, set[str]]:
    doc = yaml.safe_load(path.read_text())
    for key in (node, f"/{node}", f"/**/{node}", "/**", "**"):
        if key in doc:
            return key, set(flatten(doc[key]["ros__parameters"]))
    return None, set()


def check_params_files(argv: Sequence[str]) -> ParamsFiles:
    """Validate each ``--params-file`` of ``argv`` (see :class:`ParamsFiles`).

    Raises :class:`ConfigError` naming the file and the parameter (unknown or misspelt names,
    wrong types, values out of range, no section for this node). Relative paths in the
    parameters (``map.yaml_file``) resolve against the directory of the last file that sets
    ``map.yaml_file`` (else of the last file; without files, the working directory).
    """
    files = params_files(argv)
    if not files:
        return ParamsFiles(DEFAULT_SOURCE, Path.cwd(), frozenset())
    name = node_name(argv)
    base_dir = files[-1].resolve().parent
    names: set[str] = set()
    sections: list[str] = []
    for path in files:
        cfg = load_params_file(path, name)
        key, found = _section_names(path, name)
        names |= found
        if key is not None and key not in sections:
            sections.append(key)
        if cfg["map.yaml_file"]:
            base_dir = cfg.base_dir
    source = str(files[0]) if len(files) == 1 else ", ".join(str(f) for f in files)
    return ParamsFiles(source, base_dir, frozenset(names), tuple(sections))
