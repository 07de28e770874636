"""Frozen configuration dataclasses and the one place where overrides are applied.

Presets are functions returning a dataclass; ``apply_overrides`` turns ``key=value`` strings
(command line) or a dict (YAML, checkpoints) into a new frozen instance, converting each value to
the field's declared type and refusing unknown keys.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


def _convert(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if isinstance(value, str) and tp is not str:
        if value.lower() in ("none", "null") and (tp is type(None) or type(None) in typing.get_args(tp)):
            return None
        value = yaml.safe_load(value)
    if origin is typing.Union or str(origin) == "types.UnionType":
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], key) if len(args) == 1 else value
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            value = [value]
        args = typing.get_args(tp)
        inner = args[0] if args else Any
        items = [_convert(v, inner, key) if inner is not Any and inner is not Ellipsis else v for v in value]
        return tuple(items) if origin is tuple else items
    if tp in (int, float, bool, str):
        if tp is bool and not isinstance(value, bool):
            raise ValueError(f"config key {key!r}: expected a boolean, found {value!r}")
        if tp is int and isinstance(value, float) and not value.is_integer():
            raise ValueError(f"config key {key!r}: expected an integer, found {value!r}")
        try:
            return tp(value)
        except (TypeError, ValueError) as e:
            raise ValueError(f"config key {key!r}: expected {tp.__name__}, found {value!r}") from e
    return value


def apply_overrides(cfg: T, overrides: dict[str, Any] | list[str] | None) -> T:
    """Return a copy of the frozen dataclass ``cfg`` with ``overrides`` applied.

    ``overrides`` is a dict or a list of ``"key=value"`` strings (values parsed as YAML scalars).
    Unknown keys raise ``KeyError`` naming the key and the valid ones.
    """
    if not overrides:
        return cfg
    if isinstance(overrides, list | tuple):
        parsed = {}
        for item in overrides:
            if "=" not in item:
                raise ValueError(f"override {item!r}: expected key=value")
            k, v = item.split("=", 1)
            parsed[k.strip()] = v
        overrides = parsed
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    hints = typing.get_type_hints(type(cfg))
    changes = {}
    for key, value in overrides.items():
        if key not in fields:
            raise KeyError(f"unknown config key {key!r} for {type(cfg).__name__}; valid keys: {', '.join(fields)}")
        changes[key] = _convert(value, hints[key], key)
    return dataclasses.replace(cfg, **changes)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-serialisable dict of a dataclass (tuples become lists)."""
    return dataclasses.asdict(cfg)
