"""ROS parameters declared from the core's configuration dataclasses.

Every field of a config dataclass (``voxafford_core.config.param``) becomes one parameter:
the type comes from the annotation, the description from the field metadata, the default from
the dataclass. Nested dataclasses become dotted names (``perception.voxel_size``). Changes at
run time are validated by rebuilding the dataclass, so its ``__post_init__`` is the only place
that says what is valid; an invalid change is rejected with that message and nothing changes.
A valid change is then handed to the node, which applies it fully or refuses it (by raising)
with the old state kept; either way the node answers the request and keeps running.
Parameters a node cannot change while it runs are declared read-only, so ROS refuses them.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Collection
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

C = TypeVar("C")

_SCALARS: dict[type, Parameter.Type] = {
    bool: Parameter.Type.BOOL,
    int: Parameter.Type.INTEGER,
    float: Parameter.Type.DOUBLE,
    str: Parameter.Type.STRING,
}
_ARRAYS: dict[type, Parameter.Type] = {
    bool: Parameter.Type.BOOL_ARRAY,
    int: Parameter.Type.INTEGER_ARRAY,
    float: Parameter.Type.DOUBLE_ARRAY,
    str: Parameter.Type.STRING_ARRAY,
}


@dataclasses.dataclass(frozen=True)
class _Spec:
    name: str  # dotted ROS parameter name
    path: tuple[str, ...]  # field path inside the root dataclass
    ptype: Parameter.Type
    is_tuple: bool
    default: Any
    description: str


def _param_type(annotation: Any, owner: str, name: str) -> tuple[Parameter.Type, bool]:
    origin = typing.get_origin(annotation)
    if annotation in _SCALARS:
        return _SCALARS[annotation], False
    if origin in (tuple, list):
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        if args and all(a == args[0] for a in args) and args[0] in _ARRAYS:
            return _ARRAYS[args[0]], origin is tuple
    raise TypeError(
        f"{owner}.{name} has type {annotation!r}, which has no ROS parameter type; use bool, int, "
        "float, str or a tuple/list of one of them"
    )


def parameter_specs(cls: type, prefix: str = "") -> list[_Spec]:
    """The parameters that :func:`declare_config` declares for ``cls`` (nested ones dotted)."""
    specs: list[_Spec] = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        annotation = hints[f.name]
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(annotation):
            for sub in parameter_specs(annotation, prefix=f"{name}."):
                specs.append(dataclasses.replace(sub, path=(f.name, *sub.path)))
            continue
        ptype, is_tuple = _param_type(annotation, cls.__name__, f.name)
        # Field defaults, not cls(): a config may be invalid until a required value is given.
        default = f.default if f.default_factory is dataclasses.MISSING else f.default_factory()
        if default is dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{f.name} needs a default to become a ROS parameter")
        specs.append(
            _Spec(
                name=name,
                path=(f.name,),
                ptype=ptype,
                is_tuple=is_tuple,
                default=list(default) if isinstance(default, (tuple, list)) else default,
                description=f.metadata.get("description", ""),
            )
        )
    return specs


def _build(cls: type[C], values: dict[tuple[str, ...], Any]) -> C:
    """Rebuild ``cls`` from flat ``{field path: value}``; nested dataclasses recursively."""
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        annotation = hints[f.name]
        if dataclasses.is_dataclass(annotation):
            sub = {p[1:]: v for p, v in values.items() if p[0] == f.name and len(p) > 1}
            kwargs[f.name] = _build(annotation, sub)
        elif (f.name,) in values:
            kwargs[f.name] = values[(f.name,)]
    return cls(**kwargs)


def _value(spec: _Spec, param: Parameter) -> Any:
    value = param.value
    if param.type_ == Parameter.Type.NOT_SET:
        return tuple(spec.default) if spec.is_tuple else spec.default
    if spec.is_tuple:
        return tuple(value)
    if spec.ptype in _ARRAYS.values():
        return list(value)
    return value


def declare_config(
    node: Node,
    cls: type[C],
    *,
    prefix: str = "",
    on_change: Callable[[C], None] | None = None,
    read_only: bool | Collection[str] = False,
) -> C:
    """Declare one parameter per field of ``cls`` on ``node`` and return the validated config.

    Raises ``ValueError`` (from the dataclass) if the values given at start-up are invalid, so a
    node with a bad launch configuration stops with a message instead of running misconfigured.
    If ``on_change`` is given, later valid changes call it with the rebuilt config; invalid ones
    are rejected with the dataclass's message. ``on_change`` applies the change or raises to
    refuse it (e.g. a checkpoint that does not load): the exception's message becomes the
    refusal's reason, the parameter keeps its value, and nothing propagates into the executor.

    ``read_only``: True declares every parameter of ``cls`` read-only, or give the names (with
    ``prefix``) of those that are; ROS refuses changes to them while the node runs (they can
    still be given at start-up).
    """
    specs = parameter_specs(cls, prefix)
    by_name = {s.name: s for s in specs}
    if isinstance(read_only, bool):
        fixed = set(by_name) if read_only else set()
    else:
        fixed = set(read_only)
        unknown = sorted(fixed - set(by_name))
        if unknown:
            raise ValueError(f"read_only names {unknown} are not parameters of {cls.__name__}")
    for spec in specs:
        descriptor = ParameterDescriptor(
            description=spec.description, type=spec.ptype.value, read_only=spec.name in fixed
        )
        # An empty list would be declared as BYTE_ARRAY; declare it by type instead.
        default = spec.default if spec.default != [] else spec.ptype
        node.declare_parameter(spec.name, default, descriptor)

    def current(overrides: dict[str, Parameter] | None = None) -> C:
        values = {}
        for spec in specs:
            param = (overrides or {}).get(spec.name)
            if param is None:
                try:
                    param = node.get_parameter(spec.name)
                except ParameterUninitializedException:  # declared by type: empty default
                    param = Parameter(spec.name, Parameter.Type.NOT_SET)
            values[spec.path] = _value(spec, param)
        return _build(cls, values)

    config = current()

    if on_change is not None:

        def validate(params: list[Parameter]) -> SetParametersResult:
            mine = {p.name: p for p in params if p.name in by_name}
            if not mine:
                return SetParametersResult(successful=True)
            try:
                new = current(mine)
            except Exception as exc:  # the dataclass's check (ValueError), or a wrong type
                return SetParametersResult(successful=False, reason=str(exc) or repr(exc))
            try:
                on_change(new)
            except Exception as exc:  # refused: the node keeps its old state and keeps running
                names = ", ".join(sorted(mine))
                reason = f"{names} not changed: {exc}" if str(exc) else f"{names} not changed"
                node.get_logger().warning(reason)
                return SetParametersResult(successful=False, reason=reason)
            return SetParametersResult(successful=True)

        node.add_on_set_parameters_callback(validate)
    return config
