"""Typed override parsing (volt3d.config): one parser, the type taken from the dataclass field, and a
round trip of every field type of TrainConfig, the data's PreprocessConfig and the models' configs."""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

import pytest
import yaml

from volt3d.config import (
    apply_overrides,
    convert,
    describe,
    field_help,
    format_value,
    parse_literal,
    to_dict,
)
from volt3d.data.transforms import PreprocessConfig
from volt3d.models.baselines.attsets import AttSetsConfig
from volt3d.models.baselines.pix2vox import Pix2VoxConfig
from volt3d.models.baselines.r2n2 import R2N2Config
from volt3d.models.volt import VoltConfig
from volt3d.recipe import TrainConfig, load_train_config

CONFIGS = [TrainConfig, PreprocessConfig, VoltConfig, Pix2VoxConfig, R2N2Config, AttSetsConfig]

# Text that YAML 1.1 (what the command line used to go through) turns into another type or number.
TRICKY_TEXT = ["0123", "yes", "no", "on", "null", "1e-3", "0x1f", "2024-01-02", "1_000", "a: b", "[x]", ""]


def test_the_issue_cases():
    cfg = load_train_config(overrides=["out_dir=0123", "data_root=yes"])
    assert cfg.out_dir == "0123" and cfg.data_root == "yes"
    cfg = apply_overrides(TrainConfig(), ["out_dir=0123", "data_root=yes", "split_file=007"])
    assert (cfg.out_dir, cfg.data_root, cfg.split_file) == ("0123", "yes", "007")


def _samples(tp: Any, default: Any) -> list:
    """Values of type ``tp`` to round-trip: the default and others chosen to trip a guessing parser."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, __import__("types").UnionType):
        inner = [a for a in args if a is not type(None)][0]
        return [None, *[v for v in _samples(inner, None) if v is not None]]
    if tp is bool:
        return [True, False]
    if tp is int:
        return [0, 7, -3, 123456]
    if tp is float:
        return [0.0, 0.5, 1e-4, 3.0, -2.5e-7]
    if tp is str:
        return ["vgg16", "'quoted'", "none", *TRICKY_TEXT]
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            one = _samples(args[0], None)[1:3]
            return [(), tuple(one), tuple(one) * 2]
        return [tuple(_samples(a, None)[1] for a in args), tuple(_samples(a, None)[-1] for a in args)]
    if origin is dict:
        if args[1] is float:
            return [{}, {"head": 3.0, "decoder.queries": 0.5}]
        return [{}, {"d": 32, "name": "0123", "text": "32", "flag": True, "word": "yes", "xs": [8, 16],
                     "none": None, "ratio": 0.25, "spaced": "a b, c"}]
    raise AssertionError(f"no samples for type {tp}")


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_field_round_trips_through_its_text(cls):
    """format_value, then the field's parser, gives the value back, for every field and sample value;
    the same through `key=value` strings into the dataclass."""
    hints, cfg = typing.get_type_hints(cls), cls()
    seen_types = set()
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        seen_types.add(repr(tp))
        for value in [getattr(cfg, f.name), *_samples(tp, getattr(cfg, f.name))]:
            text = format_value(value)
            assert convert(text, tp, f.name) == value, (f.name, text)
            try:
                changed = apply_overrides(cfg, [f"{f.name}={text}"])
            except ValueError:  # a value the dataclass's own checks refuse (e.g. batch_size=0)
                continue
            assert getattr(changed, f.name) == value, (f.name, text)
    assert seen_types, cls


def test_every_field_type_is_covered():
    """The round trip above samples every type any config declares (a new type needs samples)."""
    types = {repr(typing.get_type_hints(c)[f.name]) for c in CONFIGS for f in dataclasses.fields(c)}
    assert {"<class 'str'>", "<class 'bool'>", "<class 'int'>", "<class 'float'>", "dict[str, typing.Any]",
            "dict[str, float]", "str | None", "int | None", "float | None", "bool | None",
            "tuple[int, int] | None", "tuple[str, ...] | None", "tuple[float, ...]",
            "tuple[float, float, float]", "tuple[int, ...]"} <= types
    for t in types:
        tp = eval(t.replace("<class '", "").replace("'>", ""), {"typing": typing, "Any": Any})  # noqa: S307
        assert _samples(tp, None), t


def test_a_run_config_round_trips_through_its_yaml(tmp_path):
    """config.yaml as a run directory writes it, read back with --config, is the same config."""
    cfg = load_train_config(overrides=["out_dir=0123", "data_root=yes", "categories=[03001627, 04379243]",
                                       "model_overrides={d: 32, backbone_weights: '0123', name: '32'}",
                                       "lr_scale.head=3", "grad_clip=none", "n_views_range=[1,8]", "lr=1e-3"])
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    assert load_train_config(None, path) == cfg
    assert cfg.categories == ("03001627", "04379243") and cfg.lr == 1e-3 and cfg.grad_clip is None
    assert cfg.model_overrides == {"d": 32, "backbone_weights": "0123", "name": "32"}


def test_mapping_values_are_typed_losslessly_and_by_the_receiving_field():
    cfg = load_train_config(overrides=["model_overrides.d=32", "model_overrides.backbone_weights=0123",
                                       "model_overrides.dropout=1e-3", "preprocess.horizontal_flip=false"])
    assert cfg.model_overrides == {"d": 32, "backbone_weights": "0123", "dropout": "1e-3"}
    model_cfg = apply_overrides(VoltConfig(), cfg.model_overrides)
    assert (model_cfg.d, model_cfg.backbone_weights, model_cfg.dropout) == (32, "0123", 1e-3)
    assert cfg.preprocess == {"horizontal_flip": False}
    assert apply_overrides(PreprocessConfig(), cfg.preprocess).horizontal_flip is False
    # merging into a mapping leaves its earlier text entries text
    again = load_train_config(cfg, None, ["model_overrides.heads=2"])
    assert again.model_overrides == {**cfg.model_overrides, "heads": 2}
    assert parse_literal("'32'") == "'32'" and parse_literal("32") == 32 and parse_literal("0.5") == 0.5


@pytest.mark.parametrize("override, message", [
    ("n_views_range=[1,2,3]", "2 values"), ("bf16=maybe", "boolean"), ("batch_size=2.5", "integer"),
    ("lr=fast", "number"), ("model_overrides=3", "mapping"), ("lrr=1", "unknown config key 'lrr'"),
    ("out_dir", "KEY=VALUE")])
def test_errors_name_the_key_and_what_was_expected(override, message):
    with pytest.raises((ValueError, KeyError), match=message):
        load_train_config(overrides=[override])


def test_every_training_and_preprocessing_key_has_a_meaning():
    for cls in (TrainConfig, PreprocessConfig):
        missing = [k for k, v in field_help(cls).items() if not v]
        assert not missing, f"{cls.__name__}: no comment or docstring line for {missing}"
    rows = describe(TrainConfig())
    assert [r[0] for r in rows] == [f.name for f in dataclasses.fields(TrainConfig)]
    lr = next(r for r in rows if r[0] == "lr")
    assert lr[1:3] == ("float", "0.0003") and "learning rate" in lr[3]
