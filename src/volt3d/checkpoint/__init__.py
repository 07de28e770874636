"""Checkpoints that load without the code that wrote them changing: safetensors + JSON, no pickles.

A checkpoint is a directory holding

- ``model.safetensors``: the model's state dict;
- ``meta.json``: ``{"format", "format_version", "volt3d_version", "model": {"name", "preset",
  "overrides"}, "input_size", "threshold", "threshold_source", "preprocess", "step", "epoch",
  "metrics", "config"}``: everything needed to rebuild the model and its preprocessing;
- for resumable checkpoints, ``training_state.safetensors`` (optimiser moments, RNG states) and
  ``training_state.json`` (optimiser hyper-parameters, loop position, RNG scalars).

A ``NAME.safetensors`` file with ``NAME.json`` beside it is read the same way. A run directory
(``RUN/checkpoints/best``) may be given for its best checkpoint. A legacy ``.pth`` is read only
through ``torch.load(weights_only=True)``, which refuses any pickle that would run code.

Every write is atomic: each file is written by :mod:`volt3d.fileio` (a temporary name, fsync, rename);
a directory is written whole under a temporary name and swapped in, so a crash leaves the old checkpoint
or the new one, never a mix (a crash in the middle of the swap leaves ``NAME.old``, which is read).

Integrity: a checkpoint directory holds ``checksums.sha256`` (``sha256sum -c`` reads it), the sha256 of
the files written as bytes (``model.safetensors``, ``training_state.safetensors``, ``training_state.json``);
each is checked when it is read, and one that changed since (a flipped bit, a partial copy) is refused with
:class:`CorruptCheckpointError` naming it. ``meta.json`` is left out on purpose: it is the checkpoint's
human-readable description, which people and ``volt3d evaluate --store-threshold`` edit; its keys are
checked by type instead. A directory without ``checksums.sha256`` is read unchecked, and so is a
``NAME.safetensors`` + ``NAME.json`` pair (the shipped models) unless a ``NAME.sha256`` lies beside it.

:mod:`~volt3d.checkpoint.save` writes a checkpoint, :mod:`~volt3d.checkpoint.load` reads one,
:mod:`~volt3d.checkpoint.integrity` holds its file names and checksums, :mod:`~volt3d.checkpoint.state`
the optimiser and RNG state as tensors and JSON, :mod:`~volt3d.checkpoint.pretrained` the shipped models
and where a checkpoint is. The public names are re-exported here (``from volt3d.checkpoint import X``).
"""

from volt3d.checkpoint.integrity import (
    CHECKSUMS,
    META,
    STATE_JSON,
    STATE_TENSORS,
    WEIGHTS,
    CorruptCheckpointError,
    healthy_step,
    nonfinite,
    read_checksums,
    read_verified,
    verify_checkpoint,
    verify_file,
    write_checksums,
)
from volt3d.checkpoint.load import (
    LEGACY_SMALL_TRUNK,
    init_weights,
    load_meta,
    load_model,
    load_training_state,
)
from volt3d.checkpoint.pretrained import PRETRAINED, PRETRAINED_DIR, pretrained_name, resolve, shipped_data
from volt3d.checkpoint.save import FORMAT, FORMAT_VERSION, model_meta, save_checkpoint, unwrap, update_meta
from volt3d.checkpoint.state import capture_rng, restore_rng

__all__ = ["CHECKSUMS", "FORMAT", "FORMAT_VERSION", "LEGACY_SMALL_TRUNK", "META", "PRETRAINED",
           "PRETRAINED_DIR", "STATE_JSON", "STATE_TENSORS", "WEIGHTS", "CorruptCheckpointError",
           "capture_rng", "healthy_step", "init_weights", "load_meta", "load_model", "load_training_state",
           "model_meta", "nonfinite", "pretrained_name", "read_checksums", "read_verified", "resolve",
           "restore_rng", "save_checkpoint", "shipped_data", "unwrap", "update_meta", "verify_checkpoint",
           "verify_file", "write_checksums"]
