"""The machinery every frozen config dataclass shares: the one place where overrides are parsed and
applied, and the help text of each field. The dataclasses live with what they configure (the models'
configs in ``volt3d.models``, PreprocessConfig in ``volt3d.data.transforms``, TrainConfig in
``volt3d.recipe``); the numbers each field accepts are checked by ``volt3d.domains``.

Presets are functions returning a dataclass; :func:`apply_overrides` turns ``key=value`` strings
(command line), a YAML file or a dict (checkpoints, Python callers) into a new frozen instance.

Typing, once for every config: a
value given as text takes the type of the dataclass field it is for, so a ``str`` field keeps its
text as written (``out_dir=0123`` is ``'0123'``, ``data_root=yes`` is ``'yes'``); ``bool`` reads
true/false/yes/no/on/off/1/0; ``int`` and ``float`` read numbers; tuples read ``[a, b]`` or ``a,b``
item by item; an ``Optional`` field reads ``none``, ``null``, ``~`` or nothing as None (``'none'`` in
quotes is the text); mappings read ``{k: v, ...}``. Values of the free-form mappings
(``model_overrides``, ``preprocess``), whose types are only known where they are used, are read
losslessly by :func:`parse_literal` and typed again by the dataclass that receives them. YAML files
are read the same way: their scalars are taken as text (no YAML 1.1 guessing of octal numbers or
yes/no), then typed by field.
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import os
import re
import tokenize
import types
import typing
from typing import Any, TypeVar

import yaml

from volt3d.fileio import check_path

T = TypeVar("T")

NONE_WORDS = ("none", "null", "~", "")
TRUE_WORDS = ("true", "yes", "on", "1")
FALSE_WORDS = ("false", "no", "off", "0")


def parse_pairs(items: typing.Iterable[str]) -> dict[str, str]:
    """``["key=value", ...]`` -> ``{"key": "value"}``, values left as text (typed later, by field)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"override {item!r}: expected KEY=VALUE")
        out[key.strip()] = value
    return out


class _Quoted(str):
    """Text written in quotes in YAML: it stays text wherever its type is not known."""


class _TextLoader(yaml.BaseLoader):
    """YAML with no scalar typed: plain scalars load as ``str``, quoted ones as :class:`_Quoted`."""


_PLAIN = "tag:volt3d.config,plain"
_TextLoader.add_implicit_resolver(_PLAIN, re.compile(r"(?s).*"), None)  # only plain scalars are resolved
_TextLoader.add_constructor(_PLAIN, lambda loader, node: str(loader.construct_scalar(node)))
_TextLoader.add_constructor("tag:yaml.org,2002:str",
                            lambda loader, node: _Quoted(loader.construct_scalar(node)))


def load_text(text: str) -> Any:
    """YAML structure with every scalar left as text: ``"[1, 2]"`` -> ``['1', '2']``, ``"{a: 0123}"`` ->
    ``{'a': '0123'}``. No scalar is guessed a type; quoted ones are marked so that they stay text."""
    try:
        return yaml.load(text, Loader=_TextLoader)
    except yaml.YAMLError as e:
        raise ValueError(f"cannot read {text!r}: {e}") from None


def parse_literal(value: Any) -> Any:
    """A value whose type is not known yet (an entry of ``model_overrides`` or ``preprocess``), read
    losslessly: text becomes a bool, None, int or float only when that value prints back as the same
    text (``true``, ``null``, ``32``, ``0.5``), so a ``str`` field that receives it gets its text back;
    anything else (``0123``, ``1e-3``, ``yes``) and anything quoted in YAML (``'32'``) stays text, for
    the receiving field to type. Lists and mappings are read item by item."""
    if isinstance(value, list | tuple):
        return [parse_literal(v) for v in value]
    if isinstance(value, dict):
        return {k: parse_literal(v) for k, v in value.items()}
    if not isinstance(value, str):
        return value
    if isinstance(value, _Quoted):
        return str(value)
    s = value.strip()
    if s and s[0] in "[{" and s[-1] in "]}":
        return parse_literal(load_text(s))
    if s in ("true", "false"):
        return s == "true"
    if s in ("null", "none", "~"):
        return None
    if re.fullmatch(r"-?(0|[1-9][0-9]*)", s):
        return int(s)
    try:
        number = float(s)
    except ValueError:
        return value
    return number if repr(number) == s else value


def mark_typed(value: Any) -> Any:
    """``value`` (a config's own, already typed mapping or sequence) with its text marked as text, so that
    new entries merged into it can be typed again, by field, without retyping what it already held."""
    if isinstance(value, dict):
        return {k: mark_typed(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [mark_typed(v) for v in value]
    return _Quoted(value) if isinstance(value, str) else value


def type_name(tp: Any) -> str:
    """``int``, ``float | None``, ``tuple[int, int]``, ``dict[str, Any]``: the field type as written."""
    if tp is Any:
        return "Any"
    if isinstance(tp, type) and not typing.get_args(tp):
        return tp.__name__
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " | ".join("None" if a is type(None) else type_name(a) for a in args)
    inner = ", ".join("..." if a is Ellipsis else type_name(a) for a in args)
    return f"{getattr(origin, '__name__', str(origin))}[{inner}]"


def _sequence(value: Any, key: str) -> list:
    if isinstance(value, str):
        s = value.strip()
        if s.startswith("(") and s.endswith(")"):
            s = f"[{s[1:-1]}]"
        value = load_text(s if s.startswith("[") else f"[{s}]") if s else []
    if not isinstance(value, list | tuple):
        value = [value]
    return list(value)


def convert(value: Any, tp: Any, key: str = "value") -> Any:
    """``value`` as type ``tp`` (a dataclass field's type): text is read as the module docstring says,
    other values are checked. ValueError naming ``key``, the type expected and the value found."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return parse_literal(value)
    if origin in (typing.Union, types.UnionType):
        return _to_union(value, tp, key)
    if origin is dict or tp is dict:
        return _to_mapping(value, tp, key)
    if origin in (tuple, list) or tp in (tuple, list):
        return _to_sequence(value, tp, key)
    scalar = _SCALARS.get(tp)
    return scalar(value, key) if scalar else value


def _bad(key: str, expected: str, value: Any) -> ValueError:
    return ValueError(f"config key {key!r}: expected {expected}, found {value!r}")


def _to_union(value: Any, tp: Any, key: str) -> Any:
    # None (or a None word, where the type allows None) is None; else the first option that reads it.
    args = typing.get_args(tp)
    if value is None or (isinstance(value, str) and value.strip().lower() in NONE_WORDS
                         and type(None) in args):
        if type(None) not in args:
            raise _bad(key, type_name(tp), value)
        return None
    errors = []
    for option in (a for a in args if a is not type(None)):
        try:
            return convert(value, option, key)
        except ValueError as e:
            errors.append(e)
    raise errors[0]


def _to_mapping(value: Any, tp: Any, key: str) -> dict:
    if isinstance(value, str):
        value = load_text(value) if value.strip() else {}
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise _bad(key, "a mapping {key: value, ...}", value)
    key_tp, value_tp = typing.get_args(tp) or (str, Any)
    return {convert(k, key_tp, key): convert(v, value_tp, f"{key}.{k}") for k, v in value.items()}


def _to_sequence(value: Any, tp: Any, key: str) -> tuple | list:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    items = _sequence(value, key)
    if origin is tuple and args and (len(args) != 2 or args[1] is not Ellipsis):
        if len(items) != len(args):
            raise _bad(key, f"{len(args)} values ({type_name(tp)})", value)
        out = [convert(v, a, key) for v, a in zip(items, args, strict=True)]
    else:
        inner = args[0] if args else Any
        out = [convert(v, inner, key) for v in items]
    return tuple(out) if origin is tuple or tp is tuple else out


def _to_bool(value: Any, key: str) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in TRUE_WORDS + FALSE_WORDS:
        return value.strip().lower() in TRUE_WORDS
    raise _bad(key, "a boolean (true or false)", value)


def _to_int(value: Any, key: str) -> int:
    if isinstance(value, bool):
        raise _bad(key, "an integer", value)
    if isinstance(value, int):
        return value
    number = value
    if isinstance(value, str):
        try:
            return int(value.strip())
        except ValueError:
            try:
                number = float(value.strip())
            except ValueError:
                raise _bad(key, "an integer", value) from None
    if isinstance(number, float) and number.is_integer():
        return int(number)
    raise _bad(key, "an integer", value)


def _to_float(value: Any, key: str) -> float:
    if isinstance(value, bool):
        raise _bad(key, "a number", value)
    try:
        return float(value.strip() if isinstance(value, str) else value)
    except (TypeError, ValueError):
        raise _bad(key, "a number", value) from None


def _to_str(value: Any, key: str) -> str:
    if isinstance(value, _Quoted):
        return str(value)
    if isinstance(value, str):
        return _unquote(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return str(value)
    raise _bad(key, "text", value)


_SCALARS = {bool: _to_bool, int: _to_int, float: _to_float, str: _to_str}


def _unquote(text: str) -> str:
    # 'text' or "text" is the text inside: how an optional key holds the text none, or a key the empty text.
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1].replace("''", "'") if text[0] == "'" else text[1:-1]
    return text


def format_value(value: Any) -> str:
    """The text that :func:`convert` reads back as ``value`` for its field: ``none``, ``true``, ``0.5``,
    ``[1, 8]``, ``{d: 32}``; text as it is, quoted where it would read as None (``'none'``, ``''``)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_flow(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_flow(k)}: {_flow(v)}" for k, v in value.items()) + "}"
    text = str(value)
    if text.strip().lower() in NONE_WORDS or _unquote(text) != text:
        return "'" + text.replace("'", "''") + "'"
    return text


def _flow(value: Any) -> str:
    # Inside [...] or {...}: text that would read back as another type, or that YAML's flow syntax
    # would split or strip, is quoted.
    if not isinstance(value, str):
        return format_value(value)
    special = re.search(r"[\[\]{},:#'\"&*!|>%@`]|^[\s?-]|\s$|^$", value)
    if parse_literal(value) != value or special:
        return "'" + value.replace("'", "''") + "'"
    return value


def apply_overrides(cfg: T, overrides: dict[str, Any] | typing.Iterable[str] | None) -> T:
    """Return a copy of the frozen dataclass ``cfg`` with ``overrides`` applied.

    ``overrides`` is a dict or ``"key=value"`` strings; every value is typed by its field
    (:func:`convert`). Unknown keys raise ``KeyError`` naming the key and the valid ones.
    """
    if not overrides:
        return cfg
    if not isinstance(overrides, dict):
        overrides = parse_pairs(overrides)
    fields = {f.name for f in dataclasses.fields(cfg)}
    hints = typing.get_type_hints(type(cfg))
    changes = {}
    for key, value in overrides.items():
        if key not in fields:
            raise KeyError(f"unknown config key {key!r} for {type(cfg).__name__}; "
                           f"valid keys: {', '.join(sorted(fields))}")
        changes[key] = convert(value, hints[key], key)
    return dataclasses.replace(cfg, **changes)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-serialisable dict of a dataclass (tuples become lists)."""
    return dataclasses.asdict(cfg)


def field_help(cls: type) -> dict[str, str]:
    """One line of meaning per field of the dataclass ``cls``: its ``metadata["help"]``, else the comment
    on the line that declares it, else a ``name: meaning`` (or ``a, b: meaning``) line of the class
    docstring; "" where none says."""
    out = {f.name: str(f.metadata.get("help", "")) for f in dataclasses.fields(cls)}
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        source = ""
    names, line_of = set(out), {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline) if source else ():
        if tok.type == tokenize.NAME and tok.start[1] == 4 and tok.string in names:
            line_of.setdefault(tok.start[0], tok.string)
        elif tok.type == tokenize.COMMENT and tok.start[0] in line_of:
            name = line_of[tok.start[0]]
            out[name] = out[name] or tok.string.lstrip("#").strip()
    entries: list[tuple[list[str], list[str]]] = []  # docstring "a, b: text" lines and their continuations
    for line in (inspect.getdoc(cls) or "").splitlines():
        head, sep, text = line.partition(":")
        keys = [k.strip() for k in head.split(",")]
        if sep and not line.startswith(" ") and all(k in names for k in keys):
            entries.append((keys, [text.strip()]))
        elif entries and line.startswith(" ") and line.strip():
            entries[-1][1].append(line.strip())
        else:
            entries and entries[-1][1].append("\n")
    for keys, parts in entries:
        text = " ".join(" ".join(parts).split("\n")[0].split())
        first = re.split(r"(?<=\.)\s", text, maxsplit=1)[0]
        for k in keys:
            out[k] = out[k] or first
    return out


def describe(cfg: Any, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """``(key, type, value, meaning)`` for every field of the dataclass instance ``cfg``, keys prefixed
    with ``prefix`` (e.g. ``"preprocess."``): what ``volt3d config keys`` prints."""
    hints, meaning = typing.get_type_hints(type(cfg)), field_help(type(cfg))
    return [(prefix + f.name, type_name(hints[f.name]), format_value(getattr(cfg, f.name)), meaning[f.name])
            for f in dataclasses.fields(cfg)]


def read_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """The mapping of a YAML config file, its scalars as text (typed later, by field: see the module
    docstring). FileNotFoundError or ValueError naming the file."""
    path = check_path(path, "file", "config file")
    try:
        data = load_text(path.read_text())
    except ValueError as e:
        raise ValueError(f"config file {path}: {e}") from None
    if data in (None, ""):
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"config file {path}: expected a mapping of keys to values, "
                         f"found {type(data).__name__}")
    return data
