"""Enum values from user text (parameter files, command lines, ROS parameters)."""

from __future__ import annotations

import enum
from typing import Any, TypeVar

from ftsm_crane_control.errors import ControlError

__all__ = ["as_enum"]

E = TypeVar("E", bound=enum.Enum)


def as_enum(kind: type[E], value: Any, name: str) -> E:
    """`kind(value)`, case-insensitive for text; the ValueError names the parameter and the choices."""
    if isinstance(value, kind):
        return value
    try:
        return kind(str(value).lower())
    except ValueError:
        options = ", ".join(str(m.value) for m in kind)
        raise ControlError(f"{name} must be one of {options}, got {value!r}") from None
