"""The numbers each config field accepts: a :class:`Domain` per numeric field, checked once, when a
config dataclass is made (its ``__post_init__`` calls :func:`check_domains`), so that every preset,
override, config file and saved config is checked alike; :class:`ConfigError` says which key, what was
expected and what was found.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Any


class ConfigError(ValueError):
    """A config value outside its field's domain: ``key`` (the field), ``expected`` (the domain, in
    words) and ``found`` (the value). The message names all three; callers that know where the value
    came from (a flag, a file) put that in front with :meth:`where`."""

    def __init__(self, key: str, expected: str, found: Any, where: str | None = None):
        self.key, self.expected, self.found, self.where_text = key, expected, found, where
        super().__init__(f"{where or f'config key {key!r}'}: expected {expected}, found {found!r}")

    def where(self, text: str) -> ConfigError:
        """The same error, located: ``text`` is e.g. ``"--max-steps"`` or ``"a.yaml: key 'lr'"``."""
        return ConfigError(self.key, self.expected, self.found, text)


@dataclass(frozen=True)
class Domain:
    """The numbers a numeric field accepts: finite, within ``lo``/``hi`` (inclusive unless ``open_lo`` /
    ``open_hi``); ``None`` passes where the field's type allows it. For a tuple or mapping field each item
    (each value) is checked; ``nonempty`` refuses an empty one."""

    lo: float | None = None
    hi: float | None = None
    open_lo: bool = False
    open_hi: bool = False
    nonempty: bool = False

    def text(self, integer: bool) -> str:
        what = "an integer" if integer else "a finite number"
        if self.lo is not None and self.hi is not None:
            return (f"{what} in {'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}"
                    f"{')' if self.open_hi else ']'}")
        if self.lo is not None:
            return f"{what} {'>' if self.open_lo else '>='} {self.lo:g}"
        if self.hi is not None:
            return f"{what} {'<' if self.open_hi else '<='} {self.hi:g}"
        return what

    def accepts(self, x: float) -> bool:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            return False
        if self.lo is not None and (x <= self.lo if self.open_lo else x < self.lo):
            return False
        return not (self.hi is not None and (x >= self.hi if self.open_hi else x > self.hi))


def at_least(lo: float) -> Domain:
    return Domain(lo=lo)


def above(lo: float) -> Domain:
    return Domain(lo=lo, open_lo=True)


def between(lo: float, hi: float, *, open_lo: bool = False, open_hi: bool = False) -> Domain:
    return Domain(lo=lo, hi=hi, open_lo=open_lo, open_hi=open_hi)


def _leaves(tp: Any) -> set:
    """The item types of a field type: ``tuple[int, int] | None`` -> {int}; a mapping's value type."""
    args = [a for a in typing.get_args(tp) if a is not Ellipsis and a is not type(None)]
    if not args:
        return {tp}
    if typing.get_origin(tp) is dict:
        return _leaves(args[-1])
    return set().union(*(_leaves(a) for a in args))


def _is_optional(tp: Any) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in typing.get_args(tp)


def check_domains(cfg: Any, domains: dict[str, Domain]) -> None:
    """Check every numeric field of the dataclass instance ``cfg`` against ``domains`` (field -> Domain):
    :class:`ConfigError` for the first value outside its domain. A numeric field missing from ``domains``
    is a programming error (every number has a domain), raised as TypeError."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        tp = hints[f.name]
        leaves = _leaves(tp)
        if not leaves & {int, float}:
            continue
        if f.name not in domains:
            raise TypeError(f"{type(cfg).__name__}.{f.name} holds numbers but has no domain")
        dom, value = domains[f.name], getattr(cfg, f.name)
        if value is None:
            continue
        integer = float not in leaves
        items = list(value.values()) if isinstance(value, dict) else \
            list(value) if isinstance(value, list | tuple) else [value]
        many = isinstance(value, dict | list | tuple)
        if dom.nonempty and not items:
            raise ConfigError(f.name, f"at least one value, each {dom.text(integer)}", value)
        for x in items:
            if not dom.accepts(x):
                expected = dom.text(integer)
                if many:
                    expected = f"{'values' if isinstance(value, dict) else 'items'} each {expected}"
                elif _is_optional(tp):
                    expected += " (or none)"
                raise ConfigError(f.name, expected, list(value) if isinstance(value, tuple) else value)
