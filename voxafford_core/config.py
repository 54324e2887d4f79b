"""Conventions shared by every configuration dataclass of the project.

Each component owns one dataclass. Every field is declared with :func:`param`, which records
a human-readable description in the field's metadata; ``voxafford_ros.parameters`` declares
ROS parameters from these fields (type from the annotation, description from the metadata),
so there is never a second hand-written list. ``__post_init__`` validates and raises a
``ValueError`` that names the field and says what would be valid.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

T = TypeVar("T")


def param(
    default: Any = dataclasses.MISSING,
    *,
    description: str,
    factory: Callable[[], Any] | None = None,
) -> Any:
    """A dataclass field with a description (shown as the ROS parameter description)."""
    if not description:
        raise ValueError("every configuration field needs a description")
    metadata = {"description": description}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def check_positive(owner: str, name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{owner}.{name} must be > 0, got {value!r}")


def check_range(owner: str, name: str, value: float, low: float, high: float) -> None:
    if not low <= value <= high:
        raise ValueError(f"{owner}.{name} must be in [{low}, {high}], got {value!r}")


def check_choice(owner: str, name: str, value: T, choices: Iterable[T]) -> None:
    choices = list(choices)
    if value not in choices:
        raise ValueError(f"{owner}.{name} must be one of {choices}, got {value!r}")


def to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (possibly nested) configuration dataclass."""
    return dataclasses.asdict(config)


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Rebuild ``cls`` from :func:`to_dict` output; nested dataclasses are rebuilt too.

    Unknown keys raise ``ValueError`` naming them, so a checkpoint from a newer version
    fails loudly instead of being silently misread.
    """
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(
            f"{cls.__name__} has no fields {unknown}; known fields are {sorted(names)}"
        )
    kwargs: dict[str, Any] = {}
    hints = _resolved_types(cls)
    for key, value in data.items():
        ftype = hints.get(key)
        if dataclasses.is_dataclass(ftype) and isinstance(value, dict):
            value = from_dict(ftype, value)
        elif isinstance(value, list) and _is_tuple(ftype):
            value = tuple(value)
        kwargs[key] = value
    return cls(**kwargs)


def _resolved_types(cls: type) -> dict[str, Any]:
    import typing

    try:
        return typing.get_type_hints(cls)
    except Exception:  # pragma: no cover - unresolvable forward references
        return {}


def _is_tuple(tp: Any) -> bool:
    import typing

    return tp is tuple or typing.get_origin(tp) is tuple
