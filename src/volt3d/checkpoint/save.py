"""Writing a checkpoint directory: whole, atomically, with its checksums (see :mod:`volt3d.checkpoint`)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import safetensors.torch
import torch
import torch.nn as nn

import volt3d
from volt3d import fileio
from volt3d.checkpoint.integrity import (
    CHECKSUMS,
    META,
    STATE_JSON,
    STATE_TENSORS,
    WEIGHTS,
    checksum_file,
    checksum_text,
    read_checksums,
    read_json,
    sha256_of,
)
from volt3d.checkpoint.pretrained import resolve
from volt3d.checkpoint.state import capture_rng, optimizer_state

FORMAT = "volt3d-checkpoint"
FORMAT_VERSION = 1


def _cpu_tensors(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    # Clone: safetensors refuses tensors sharing storage (tied weights); load_state_dict re-ties them.
    return {k: v.detach().to("cpu").contiguous().clone() for k, v in state.items()}


def unwrap(model: nn.Module) -> nn.Module:
    """The plain module inside DistributedDataParallel and/or torch.compile wrappers."""
    while True:
        if hasattr(model, "module") and isinstance(model.module, nn.Module):
            model = model.module
        elif hasattr(model, "_orig_mod"):
            model = model._orig_mod
        else:
            return model


def model_meta(model: nn.Module, **fields: Any) -> dict[str, Any]:
    """The meta dict of ``model`` (built by ``create_model``) with ``fields`` (step, epoch, ...) added."""
    model = unwrap(model)
    spec = getattr(model, "volt3d_spec", None)
    if spec is None:
        raise ValueError(f"{type(model).__name__} has no volt3d_spec: build it with "
                         "volt3d.models.create_model so that the checkpoint can rebuild it")
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "volt3d_version": volt3d.__version__,
            "model": spec, "input_size": getattr(model, "input_size", None), "threshold": 0.3,
            "threshold_source": "default", "preprocess": {}, "step": 0, "epoch": 0, "metrics": {}}
    meta.update(fields)
    return meta


def save_checkpoint(path: str | Path, model: nn.Module, meta: dict[str, Any], *,
                    optimizer: torch.optim.Optimizer | None = None,
                    train_state: dict[str, Any] | None = None) -> Path:
    """Write the checkpoint directory ``path`` atomically.

    ``meta`` is completed by :func:`model_meta`; with ``optimizer`` and/or ``train_state`` (JSON
    loop state: step, epoch, batch position, ...), the optimiser and the RNG states are saved too,
    so that :func:`load_training_state` resumes exactly.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = model_meta(model, **meta)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        files = {WEIGHTS: safetensors.torch.save(_cpu_tensors(unwrap(model).state_dict()))}
        if optimizer is not None or train_state is not None:
            tensors, rng_scalars = capture_rng()
            js: dict[str, Any] = {"loop": train_state or {}, "rng": rng_scalars, "optimizer": None}
            if optimizer is not None:
                opt_tensors, js["optimizer"] = optimizer_state(optimizer)
                tensors.update(opt_tensors)
            files[STATE_TENSORS] = safetensors.torch.save(_cpu_tensors(tensors))
            fileio.atomic_write_bytes(tmp / STATE_TENSORS, files[STATE_TENSORS])
            fileio.atomic_write_json(tmp / STATE_JSON, js)
            files[STATE_JSON] = fileio.json_bytes(js)
        fileio.atomic_write_bytes(tmp / WEIGHTS, files[WEIGHTS])
        fileio.atomic_write_json(tmp / META, meta)
        fileio.atomic_write_bytes(tmp / CHECKSUMS, checksum_text({n: sha256_of(d) for n, d in files.items()}))
        old = path.with_name(path.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
        fileio.fsync_dir(path.parent)
        if old.exists():
            shutil.rmtree(old)
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(e, OSError) and e.errno is not None:  # disk full, read-only: name the checkpoint
            where = Path(e.filename).name if e.filename else "?"
            reason = (e.strerror or str(e)).split(": ")[-1]
            before = "the previous one is intact" if path.exists() else "there was none before"
            raise OSError(e.errno, f"cannot write checkpoint {path} ({where}): {reason}; {before}",
                          str(path)) from e
        raise
    return path


def update_meta(path: str | Path, **changes: Any) -> dict[str, Any]:
    """Atomically update keys of a checkpoint's meta.json (e.g. the threshold chosen on val)."""
    _, meta_path = resolve(path)
    if not meta_path.is_file():
        raise FileNotFoundError(f"checkpoint {path} has no meta file {meta_path} to update")
    meta = read_json(meta_path, "checkpoint meta")
    meta.update(changes)
    data = fileio.json_bytes(meta)
    sums_file = checksum_file(meta_path)
    sums = read_checksums(sums_file)
    fileio.atomic_write_bytes(meta_path, data)
    if meta_path.name in sums:
        fileio.atomic_write_bytes(sums_file, checksum_text({**sums, meta_path.name: sha256_of(data)}))
    return meta
