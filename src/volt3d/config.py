"""Frozen configuration dataclasses and the one place where overrides are applied.

Presets are functions returning a dataclass; ``apply_overrides`` turns ``key=value`` strings
(command line) or a dict (YAML, checkpoints) into a new frozen instance, converting each value to
the field's declared type and refusing unknown keys.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


def _convert(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if isinstance(value, str) and tp is not str:
        if value.lower() in ("none", "null") and (tp is type(None) or type(None) in typing.get_args(tp)):
            return None
        value = yaml.safe_load(value)
    if origin is typing.Union or origin is types.UnionType:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], key) if len(args) == 1 else value
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise ValueError(f"config key {key!r}: expected a mapping, found {value!r}")
        return dict(value)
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
            raise KeyError(f"unknown config key {key!r} for {type(cfg).__name__}; "
                           f"valid keys: {', '.join(fields)}")
        changes[key] = _convert(value, hints[key], key)
    return dataclasses.replace(cfg, **changes)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-serialisable dict of a dataclass (tuples become lists)."""
    return dataclasses.asdict(cfg)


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
    """

    model: str = "evolt"
    preset: str = "small"
    model_overrides: dict[str, Any] = field(default_factory=dict)
    data_root: str = ""
    split_file: str | None = None
    categories: tuple[str, ...] | None = None
    out_dir: str = "runs/default"
    epochs: int = 100
    max_steps: int | None = None
    schedule_steps: int | None = None
    time_budget_minutes: float | None = None
    batch_size: int = 64
    lr: float = 1e-4
    lr_scale: dict[str, float] = field(default_factory=dict)  # name prefix -> LR multiplier, e.g. {head: 3}
    min_lr_ratio: float = 0.01
    weight_decay: float = 0.05
    warmup_steps: int = 1000
    schedule: str = "cosine"
    grad_clip: float | None = 1.0
    grad_accum: int = 1
    loss: str = "bce"
    n_views: int = 8
    n_views_range: tuple[int, int] | None = None
    val_views: int = 8
    val_every: int = 1  # epochs between validations (and checkpoints); always after the last step
    val_every_steps: int | None = None  # also validate (and checkpoint) every this many optimiser steps
    val_max_objects: int | None = None
    thresholds: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5)
    bf16: bool = True  # bf16 autocast (ignored, with a warning, where the device has no native bf16)
    channels_last: bool = True  # channels-last images and 2-D conv kernels
    compile: bool | None = None  # torch.compile the model; None: only runs of >= COMPILE_MIN_STEPS steps
    device: str = "auto"
    threads: int | None = None  # intra-op CPU threads; None: one per core left free by other processes
    num_workers: int = 2
    cache_dir: str | None = None  # decoded renders kept here as uint8 .npy, memory-mapped (ShapeNetR2N2)
    seed: int = 0
    max_nonfinite: int = 5
    log_every: int = 10
    ckpt_every_steps: int | None = None
    tensorboard: bool = True
    progress: bool = True
    preprocess: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"config key 'schedule': expected 'cosine' or 'constant', "
                             f"found {self.schedule!r}")
        if self.n_views_range is not None:
            lo, hi = self.n_views_range
            if not 1 <= lo <= hi:
                raise ValueError(f"config key 'n_views_range': expected [lo, hi] with 1 <= lo <= hi, "
                                 f"found {self.n_views_range}")
        if self.val_every_steps is not None and self.val_every_steps < 1:
            raise ValueError(f"config key 'val_every_steps': expected >= 1 or None, "
                             f"found {self.val_every_steps}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"config key 'threads': expected >= 1 or None, found {self.threads}")
        for key in ("batch_size", "grad_accum", "n_views", "val_views", "val_every", "epochs",
                    "max_nonfinite"):
            if getattr(self, key) < 1:
                raise ValueError(f"config key {key!r}: expected >= 1, found {getattr(self, key)}")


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


def load_train_config(base: TrainConfig | None = None, config_file: str | Path | None = None,
                      overrides: dict[str, Any] | list[str] | None = None) -> TrainConfig:
    """``base`` (default: the preset named by the file or overrides, else ``small``), then the YAML
    ``config_file``, then ``overrides`` (``key=value`` strings or a dict). Dotted keys reach into the
    mapping fields, e.g. ``model_overrides.depth=2`` or ``preprocess.flip=false``; mappings merge."""
    layers: list[dict[str, Any]] = []
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise FileNotFoundError(f"config file {path} not found")
        data = yaml.safe_load(path.read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"config file {path}: expected a mapping of keys to values, "
                             f"found {type(data).__name__}")
        layers.append(data)
    if isinstance(overrides, list | tuple):
        parsed = {}
        for item in overrides:
            if "=" not in item:
                raise ValueError(f"override {item!r}: expected key=value")
            k, v = item.split("=", 1)
            parsed[k.strip()] = yaml.safe_load(v)
        overrides = parsed
    layers.append(dict(overrides or {}))
    if base is None:
        preset = next((layer["preset"] for layer in reversed(layers) if "preset" in layer), "small")
        base = train_config(preset)
    cfg = base
    for layer in layers:
        flat: dict[str, Any] = {}
        for key, value in layer.items():
            head, _, sub = key.partition(".")
            if sub and head in _DICT_KEYS:
                flat.setdefault(head, dict(getattr(cfg, head)))[sub] = value
            elif head in _DICT_KEYS and sub == "":
                if not isinstance(value, dict):
                    raise ValueError(f"config key {key!r}: expected a mapping, found {value!r}")
                flat[head] = {**flat.get(head, getattr(cfg, head)), **value}
            else:
                flat[key] = value
        cfg = apply_overrides(cfg, flat)
    return cfg
