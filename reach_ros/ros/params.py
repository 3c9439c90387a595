"""The parameter schema as ROS 2 parameters: descriptors, declaration, reading, file checks.

Every entry of :data:`reach_ros.config.PARAMETERS` is declared with its type (``ros2 param
describe`` says ``Type: double``) and a ``ParameterDescriptor`` whose description, read-only
flag, integer / floating-point range and ``additional_constraints`` text all come from the
schema (``default_horizon``'s range ends at ``horizon`` in both). An integer where a number is
expected (``threshold: 1`` in a file, ``-p threshold:=1``, ``ros2 param set ... threshold 1``)
is taken as that number and stays a double; values are checked by the schema
(:func:`reach_ros.config.check_value`), whose :class:`ConfigError` names the parameter. rcl reads
an empty list (``[]``) in a parameters file as "not set"; an array parameter given so is ``[]``.

The parameters rclpy gives every node (``use_sim_time``, ``start_type_description_service``)
are rclpy's: a shared launch file or a ``ros2 param dump`` may set them, and rclpy applies them.

Before ``rclpy.init`` the node checks each ``--params-file`` and each ``-p`` override itself
(:func:`check_params_files`), which rclpy does not do: rclpy silently ignores an unknown (e.g.
misspelt) name, and a file without a section for the node.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..config import (
    BOUNDED_BY,
    NODE_NAME,
    PARAMETERS,
    SPECS,
    ConfigError,
    ParamSpec,
    SectionError,
    bounded_expected,
    bounded_spec,
    check_value,
    is_ros_node_parameter,
    read_params_document,
    section_parameters,
    unknown_parameter,
    validate,
)

__all__ = ["SectionError", "ParamsFiles", "RejectedParameters", "check_params_files", "declare",
           "descriptor", "numbers_as_doubles", "wrong_types"]

_INT_BOUND = 2**63 - 1
#: the configuration's source text when no parameters file is given
DEFAULT_SOURCE = "ROS parameters"


#: the ROS parameter type of each schema kind
ROS_TYPES = {
    "bool": Parameter.Type.BOOL,
    "int": Parameter.Type.INTEGER,
    "double": Parameter.Type.DOUBLE,
    "string": Parameter.Type.STRING,
    "int_array": Parameter.Type.INTEGER_ARRAY,
    "double_array": Parameter.Type.DOUBLE_ARRAY,
    "string_array": Parameter.Type.STRING_ARRAY,
}
#: where the integers of a number parameter become doubles (:func:`numbers_as_doubles`)
_AS_DOUBLES = {("double", Parameter.Type.INTEGER): Parameter.Type.DOUBLE,
               ("double_array", Parameter.Type.INTEGER_ARRAY): Parameter.Type.DOUBLE_ARRAY}


def schema_entry(spec: ParamSpec, max_horizon: int | None = None) -> ParamSpec:
    """``spec`` with the range it has on the node (``default_horizon`` ends at ``horizon``)."""
    if spec.name in BOUNDED_BY and max_horizon is not None:
        return bounded_spec(spec, max_horizon)
    return spec


def expected_text(spec: ParamSpec, max_horizon: int | None = None) -> str:
    """What ``spec`` expects on the node, the same text in the descriptor and in errors."""
    if spec.name in BOUNDED_BY and max_horizon is not None:
        return bounded_expected(spec, max_horizon)
    return spec.expected()


def descriptor(spec: ParamSpec, max_horizon: int | None = None) -> ParameterDescriptor:
    """The ROS descriptor of one schema entry (``max_horizon`` caps ``default_horizon``)."""
    notes = [f"expected {expected_text(spec, max_horizon)}"]
    if spec.read_only:
        notes.append("read-only: changing it needs a restart (the tables depend on it)")
    else:
        notes.append("can be changed at run time")
    desc = ParameterDescriptor(
        name=spec.name,
        type=ROS_TYPES[spec.kind].value,
        description=spec.description,
        read_only=spec.read_only,
        dynamic_typing=False,
    )
    ranged = schema_entry(spec, max_horizon)
    if spec.kind in ("int", "double") and (ranged.minimum is not None or
                                           ranged.maximum is not None):
        lo, hi = ranged.minimum, ranged.maximum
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


class RejectedParameters(ConfigError):
    """Parameter values the managed node could not take (it stays unconfigured until they are
    set to valid values); the message names each."""

    def __init__(self, errors: Sequence[ConfigError]):
        ValueError.__init__(self, "; ".join(str(e) for e in errors))
        first = errors[0]
        self.source, self.name, self.expected, self.got = (first.source, first.name,
                                                           first.expected, first.got)
        self.errors = list(errors)


def _override_value(spec: ParamSpec, override: Parameter) -> Any:
    """The plain value of an override (rcl's "not set" for ``[]``: an empty list)."""
    if override.type_ == Parameter.Type.NOT_SET:
        return [] if spec.kind.endswith("_array") else None
    return _plain(spec, override.value)


def _placeholder(spec: ParamSpec) -> Any:
    """A value within ``spec``'s range (its default, clamped), for a rejected override."""
    value = spec.default
    if spec.kind in ("int", "double"):
        if spec.maximum is not None and value > spec.maximum:
            value = type(value)(spec.maximum)
        if spec.minimum is not None and value < spec.minimum:
            value = type(value)(spec.minimum)
    return value


def _declare_typed(node: Node, spec: ParamSpec, value: Any, desc: ParameterDescriptor) -> None:
    """Declare one parameter with its schema type and ``value``. rclpy's ``declare_parameter``
    infers the type of an empty list as a byte array, so the typed parameter is handed to the
    declaration step it calls itself (which still applies the descriptor's checks)."""
    param = Parameter(spec.name, ROS_TYPES[spec.kind], value)
    node._declare_parameter_common([param], {spec.name: desc})


def declare(node: Node, source: str, strict: bool = True,
            command_line: dict[str, Any] | None = None, own: Collection[str] = ()
            ) -> tuple[dict[str, Any], dict[str, ConfigError]]:
    """Declare every schema parameter on ``node``: their values (overrides applied) and the
    overrides that were refused, by name. Errors name ``source`` (the files), or the ``-p``
    override for the names in ``command_line``.

    Raises :class:`ConfigError` for an override whose name neither the schema nor ``own`` (the
    parameters the node declares itself, e.g. the shield's ``shield.*``) holds and, when
    ``strict``, for one whose value the schema refuses; otherwise such a value is left out
    (the parameter keeps a placeholder within its range) and returned among the refused ones.
    """
    overrides: dict[str, Parameter] = getattr(node, "_parameter_overrides", {})
    for name in sorted(overrides):
        if name not in SPECS and name not in own and not is_ros_node_parameter(name):
            raise unknown_parameter(source, name)
    values: dict[str, Any] = {}
    refused: dict[str, ConfigError] = {}
    for spec in PARAMETERS:
        max_h = values.get("horizon") if spec.name in BOUNDED_BY else None
        entry = schema_entry(spec, max_h)
        override = overrides.get(spec.name)
        raw = _override_value(spec, override) if override is not None else spec.default
        try:
            value = check_value(entry, raw, source)
        except ConfigError:
            where = source
            if command_line and spec.name in command_line:
                where = command_line_source(spec.name, command_line[spec.name])
            error = ConfigError(where, spec.name, expected_text(spec, max_h), raw)
            if strict:
                raise error from None
            refused[spec.name] = error
            value = _placeholder(entry)
        _declare_typed(node, spec, value, descriptor(spec, max_h))
        values[spec.name] = value
    return values, refused


def wrong_types(params: Sequence[Parameter], source: str) -> list[ConfigError]:
    """The parameters being set whose type the schema refuses (rclpy refuses them with a
    reason that does not name the parameter; these errors do)."""
    out = []
    for p in params:
        spec = SPECS.get(p.name)
        if spec is not None and p.type_ not in (ROS_TYPES[spec.kind], Parameter.Type.NOT_SET):
            out.append(ConfigError(source, p.name, spec.expected(), p.value))
    return out


def numbers_as_doubles(params: list[Parameter]) -> list[Parameter]:
    """Integers set on number parameters, as doubles (rclpy's pre-set hook: ``ros2 param set
    ... threshold 1`` sets 1.0 and the parameter stays a double)."""
    out = []
    for p in params:
        spec = SPECS.get(p.name)
        target = _AS_DOUBLES.get((spec.kind, p.type_)) if spec is not None else None
        if target is not None:
            value = float(p.value) if spec.kind == "double" else [float(v) for v in p.value]
            p = Parameter(p.name, target, value)
        out.append(p)
    return out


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


def _remapped(argv: Sequence[str], target: str) -> str | None:
    """The last ``-r [node:]__node:=x`` / ``__ns:=x`` remap of ``target`` in ``argv``."""
    args = ros_args(argv)
    found = None
    for i, a in enumerate(args[:-1]):
        if a in ("-r", "--remap"):
            lhs, _, rhs = args[i + 1].partition(":=")
            if lhs.split(":")[-1] == target and rhs:
                found = rhs
    return found


def node_name(argv: Sequence[str]) -> str:
    """The node name after a ``-r [node:]__node:=name`` remap, else :data:`NODE_NAME`."""
    return _remapped(argv, "__node") or NODE_NAME


def fully_qualified_name(argv: Sequence[str]) -> str:
    """The node's fully qualified name after the ``__ns`` and ``__node`` remaps."""
    namespace = (_remapped(argv, "__ns") or "/").rstrip("/")
    if namespace and not namespace.startswith("/"):
        namespace = "/" + namespace
    return f"{namespace}/{node_name(argv)}"


def command_line_overrides(argv: Sequence[str], name: str, fqn: str) -> dict[str, Any]:
    """The ``-p [node:]name:=value`` overrides that apply to this node; rcl reads each value
    as YAML."""
    args = ros_args(argv)
    out: dict[str, Any] = {}
    for i, a in enumerate(args[:-1]):
        if a not in ("-p", "--param"):
            continue
        lhs, sep, text = args[i + 1].partition(":=")
        if not sep:
            continue
        target, colon, param = lhs.rpartition(":")
        if colon and target not in (name, fqn):
            continue
        try:
            out[param] = yaml.safe_load(text)
        except yaml.YAMLError:
            out[param] = text
    return out


def section_applies(key: str, fqn: str) -> bool:
    """Whether rcl applies a parameters file section ``key`` to the node ``fqn``: the key is a
    fully qualified name (a leading ``/`` is implied) in which ``*`` stands for one name and
    ``**`` for any number of namespaces."""
    tokens = str(key).strip("/").split("/")
    pattern = "".join("(/[^/]+)*" if t == "**" else "/[^/]+" if t == "*" else "/" + re.escape(t)
                      for t in tokens)
    return re.fullmatch(pattern, fqn) is not None


@dataclass(frozen=True)
class ParamsFiles:
    """What the ``--params-file`` and ``-p`` arguments hold for this node."""

    source: str  # text naming the files (for messages)
    base_dir: Path  # where relative paths in the parameters resolve
    names: frozenset[str]  # the parameters the files set
    sections: tuple[str, ...] = ()  # the section keys that held them
    #: the schema parameters ``-p`` sets, with their values
    command_line: dict[str, Any] = field(default_factory=dict)


def _file_parameters(path: Path, name: str, fqn: str) -> tuple[dict[str, Any], list[str]]:
    """The schema parameters the sections of ``path`` that apply to ``fqn`` set (later
    sections win, as in rcl) and those sections' keys; an unknown name is an error."""
    source = str(path)
    doc = read_params_document(path, name)
    keys = [k for k in doc if section_applies(k, fqn)]
    if not keys:
        named = any(str(k).strip("/").split("/")[-1] == name for k in doc)
        raise SectionError(source, fqn, name, [str(k) for k in doc], applies=not named)
    values: dict[str, Any] = {}
    for key in keys:
        values.update(section_parameters(source, str(key), doc[key]))
    for unknown in sorted(set(values) - set(SPECS)):
        raise unknown_parameter(source, unknown)
    return values, [str(k) for k in keys]


def command_line_source(name: str, value: Any) -> str:
    """How messages name a ``-p`` override, e.g. ``command line (-p threshold:=1.5)``."""
    return f"command line (-p {name}:={value!r})"


def _command_line_error(exc: ConfigError, overrides: dict[str, Any]) -> ConfigError:
    source = command_line_source(exc.name, overrides.get(exc.name))
    return ConfigError(source, exc.name, exc.expected, exc.got)


def check_params_files(argv: Sequence[str], strict: bool = True) -> ParamsFiles:
    """Validate each ``--params-file`` and each ``-p`` override of ``argv`` (see
    :class:`ParamsFiles`).

    Raises :class:`ConfigError` naming the file (or the ``-p`` argument) and the parameter:
    unknown or misspelt names (with the nearest declared one), no section for this node and,
    when ``strict``, wrong types and values out of range (the managed node checks those when
    it is configured). Relative paths in the parameters (``map.yaml_file``) resolve against
    the directory of the last file that sets ``map.yaml_file`` (else of the last file;
    without files, the working directory).
    """
    files = params_files(argv)
    name, fqn = node_name(argv), fully_qualified_name(argv)
    base_dir = files[-1].resolve().parent if files else Path.cwd()
    merged: dict[str, Any] = {}
    sections: list[str] = []
    for path in files:
        values, keys = _file_parameters(path, name, fqn)
        if strict:
            validate(values, str(path), path.resolve().parent)
        if values.get("map.yaml_file"):
            base_dir = path.resolve().parent
        merged.update(values)
        sections += [k for k in keys if k not in sections]
    overrides = command_line_overrides(argv, name, fqn)
    for unknown in sorted(k for k in overrides
                          if k not in SPECS and not is_ros_node_parameter(k)):
        raise _command_line_error(unknown_parameter("", unknown), overrides)
    if not files:
        source = DEFAULT_SOURCE
    else:
        source = str(files[0]) if len(files) == 1 else ", ".join(str(f) for f in files)
    schema_overrides = {k: v for k, v in overrides.items() if k in SPECS}
    if strict and schema_overrides:
        try:
            validate({**merged, **schema_overrides}, source, base_dir)
        except ConfigError as exc:
            if exc.name in schema_overrides:
                raise _command_line_error(exc, schema_overrides) from None
            raise
    return ParamsFiles(source, base_dir, frozenset(merged), tuple(sections), schema_overrides)
