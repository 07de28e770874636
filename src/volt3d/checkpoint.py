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

Every write is atomic: each file goes to a temporary name, is fsynced and renamed; a directory
is written whole under a temporary name and swapped in, so a crash leaves the old checkpoint or
the new one, never a mix (a crash in the middle of the swap leaves ``NAME.old``, which is read).

Integrity: a checkpoint directory holds ``checksums.sha256`` (``sha256sum -c`` reads it), the sha256 of
the files written as bytes (``model.safetensors``, ``training_state.safetensors``, ``training_state.json``);
each is checked when it is read, and one that changed since (a flipped bit, a partial copy) is refused with
:class:`CorruptCheckpointError` naming it. ``meta.json`` is left out on purpose: it is the checkpoint's
human-readable description, which people and ``volt3d evaluate`` (the val threshold) edit; its keys are
checked by type instead. Directories written before checksums existed, and ``NAME.safetensors`` +
``NAME.json`` pairs (the shipped models), are read without one unless a ``NAME.sha256`` lies beside the pair.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import random
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import safetensors
import safetensors.torch
import torch
import torch.nn as nn

import volt3d

logger = logging.getLogger(__name__)

FORMAT = "volt3d-checkpoint"
FORMAT_VERSION = 1
WEIGHTS, META = "model.safetensors", "meta.json"
STATE_TENSORS, STATE_JSON = "training_state.safetensors", "training_state.json"
CHECKSUMS = "checksums.sha256"


class CorruptCheckpointError(ValueError):
    """A checkpoint file that cannot be used as written: its sha256 differs from the one recorded with
    it, or it is truncated or malformed. The message names the file."""


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same directory, fsync, rename."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError) and not e.filename:  # disk full, read-only: say which file
            raise OSError(e.errno, f"cannot write {path}: {e.strerror or e}", str(path)) from e
        raise
    _fsync_dir(path.parent)
    return path


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode()


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_bytes(path, _json_bytes(obj))


# ---- integrity ---------------------------------------------------------------------------------------

def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _checksum_file(path: Path) -> Path:
    """Where the checksums of the checkpoint file ``path`` are: ``DIR/checksums.sha256`` inside a checkpoint
    directory, ``NAME.sha256`` beside a ``NAME.safetensors`` + ``NAME.json`` pair."""
    inside = path.parent / CHECKSUMS
    if path.name in (WEIGHTS, META, STATE_TENSORS, STATE_JSON):
        return inside
    return path.with_suffix(".sha256")


def read_checksums(path: Path) -> dict[str, str]:
    """``{file name: sha256}`` of a ``sha256sum``-format file; {} where there is none;
    CorruptCheckpointError naming it when it is malformed."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError) as e:
        raise CorruptCheckpointError(f"{path}: unreadable checksum file ({e})") from None
    out = {}
    for i, line in enumerate(text.splitlines(), 1):
        digest, sep, name = line.partition("  ")
        if not line.strip():
            continue
        if not sep or len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
            raise CorruptCheckpointError(f"{path}, line {i}: expected 'SHA256  FILE', found {line[:80]!r}")
        out[name.strip()] = digest
    return out


def _checksum_text(sums: dict[str, str]) -> bytes:
    return "".join(f"{digest}  {name}\n" for name, digest in sorted(sums.items())).encode()


def write_checksums(directory: str | Path) -> Path:
    """(Re)write ``checksums.sha256`` of the checkpoint directory's weight and state files: how a checkpoint
    whose files were changed on purpose is accepted again."""
    directory = Path(directory)
    sums = {n: _sha256((directory / n).read_bytes()) for n in (WEIGHTS, STATE_TENSORS, STATE_JSON)
            if (directory / n).is_file()}
    return atomic_write_bytes(directory / CHECKSUMS, _checksum_text(sums))


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def verify_file(path: str | Path, data: bytes | None = None) -> None:
    """Check the checkpoint file ``path`` (or its bytes ``data``, already read) against the sha256 recorded
    for it (see the module docstring): CorruptCheckpointError naming the file when they differ; nothing
    when no checksum is recorded for it."""
    path = Path(path)
    sums_file = _checksum_file(path)
    expected = read_checksums(sums_file).get(path.name)
    if expected is None:
        return
    found = _sha256(data) if data is not None else _file_sha256(path)
    if found != expected:
        raise CorruptCheckpointError(
            f"{path} is corrupt: its sha256 is {found[:12]}…, {sums_file.name} recorded {expected[:12]}… "
            "when it was written (a disk error, a partial copy or an edit since). Use another checkpoint "
            f"(the run's checkpoints/best or last), or delete {sums_file} to accept the file as it is")


def read_verified(path: str | Path) -> bytes:
    """The bytes of the checkpoint file ``path``, checked with :func:`verify_file`."""
    data = Path(path).read_bytes()
    verify_file(path, data)
    return data


def verify_checkpoint(path: str | Path) -> list[str]:
    """Check every file of a checkpoint directory against its ``checksums.sha256``: the names checked
    ([] for a directory without one); CorruptCheckpointError for the first file that differs or is
    missing."""
    path = Path(path)
    sums = read_checksums(path / CHECKSUMS)
    for name in sums:
        if not (path / name).is_file():
            raise CorruptCheckpointError(f"{path / name} is missing: {CHECKSUMS} lists it")
        verify_file(path / name)
    return sorted(sums)


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(read_verified(path).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CorruptCheckpointError(f"{what} {path} is not valid JSON: {e}") from None


def _load_tensors(path: Path, device: str = "cpu") -> dict[str, torch.Tensor]:
    verify_file(path)  # streamed: the tensors are then read from the file (memory-mapped), not a copy
    try:
        return safetensors.torch.load_file(path, device=str(device))
    except (safetensors.SafetensorError, OSError, ValueError) as e:
        raise CorruptCheckpointError(f"{path} is not a readable safetensors file (truncated or corrupt): "
                                     f"{e}") from None


def nonfinite(tensors: dict[str, torch.Tensor]) -> list[str]:
    """Names of the floating-point tensors holding a NaN or an infinity."""
    return [k for k, v in tensors.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]


def healthy_step(path: str | Path) -> int | None:
    """The step of the checkpoint directory ``path`` if it is there, matches its checksums and holds finite
    weights; None otherwise (what a message may call "the last good checkpoint")."""
    path = Path(path)
    try:
        if nonfinite(_load_tensors(path / WEIGHTS)):
            return None
        return int(json.loads((path / META).read_text()).get("step", 0))
    except (OSError, ValueError, TypeError, AttributeError):
        return None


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


# ---- optimiser and RNG state as tensors + JSON ----------------------------------------------------

def _optimizer_state(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if isinstance(v, torch.Tensor):
                tensors[f"optim/{pid}/{k}"] = v
            else:
                scalars[f"{pid}/{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _load_optimizer_state(optimizer: torch.optim.Optimizer, tensors: dict, js: dict) -> None:
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        if key.startswith("optim/"):
            _, pid, k = key.split("/", 2)
            state.setdefault(int(pid), {})[k] = v
    for key, v in js["scalars"].items():
        pid, k = key.split("/", 1)
        state.setdefault(int(pid), {})[k] = v
    optimizer.load_state_dict({"state": state, "param_groups": js["param_groups"]})
    # Saved tensors are contiguous; a channels-last parameter needs its moments in its own layout, or
    # the fused AdamW, which walks parameter and state memory in step, pairs the wrong elements.
    for group in optimizer.param_groups:
        for p in group["params"]:
            for k, v in optimizer.state.get(p, {}).items():
                if torch.is_tensor(v) and v.shape == p.shape and v.stride() != p.stride():
                    optimizer.state[p][k] = torch.empty_like(p, dtype=v.dtype).copy_(v)


def capture_rng() -> tuple[dict[str, torch.Tensor], dict]:
    """The RNG states of torch (CPU and CUDA), numpy's global generator and Python's ``random``."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    tensors = {"rng/torch": torch.get_rng_state(),
               "rng/numpy": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
               "rng/python": torch.tensor(py_state[1], dtype=torch.int64)}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        tensors["rng/cuda"] = torch.cuda.get_rng_state()
    scalars = {"numpy": [np_state[0], int(np_state[2]), int(np_state[3]), float(np_state[4])],
               "python": [py_state[0], py_state[2]]}
    return tensors, scalars


def restore_rng(tensors: dict[str, torch.Tensor], scalars: dict) -> None:
    """Inverse of :func:`capture_rng`."""
    torch.set_rng_state(tensors["rng/torch"])
    if "rng/cuda" in tensors and torch.cuda.is_available():
        torch.cuda.set_rng_state(tensors["rng/cuda"])
    name, pos, has_gauss, cached = scalars["numpy"]
    np.random.set_state((name, tensors["rng/numpy"].numpy().astype(np.uint32), pos, has_gauss, cached))
    version, gauss_next = scalars["python"]
    random.setstate((version, tuple(int(x) for x in tensors["rng/python"].tolist()), gauss_next))


# ---- save -------------------------------------------------------------------------------------------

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
                opt_tensors, js["optimizer"] = _optimizer_state(optimizer)
                tensors.update(opt_tensors)
            files[STATE_TENSORS] = safetensors.torch.save(_cpu_tensors(tensors))
            atomic_write_bytes(tmp / STATE_TENSORS, files[STATE_TENSORS])
            atomic_write_json(tmp / STATE_JSON, js)
            files[STATE_JSON] = _json_bytes(js)
        atomic_write_bytes(tmp / WEIGHTS, files[WEIGHTS])
        atomic_write_json(tmp / META, meta)
        atomic_write_bytes(tmp / CHECKSUMS, _checksum_text({n: _sha256(d) for n, d in files.items()}))
        old = path.with_name(path.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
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
    meta = _read_json(meta_path, "checkpoint meta")
    meta.update(changes)
    data = _json_bytes(meta)
    sums_file = _checksum_file(meta_path)
    sums = read_checksums(sums_file)
    atomic_write_bytes(meta_path, data)
    if meta_path.name in sums:
        atomic_write_bytes(sums_file, _checksum_text({**sums, meta_path.name: _sha256(data)}))
    return meta


# ---- load -------------------------------------------------------------------------------------------

# Models shipped inside the package, loaded by name wherever a checkpoint is taken (docs/pretrained.md).
PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
PRETRAINED = ("evolt-small",)


def pretrained_name(path: str | Path) -> str | None:
    """The shipped model that ``path`` names (``"evolt-small"``), unless a file or directory of that name
    exists here, which is then what is meant; else None."""
    text = str(path)
    return text if text in PRETRAINED and not Path(text).exists() else None


def resolve(path: str | Path) -> tuple[Path, Path]:
    """``(weights file, meta file)`` of a shipped model's name (:data:`PRETRAINED`), a checkpoint directory,
    ``.safetensors``/``.pth`` file or run directory; ``FileNotFoundError`` naming what was looked for."""
    name = pretrained_name(path)
    if name is not None:
        weights = PRETRAINED_DIR / f"{name}.safetensors"
        if not weights.is_file():
            raise FileNotFoundError(f"the pretrained model {name!r} is not in this installation "
                                    f"({weights} is missing): reinstall volt3d with its package data")
        return weights, weights.with_suffix(".json")
    path = Path(path)
    candidates = [path, path.with_name(path.name + ".old"), path / "checkpoints" / "best",
                  path / "checkpoints" / "last"]
    for p in candidates:
        if (p / WEIGHTS).is_file() and (p / META).is_file():
            return p / WEIGHTS, p / META
    if path.is_file() and path.suffix in (".safetensors", ".pth", ".pt"):
        return path, path.with_suffix(".json")
    raise FileNotFoundError(f"no checkpoint at {path}: expected a directory with {WEIGHTS} and {META}, a run "
                            "directory with checkpoints/best, a .safetensors file with a .json beside it, or "
                            f"the name of a shipped model ({', '.join(PRETRAINED)})")


def load_meta(path: str | Path) -> dict[str, Any]:
    """The meta dict of a checkpoint, checked for format and version."""
    weights, meta_path = resolve(path)
    if not meta_path.is_file():
        if weights.suffix in (".pth", ".pt"):
            return {}
        raise FileNotFoundError(f"checkpoint {weights}: its meta file {meta_path} is missing")
    meta = _read_json(meta_path, "checkpoint meta")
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
    return _load_tensors(weights, str(map_location)), None


def _describe(spec: dict) -> str:
    extra = f" with overrides {spec.get('overrides')}" if spec.get("overrides") else ""
    return f"{spec.get('name')!r} preset {spec.get('preset')!r}{extra}"


# The small CNN of VolT/EVolT-small before its patchify stem (docs/models.md): checkpoints written then
# record no overrides for it, and load with these.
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
    checkpoint from before the small CNN's patchify stem loads with :data:`LEGACY_SMALL_TRUNK`.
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


def init_weights(model: nn.Module, path: str | Path) -> dict[str, Any]:
    """Copy the weights of checkpoint ``path`` (a directory, a file or a shipped name) into ``model``: how
    a run fine-tunes (``TrainConfig.init_from``). Only the weights: the optimiser, step and RNG start
    afresh. The checkpoint must be of the same model (name, preset and overrides, so every key and shape
    fits); otherwise the error names it and both models. Returns the checkpoint's meta."""
    source, meta = load_model(path)
    state = source.state_dict()
    missing, unexpected, shapes = _mismatch(model.state_dict(), state)
    if missing or unexpected or shapes:
        raise ValueError(f"init_from {path}: its model {_describe(meta['model'])} does not fit this run's "
                         f"model: {len(missing)} missing keys {missing[:3]}, {len(unexpected)} unexpected "
                         f"keys {unexpected[:3]}, {len(shapes)} shape mismatches {shapes[:3]}")
    with torch.no_grad():
        for name, tensor in model.state_dict().items():
            tensor.copy_(state[name])
    return meta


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
    js = _read_json(path / STATE_JSON, "training state")
    keys = sorted(js) if isinstance(js, dict) else type(js).__name__
    if not isinstance(js, dict) or not {"loop", "rng", "optimizer"} <= set(js) \
            or not isinstance(js["loop"], dict):
        raise CorruptCheckpointError(f"training state {path / STATE_JSON}: expected an object with keys "
                                     f"loop, rng and optimizer, found {keys}")
    tensors = _load_tensors(path / STATE_TENSORS)
    try:
        unwrap(model).load_state_dict(state)
        if optimizer is not None:
            if js["optimizer"] is None:
                raise ValueError(f"{path / STATE_JSON} holds no optimiser state")
            _load_optimizer_state(optimizer, tensors, js["optimizer"])
        restore_rng(tensors, js["rng"])
    except (KeyError, TypeError, IndexError) as e:
        raise CorruptCheckpointError(f"training state {path}: does not fit this model and optimiser "
                                     f"({type(e).__name__}: {e})") from None
    return js["loop"]
