"""The training configuration: :class:`TrainConfig`, whose field defaults ARE the training recipe, and
the presets, which state only how they depart from it.

The recipe is the one chosen on val for VolT and EVolT at the small preset (``docs/recipe.md``): batch
16, AdamW at LR 3e-4 after 50 linear warm-up steps then cosine decay, BCE + Dice, a view count drawn
from [2, 8] each step, no mirror flip, 50 epochs. There LR 2e-3 left the post-norm VolT at the mean
shape (its first encoder blocks got no gradient), batch 32 and a 250-step warm-up scored lower at
equal objects seen, and BCE alone scored 0.29 against 0.43. Every other place that trains (the
``paper`` preset, ``make demo``, ``volt3d.paper.TRAIN``, ``experiments/common.BASE``) states only its
departures from these defaults, each with its reason.

Overrides, YAML files and saved configs are typed and applied by :mod:`volt3d.config`; the numbers
are checked against :data:`TRAIN_DOMAINS` whenever a TrainConfig is made.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from volt3d.config import apply_overrides, convert, load_text, mark_typed, parse_pairs, read_config_file
from volt3d.data.transforms import PreprocessConfig
from volt3d.domains import ConfigError, Domain, above, at_least, between, check_domains


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run reads; the run directory stores it resolved (config.json/.yaml).

    The defaults are the recipe (module docstring); AdamW's β = (0.9, 0.999) are the paper's (Sec. 4.1).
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
    epochs: int = 50  # passes over the training split (a cap when max_steps or a time budget is set)
    max_steps: int | None = None  # stop after this many optimiser steps
    schedule_steps: int | None = None  # horizon of the LR schedule; None: max_steps, else epochs × steps
    time_budget_minutes: float | None = None  # stop cleanly after this many minutes, then validate
    batch_size: int = 16  # objects per optimiser step (per process under torchrun)
    lr: float = 3e-4  # peak AdamW learning rate
    lr_scale: dict[str, float] = field(default_factory=dict)  # name prefix -> LR multiplier, e.g. {head: 3}
    min_lr_ratio: float = 0.01  # the cosine schedule ends at lr × min_lr_ratio
    weight_decay: float = 0.05  # AdamW decoupled weight decay, on matrices and kernels only
    warmup_steps: int = 50  # linear LR warm-up steps
    schedule: str = "cosine"  # LR after warm-up: cosine | constant
    grad_clip: float | None = 1.0  # max gradient norm; None: no clipping
    grad_accum: int = 1  # micro-batches accumulated per optimiser step
    loss: str = "bce+dice"  # bce | dice | bce+dice (volt3d.losses)
    n_views: int = 8  # training views per object (when n_views_range is None)
    n_views_range: tuple[int, int] | None = (2, 8)  # [lo, hi]: a view count drawn per step, inclusive
    val_views: int = 8  # views per object at validation
    val_every: int = 1  # epochs between validations (and checkpoints); always after the last step
    val_every_steps: int | None = None  # also validate (and checkpoint) every this many optimiser steps
    val_max_objects: int | None = None  # validate on the first N val objects only
    # Validations and their checkpoints take at most this share of the run's time (a scheduled one waits).
    eval_overhead: float | None = 0.05  # None: validate on schedule whatever it costs
    thresholds: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5)  # occupancy thresholds of the val IoU
    bf16: bool = True  # bf16 autocast (ignored, with a warning, where the device has no native bf16)
    channels_last: bool = True  # channels-last images and 2-D conv kernels
    compile: bool | None = None  # torch.compile; None: runs of >= COMPILE_MIN_STEPS steps, view count fixed
    device: str = "auto"  # auto (cuda if available; LOCAL_RANK under torchrun) | cpu | cuda | cuda:K
    threads: int | None = None  # intra-op CPU threads; None: one per core left free by other processes
    num_workers: int = 2  # DataLoader worker processes (--workers)
    cache_dir: str | None = None  # store=off: decoded renders kept here as uint8 .npy (ShapeNetR2N2)
    store: str = "auto"  # decoded training data: auto (.volt3d-store beside the run dir) | off | a folder
    seed: int = 0  # seed of the model's initialisation, the data order, views and augmentations
    init_from: str | None = None  # fine-tune: start from this checkpoint's weights (path or shipped name)
    init_partial: bool = False  # init_from may be another model: copy only the tensors that fit (name, shape)
    max_nonfinite: int = 5  # abort after this many non-finite steps in a row
    max_bad_samples: int = 20  # distinct unreadable samples skipped (each replaced, logged) before aborting
    log_every: int = 10  # steps between training records in metrics.jsonl
    ckpt_every_steps: int | None = None  # also write checkpoints/last every this many steps
    tensorboard: bool = True  # write TensorBoard scalars to RUN/tensorboard
    progress: bool = True  # progress bar (off when stderr is not a terminal or with -q)
    # No mirror flip: the field mirrors the images but not the voxels, which makes the targets inconsistent.
    preprocess: dict[str, Any] = field(default_factory=lambda: {"horizontal_flip": False}, metadata={
        "help": "PreprocessConfig fields, e.g. {crop_size: 128}"})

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
    "val_max_objects": at_least(1), "eval_overhead": between(0, 1, open_lo=True),
    "thresholds": Domain(lo=0, hi=1, open_lo=True, open_hi=True, nonempty=True),
    "threads": at_least(1), "num_workers": at_least(0), "seed": at_least(0), "max_nonfinite": at_least(1),
    "max_bad_samples": at_least(0), "log_every": at_least(1), "ckpt_every_steps": at_least(1),
}


def preprocess_config(cfg: TrainConfig, input_size: int) -> PreprocessConfig:
    """The data's PreprocessConfig for a model of side ``input_size`` with ``cfg.preprocess`` applied."""
    try:
        return apply_overrides(PreprocessConfig(input_size=input_size), cfg.preprocess)
    except ConfigError as e:
        raise ConfigError(f"preprocess.{e.key}", e.expected, e.found) from None


COMPILE_MIN_STEPS = 2000  # compiling costs 30-60 s on 2 cores and saves ~20 % per step: pays after ~1,500


def train_config(preset: str = "small") -> TrainConfig:
    """Training preset matching the model preset of the same name.

    ``small``: the recipe, unchanged. ``paper``: the paper's batch 64 (Sec. 4.1; the images are the model
    preset's 224²). The paper gives no LR, schedule, loss or view count; for those the preset departs
    from a recipe chosen at batch 16 and 128² with the usual set-up of a Transformer at batch 64 and of
    the field's baselines, not tuned here: LR 1e-4 after 1,000 warm-up steps, 250 epochs, BCE alone,
    ``n_views`` (8) views each step and the field's mirror flip (PreprocessConfig's default).
    """
    if preset == "paper":
        return TrainConfig(preset="paper", batch_size=64, lr=1e-4, warmup_steps=1000, epochs=250,
                           loss="bce", n_views_range=None, preprocess={})
    if preset == "small":
        return TrainConfig(preset="small")
    raise KeyError(f"unknown training preset {preset!r}; expected 'small' or 'paper'")


_DICT_KEYS = ("model_overrides", "preprocess", "lr_scale")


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
            merged = flat.get(head, mark_typed(getattr(cfg, head)))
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
    return apply_overrides(cfg, flat)
