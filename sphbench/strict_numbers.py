"""One rule for every config model: a boolean is not a number, and a number is not a boolean.

pydantic's lax mode turns ``true`` into 1.0 for a float field, so ``physics.viscosity = true`` would run at
a viscosity of 1. The config models (core and plugins) reject booleans in fields that take numbers only (and
numbers in fields that take only true/false), naming the field, before any other check."""

from __future__ import annotations

import types
import typing
from typing import Any

from pydantic import BaseModel

_UNIONS = (typing.Union, types.UnionType)


def _members(annotation: Any) -> list[Any]:
    """The types a field annotation admits, Optional/Union/Annotated unwrapped."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _members(typing.get_args(annotation)[0])
    if origin in _UNIONS:
        return [m for a in typing.get_args(annotation) for m in _members(a)]
    return [annotation]


def _takes_bool(members: list[Any]) -> bool:
    return any(m is bool or m is Any or typing.get_origin(m) is typing.Literal for m in members)


def _number_only(members: list[Any]) -> bool:
    return not _takes_bool(members) and any(m in (int, float) for m in members)


def _bool_only(members: list[Any]) -> bool:
    return all(m is bool for m in members)


def _sequence_of_numbers(members: list[Any]) -> bool:
    for m in members:
        if typing.get_origin(m) in (tuple, list):
            args = [a for a in typing.get_args(m) if a is not Ellipsis]
            if args and all(_number_only(_members(a)) for a in args):
                return True
    return False


def booleans_rejected(model: type[BaseModel], data: Any) -> Any:
    """``data`` unchanged; a ValueError naming the first field of ``model`` that holds a boolean where only
    numbers are allowed."""
    if not isinstance(data, dict):
        return data
    for name, info in model.model_fields.items():
        key = info.alias or name
        if key not in data:
            continue
        value = data[key]
        members = _members(info.annotation)
        if isinstance(value, bool) and _number_only(members):
            raise ValueError(f"{key} = {str(value).lower()} is a boolean, not a number; give a number")
        if isinstance(value, int | float) and not isinstance(value, bool) and _bool_only(members):
            raise ValueError(f"{key} = {value!r} is a number, not a boolean; give true or false")
        if (
            isinstance(value, list | tuple)
            and any(isinstance(v, bool) for v in value)
            and _sequence_of_numbers(members)
        ):
            shown = ", ".join(str(v).lower() if isinstance(v, bool) else repr(v) for v in value)
            raise ValueError(f"{key} = [{shown}] holds a boolean; give numbers")
    return data
