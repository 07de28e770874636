"""Frozen configuration dataclasses and the one place where overrides are parsed and applied.

Presets are functions returning a dataclass; :func:`apply_overrides` turns ``key=value`` strings
(command line), a YAML file or a dict (checkpoints, Python callers) into a new frozen instance.

Typing, once for every config (TrainConfig, the data's PreprocessConfig, the models' configs): a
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
import math
import os
import re
import tokenize
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml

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


def _is_optional(tp: Any) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in typing.get_args(tp)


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
    origin, args = typing.get_origin(tp), typing.get_args(tp)

    def bad(what: str | None = None) -> ValueError:
        return ValueError(f"config key {key!r}: expected {what or type_name(tp)}, found {value!r}")

    if tp is Any:
        return parse_literal(value)
    if origin in (typing.Union, types.UnionType):
        if value is None or (isinstance(value, str) and value.strip().lower() in NONE_WORDS
                             and type(None) in args):
            if type(None) not in args:
                raise bad()
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                return convert(value, option, key)
            except ValueError as e:
                errors.append(e)
        raise errors[0]
    if origin is dict or tp is dict:
        if isinstance(value, str):
            value = load_text(value) if value.strip() else {}
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise bad("a mapping {key: value, ...}")
        key_tp, value_tp = args if args else (str, Any)
        return {convert(k, key_tp, key): convert(v, value_tp, f"{key}.{k}") for k, v in value.items()}
    if origin in (tuple, list) or tp in (tuple, list):
        items = _sequence(value, key)
        if origin is tuple and args and (len(args) != 2 or args[1] is not Ellipsis):
            if len(items) != len(args):
                raise bad(f"{len(args)} values ({type_name(tp)})")
            out = [convert(v, a, key) for v, a in zip(items, args, strict=True)]
        else:
            inner = args[0] if args else Any
            out = [convert(v, inner, key) for v in items]
        return tuple(out) if origin is tuple or tp is tuple else out
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in TRUE_WORDS + FALSE_WORDS:
            return value.strip().lower() in TRUE_WORDS
        raise bad("a boolean (true or false)")
    if tp is int:
        if isinstance(value, bool):
            raise bad("an integer")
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
                    raise bad("an integer") from None
        if isinstance(number, float) and number.is_integer():
            return int(number)
        raise bad("an integer")
    if tp is float:
        if isinstance(value, bool):
            raise bad("a number")
        try:
            return float(value.strip() if isinstance(value, str) else value)
        except (TypeError, ValueError):
            raise bad("a number") from None
    if tp is str:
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
        raise bad("text")
    return value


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


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run reads; the run directory stores it resolved (config.json/.yaml).

    Paper values where the paper gives them (AdamW β = (0.9, 0.999), batch 64; Sec. 4.1); the rest
    are the usual choices for Transformers (warm-up then cosine decay, weight decay, clipping).
    ``model_overrides`` go to ``create_model(model, preset, **model_overrides)``; ``preprocess`` to
    the data's PreprocessConfig. ``schedule_steps`` is the horizon of the LR schedule (default: max_steps,
    else epochs × steps per epoch), so a run stopped early and resumed follows the same schedule.
    With a time budget the schedule advances by max(step / horizon, elapsed / budget).
    Training views: ``n_views`` each step, or a count drawn per step from ``n_views_range`` (inclusive).
    The fast path is the default: bf16 autocast, channels-last memory and the fused AdamW
    (``benchmarks/README.md``); ``bf16=false channels_last=false`` gives the plain fp32 path.
    The comment on each field is its meaning in ``volt3d config keys``.
    """

    model: str = "evolt"  # registered model name (volt3d.models.list_models())
    preset: str = "small"  # model and training preset: small | paper
    model_overrides: dict[str, Any] = field(default_factory=dict)  # model config fields, e.g. {d: 128}
    data_root: str = ""  # dataset root holding ShapeNetRendering/ and ShapeNetVox32/
    split_file: str | None = None  # ShapeNet.json-format split; None: ROOT/ShapeNet.json, else the standard
    categories: tuple[str, ...] | None = None  # taxonomy ids to train on; None: every category of the split
    out_dir: str = "runs/default"  # run directory: config, metrics.jsonl, checkpoints/
    epochs: int = 100  # passes over the training split (a cap when max_steps or a time budget is set)
    max_steps: int | None = None  # stop after this many optimiser steps
    schedule_steps: int | None = None  # horizon of the LR schedule; None: max_steps, else epochs × steps
    time_budget_minutes: float | None = None  # stop cleanly after this many minutes, then validate
    batch_size: int = 64  # objects per optimiser step (per process under torchrun)
    lr: float = 1e-4  # peak AdamW learning rate
    lr_scale: dict[str, float] = field(default_factory=dict)  # name prefix -> LR multiplier, e.g. {head: 3}
    min_lr_ratio: float = 0.01  # the cosine schedule ends at lr × min_lr_ratio
    weight_decay: float = 0.05  # AdamW decoupled weight decay, on matrices and kernels only
    warmup_steps: int = 1000  # linear LR warm-up steps
    schedule: str = "cosine"  # LR after warm-up: cosine | constant
    grad_clip: float | None = 1.0  # max gradient norm; None: no clipping
    grad_accum: int = 1  # micro-batches accumulated per optimiser step
    loss: str = "bce"  # bce | dice | bce+dice (volt3d.losses)
    n_views: int = 8  # training views per object (when n_views_range is None)
    n_views_range: tuple[int, int] | None = None  # [lo, hi]: a view count drawn per step, inclusive
    val_views: int = 8  # views per object at validation
    val_every: int = 1  # epochs between validations (and checkpoints); always after the last step
    val_every_steps: int | None = None  # also validate (and checkpoint) every this many optimiser steps
    val_max_objects: int | None = None  # validate on the first N val objects only
    thresholds: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5)  # occupancy thresholds of the val IoU
    bf16: bool = True  # bf16 autocast (ignored, with a warning, where the device has no native bf16)
    channels_last: bool = True  # channels-last images and 2-D conv kernels
    compile: bool | None = None  # torch.compile the model; None: only runs of >= COMPILE_MIN_STEPS steps
    device: str = "auto"  # auto (cuda if available; LOCAL_RANK under torchrun) | cpu | cuda | cuda:K
    threads: int | None = None  # intra-op CPU threads; None: one per core left free by other processes
    num_workers: int = 2  # DataLoader worker processes (--workers)
    cache_dir: str | None = None  # decoded renders kept here as uint8 .npy, memory-mapped (ShapeNetR2N2)
    seed: int = 0  # seed of the model's initialisation, the data order, views and augmentations
    init_from: str | None = None  # fine-tune: start from this checkpoint's weights (path or shipped name)
    max_nonfinite: int = 5  # abort after this many non-finite steps in a row
    max_bad_samples: int = 20  # distinct unreadable samples skipped (each replaced, logged) before aborting
    log_every: int = 10  # steps between training records in metrics.jsonl
    ckpt_every_steps: int | None = None  # also write checkpoints/last every this many steps
    tensorboard: bool = True  # write TensorBoard scalars to RUN/tensorboard
    progress: bool = True  # progress bar (off when stderr is not a terminal or with -q)
    preprocess: dict[str, Any] = field(default_factory=dict)  # PreprocessConfig fields, e.g. {crop_size: 128}

    def __post_init__(self):
        check_domains(self, TRAIN_DOMAINS)
        if self.schedule not in ("cosine", "constant"):
            raise ConfigError("schedule", "'cosine' or 'constant'", self.schedule)
        if self.n_views_range is not None and self.n_views_range[0] > self.n_views_range[1]:
            raise ConfigError("n_views_range", "[lo, hi] with 1 <= lo <= hi", list(self.n_views_range))


# The domain of every number TrainConfig holds, checked once, when an instance is made (so by every
# override, config file, saved config and preset). ``tests/test_reliability_training.py`` tries them.
TRAIN_DOMAINS: dict[str, Domain] = {
    "epochs": at_least(1), "max_steps": at_least(1), "schedule_steps": at_least(1),
    "time_budget_minutes": above(0), "batch_size": at_least(1),
    "lr": above(0), "lr_scale": at_least(0), "min_lr_ratio": between(0, 1),
    "weight_decay": at_least(0), "warmup_steps": at_least(0),
    "grad_clip": above(0),  # a negative max norm would flip the gradient (clip_grad_norm_ scales by it)
    "grad_accum": at_least(1), "n_views": at_least(1), "n_views_range": at_least(1),
    "val_views": at_least(1), "val_every": at_least(1), "val_every_steps": at_least(1),
    "val_max_objects": at_least(1),
    "thresholds": Domain(lo=0, hi=1, open_lo=True, open_hi=True, nonempty=True),
    "threads": at_least(1), "num_workers": at_least(0), "seed": at_least(0), "max_nonfinite": at_least(1),
    "max_bad_samples": at_least(0), "log_every": at_least(1), "ckpt_every_steps": at_least(1),
}


COMPILE_MIN_STEPS = 2000  # compiling costs 30-60 s on 2 cores and saves ~20 % per step: pays after ~1,500


def train_config(preset: str = "small") -> TrainConfig:
    """Training preset matching the model preset of the same name.

    ``paper``: the paper's batch 64 at 224² (Sec. 4.1). ``small``: the recipe chosen on val for VolT and
    EVolT at the small preset (``docs/recipe.md``): batch 16, LR 3e-4 after 50 warm-up steps, BCE + Dice,
    a view count drawn from [2, 8] each step, no mirror flip. There LR 2e-3 left the post-norm VolT at the
    mean shape (its first encoder blocks got no gradient), batch 32 and a 250-step warm-up scored lower at
    equal objects seen, and BCE alone scored 0.29 against 0.43.
    """
    if preset == "paper":
        return TrainConfig(preset="paper", batch_size=64, lr=1e-4, warmup_steps=1000, epochs=250)
    if preset == "small":
        return TrainConfig(preset="small", batch_size=16, lr=3e-4, warmup_steps=50, epochs=50,
                           loss="bce+dice", n_views_range=(2, 8), preprocess={"horizontal_flip": False})
    raise KeyError(f"unknown training preset {preset!r}; expected 'small' or 'paper'")


_DICT_KEYS = ("model_overrides", "preprocess", "lr_scale")


def read_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """The mapping of a YAML config file, its scalars as text (typed later, by field: see the module
    docstring). FileNotFoundError or ValueError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {path} not found")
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


def _known(value: Any) -> Any:
    # Values already typed (a config's own mappings) are marked, so that merging new entries into
    # them and typing the result again leaves them as they are.
    if isinstance(value, dict):
        return {k: _known(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_known(v) for v in value]
    return _Quoted(value) if isinstance(value, str) else value


def load_train_config(base: TrainConfig | None = None, config_file: str | Path | None = None,
                      overrides: dict[str, Any] | typing.Iterable[str] | None = None) -> TrainConfig:
    """``base`` (default: the preset named by the file or overrides, else ``small``), then the YAML
    ``config_file``, then ``overrides`` (``key=value`` strings or a dict). Dotted keys reach into the
    mapping fields, e.g. ``model_overrides.depth=2`` or ``preprocess.flip=false``; mappings merge."""
    layers: list[dict[str, Any]] = []
    if config_file is not None:
        layers.append(read_config_file(config_file))
    if overrides is not None and not isinstance(overrides, dict):
        overrides = parse_pairs(overrides)
    layers.append(dict(overrides or {}))
    if base is None:
        preset = next((layer["preset"] for layer in reversed(layers) if "preset" in layer), "small")
        base = train_config(convert(preset, str, "preset"))
    cfg = base
    for n, layer in enumerate(layers):
        try:
            cfg = _apply_layer(cfg, layer)
        except ConfigError as e:
            if config_file is None or n > 0:
                raise
            raise e.where(f"{config_file}: key {e.key!r}") from None
        except KeyError as e:
            if config_file is None or n > 0:
                raise
            raise KeyError(f"{config_file}: {e.args[0]}") from None
    return cfg


def _apply_layer(cfg: TrainConfig, layer: dict[str, Any]) -> TrainConfig:
    """``cfg`` with one layer of keys applied (dotted keys merged into the mapping fields)."""
    flat: dict[str, Any] = {}
    for key, value in layer.items():
        head, _, sub = key.partition(".")
        if head in _DICT_KEYS and (sub or key == head):
            merged = flat.get(head, _known(getattr(cfg, head)))
            if sub:
                merged = {**merged, sub: value}
            else:
                mapping = load_text(value) if isinstance(value, str) and value.strip() else value or {}
                if not isinstance(mapping, dict):
                    raise ValueError(f"config key {key!r}: expected a mapping {{key: value, ...}}, "
                                     f"found {value!r}")
                merged = {**merged, **mapping}
            flat[head] = merged
        else:
            flat[key] = value
    cfg = apply_overrides(cfg, flat)
    return cfg
