"""Reading a checkpoint: its meta checked key by key, its files against their checksums, its weights into
the model ``create_model`` rebuilds from the meta (see :mod:`volt3d.checkpoint`)."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

import volt3d
from volt3d.checkpoint.integrity import (
    META,
    STATE_JSON,
    STATE_TENSORS,
    WEIGHTS,
    CorruptCheckpointError,
    load_tensors,
    nonfinite,
    read_json,
    verify_checkpoint,
)
from volt3d.checkpoint.pretrained import resolve
from volt3d.checkpoint.save import FORMAT, FORMAT_VERSION, unwrap
from volt3d.checkpoint.state import load_optimizer_state, restore_rng


def load_meta(path: str | Path) -> dict[str, Any]:
    """The meta dict of a checkpoint, checked for format and version."""
    weights, meta_path = resolve(path)
    if not meta_path.is_file():
        if weights.suffix in (".pth", ".pt"):
            return {}
        beside = f"{META} beside it (a checkpoint directory) or " if weights.name == WEIGHTS else ""
        raise FileNotFoundError(f"checkpoint {weights}: its meta file is missing: expected {beside}"
                                f"{meta_path} (a {weights.name} + {meta_path.name} pair)")
    meta = read_json(meta_path, "checkpoint meta")
    if not isinstance(meta, dict) or "model" not in meta:
        raise ValueError(f"checkpoint meta {meta_path}: expected a JSON object with key 'model' "
                         "({name, preset, overrides}); this is not a volt3d checkpoint")
    _check_meta(meta, meta_path)
    version = meta.get("format_version", 1)
    if meta.get("format", FORMAT) != FORMAT or version > FORMAT_VERSION:
        raise ValueError(f"checkpoint {meta_path} has format {meta.get('format')!r} v{version} "
                         f"(written by volt3d {meta.get('volt3d_version', '?')}); this volt3d "
                         f"{volt3d.__version__} reads {FORMAT!r} up to v{FORMAT_VERSION}")
    return meta


def _check_meta(meta: dict, meta_path: Path) -> None:
    """The types load_model and the Reconstructor rely on; ValueError naming the file and the key."""
    spec = meta["model"] if isinstance(meta["model"], dict) else None
    checks = [
        ("model", spec is not None, "an object {name, preset, overrides}"),
        ("model.name", spec is None or isinstance(spec.get("name"), str), "a model name (text)"),
        ("model.preset", spec is None or isinstance(spec.get("preset", "small"), str), "'small' or 'paper'"),
        ("model.overrides", spec is None or isinstance(spec.get("overrides", {}), dict),
         "an object of model config fields"),
        ("preprocess", isinstance(meta.get("preprocess") or {}, dict),
         "an object of PreprocessConfig fields"),
        ("threshold", meta.get("threshold") is None or _number(meta["threshold"], 0, 1),
         "a number in (0, 1)"),
        ("input_size", meta.get("input_size") is None or _number(meta["input_size"], 0, None, integer=True),
         "a positive integer"),
        ("format_version", _number(meta.get("format_version", 1), 0, None, integer=True),
         "a positive integer"),
    ]
    for key, ok, expected in checks:
        if not ok:
            head, _, sub = key.partition(".")
            found = spec.get(sub) if sub and spec is not None else meta.get(head)
            raise ValueError(f"checkpoint meta {meta_path}: key {key!r}: expected {expected}, "
                             f"found {json.dumps(found)}")


def _number(x: Any, lo: float, hi: float | None, *, integer: bool = False) -> bool:
    # In (lo, hi) (hi None: unbounded), not a bool; an int where integer.
    if isinstance(x, bool) or not isinstance(x, int if integer else int | float):
        return False
    return x > lo and (hi is None or x < hi)


def _read_weights(weights: Path, map_location) -> tuple[dict[str, torch.Tensor], dict | None]:
    if weights.suffix in (".pth", ".pt"):
        try:
            obj = torch.load(weights, map_location=map_location, weights_only=True)
        except Exception as e:
            raise ValueError(f"refused to load {weights}: torch.load(weights_only=True) rejected it, so it "
                             f"holds more than tensors and plain containers (it may run code): {e}") from e
        if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
            return obj["state_dict"], obj.get("meta")
        if isinstance(obj, dict) and all(isinstance(v, torch.Tensor) for v in obj.values()):
            return obj, None
        raise ValueError(f"{weights}: expected a state dict or {{'state_dict': ..., 'meta': ...}}")
    return load_tensors(weights, str(map_location)), None


def _describe(spec: dict) -> str:
    extra = f" with overrides {spec.get('overrides')}" if spec.get("overrides") else ""
    return f"{spec.get('name')!r} preset {spec.get('preset')!r}{extra}"


# The small CNN of VolT/EVolT-small without the patchify stem (docs/models.md): the trunk of the
# checkpoints whose meta records no overrides for it and whose weights do not fit the default trunk.
LEGACY_SMALL_TRUNK = {"small_stem": 2, "small_channels": [32, 64, 128, 256]}


def _mismatch(own: dict[str, torch.Tensor], state: dict[str, torch.Tensor]) -> tuple[list, list, list]:
    """Missing keys, unexpected keys and shape mismatches of ``state`` against the model's ``own``."""
    shapes = [f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
              for k in own if k in state and state[k].shape != own[k].shape]
    return sorted(set(own) - set(state)), sorted(set(state) - set(own)), shapes


def load_model(path: str | Path, map_location: str | torch.device = "cpu") -> tuple[nn.Module, dict]:
    """Rebuild the model of a checkpoint with ``create_model`` and load its weights: ``(model, meta)``.

    The model is returned in eval mode. Errors name the file and say what was expected: a missing
    checkpoint, a model name this volt3d does not register, a newer format, weights of another
    model (missing/unexpected keys or shapes), a pickle that is not plain tensors, a file that differs
    from its checksum, non-finite weights, a meta key of the wrong type. A VolT/EVolT-small
    checkpoint whose weights fit the trunk without the patchify stem loads with :data:`LEGACY_SMALL_TRUNK`.
    """
    from volt3d.models import create_model, list_models

    weights, meta_path = resolve(path)
    meta = load_meta(path)
    state, pth_meta = _read_weights(weights, map_location)
    meta = meta or pth_meta
    if not meta:
        raise FileNotFoundError(f"{weights}: no meta ({meta_path} missing, none inside the file); "
                                "cannot tell which model to build")
    spec = meta["model"]
    if spec.get("name") not in list_models():
        raise ValueError(f"checkpoint {weights} is for model {spec.get('name')!r}, which this volt3d "
                         f"does not register; registered models: {', '.join(list_models())}")
    model = create_model(spec["name"], spec.get("preset", "small"), **spec.get("overrides", {}))
    missing, unexpected, shapes = _mismatch(model.state_dict(), state)
    legacy = {**LEGACY_SMALL_TRUNK, **spec.get("overrides", {})}
    if (missing or unexpected or shapes) and spec["name"] in ("volt", "evolt") \
            and spec.get("preset", "small") == "small" and legacy != spec.get("overrides", {}):
        old = create_model(spec["name"], "small", **legacy)
        if not any(_mismatch(old.state_dict(), state)):
            model, missing, unexpected, shapes = old, [], [], []
            meta = {**meta, "model": {**spec, "overrides": legacy}}
    if missing or unexpected or shapes:
        raise ValueError(f"checkpoint {weights} does not fit model {_describe(spec)} (a checkpoint of "
                         f"another model or version?): {len(missing)} missing keys {missing[:3]}, "
                         f"{len(unexpected)} unexpected keys {unexpected[:3]}, "
                         f"{len(shapes)} shape mismatches {shapes[:3]}")
    bad = nonfinite(state)
    if bad:
        raise CorruptCheckpointError(f"{weights} holds non-finite weights (NaN or inf in {len(bad)} tensors, "
                                     f"e.g. {bad[0]!r}): the run diverged before it was written; use an "
                                     "earlier checkpoint")
    model.load_state_dict(state)
    model.to(map_location).eval()
    return model, meta


def init_weights(model: nn.Module, path: str | Path, partial: bool = False) -> dict[str, Any]:
    """Copy the weights of checkpoint ``path`` (a directory, a file or a shipped name) into ``model``: how
    a run fine-tunes (``TrainConfig.init_from``). Only the weights: the optimiser, step and RNG start
    afresh. The checkpoint must be of the same model (name, preset and overrides, so every key and shape
    fits); otherwise the error names it and both models. Returns the checkpoint's meta, with
    ``init_copied`` / ``init_fresh``: how many of the model's tensors were copied and left as initialised.

    ``partial`` (``TrainConfig.init_partial``): the checkpoint may be of another model; each of the
    model's tensors takes the checkpoint's tensor of the same name, or else the one whose name ends with
    ``"." + name`` (another model's wrapper prefix, e.g. EVolT's ``embedding.trunk.*`` for a model's
    ``trunk.*``; used only where exactly one does), if its shape is the same. Every other tensor keeps its
    initialisation. A checkpoint that gives none is an error."""
    source, meta = load_model(path)
    state, own = source.state_dict(), model.state_dict()
    if partial:
        pairs = _partial_pairs(own, state)
        if not pairs:
            raise ValueError(f"init_from {path}: no tensor of its model {_describe(meta['model'])} fits this "
                             "run's model by name and shape")
    else:
        missing, unexpected, shapes = _mismatch(own, state)
        if missing or unexpected or shapes:
            raise ValueError(f"init_from {path}: its model {_describe(meta['model'])} does not fit this "
                             f"run's model: {len(missing)} missing keys {missing[:3]}, {len(unexpected)} "
                             f"unexpected keys {unexpected[:3]}, {len(shapes)} shape mismatches {shapes[:3]} "
                             "(init_partial copies only what fits)")
        pairs = {k: k for k in own}
    with torch.no_grad():
        for name, src in pairs.items():
            own[name].copy_(state[src])
    if partial:
        logging.getLogger(__name__).info("init_from %s: %d tensors copied, %d as initialised", path,
                                         len(pairs), len(own) - len(pairs))
    return {**meta, "init_copied": len(pairs), "init_fresh": len(own) - len(pairs)}


def _partial_pairs(own: dict[str, torch.Tensor], state: dict[str, torch.Tensor]) -> dict[str, str]:
    """{model key: checkpoint key} of ``init_weights(partial=True)``: the same name, else the one
    checkpoint name ending with ``"." + name``; the same shape either way."""
    pairs = {}
    for name, tensor in own.items():
        found = [name] if name in state else [k for k in state if k.endswith("." + name)]
        if len(found) == 1 and state[found[0]].shape == tensor.shape:
            pairs[name] = found[0]
    return pairs


def load_training_state(path: str | Path, model: nn.Module, optimizer: torch.optim.Optimizer | None = None,
                        map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Restore weights, optimiser and RNG states from a resumable checkpoint; return the loop state."""
    path = Path(path)
    if not (path / STATE_JSON).is_file() and path.with_name(path.name + ".old").is_dir():
        path = path.with_name(path.name + ".old")
    if not (path / STATE_JSON).is_file():
        raise FileNotFoundError(f"no training state in {path}: expected {STATE_JSON} and {STATE_TENSORS} "
                                "(written for the 'last' checkpoint of a run)")
    verify_checkpoint(path)
    weights, _ = resolve(path)
    state, _ = _read_weights(weights, map_location)
    bad = nonfinite(state)
    if bad:
        raise CorruptCheckpointError(f"{weights} holds non-finite weights ({len(bad)} tensors, e.g. "
                                     f"{bad[0]!r}): it cannot be resumed; start afresh or restore a finite "
                                     "checkpoint")
    js = read_json(path / STATE_JSON, "training state")
    keys = sorted(js) if isinstance(js, dict) else type(js).__name__
    if not isinstance(js, dict) or not {"loop", "rng", "optimizer"} <= set(js) \
            or not isinstance(js["loop"], dict):
        raise CorruptCheckpointError(f"training state {path / STATE_JSON}: expected an object with keys "
                                     f"loop, rng and optimizer, found {keys}")
    tensors = load_tensors(path / STATE_TENSORS)
    try:
        unwrap(model).load_state_dict(state)
        if optimizer is not None:
            if js["optimizer"] is None:
                raise ValueError(f"{path / STATE_JSON} holds no optimiser state")
            load_optimizer_state(optimizer, tensors, js["optimizer"])
        restore_rng(tensors, js["rng"])
    except (KeyError, TypeError, IndexError) as e:
        raise CorruptCheckpointError(f"training state {path}: does not fit this model and optimiser "
                                     f"({type(e).__name__}: {e})") from None
    return js["loop"]
