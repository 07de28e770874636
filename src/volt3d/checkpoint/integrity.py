"""The files of a checkpoint directory and their sha256 checksums (``checksums.sha256``, which
``sha256sum -c`` reads): what is checked when a checkpoint file is read, and what is refused."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import safetensors
import safetensors.torch
import torch

from volt3d.fileio import atomic_write_bytes

WEIGHTS, META = "model.safetensors", "meta.json"
STATE_TENSORS, STATE_JSON = "training_state.safetensors", "training_state.json"
CHECKSUMS = "checksums.sha256"


class CorruptCheckpointError(ValueError):
    """A checkpoint file that cannot be used as written: its sha256 differs from the one recorded with
    it, or it is truncated or malformed. The message names the file."""


def sha256_of(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def checksum_file(path: Path) -> Path:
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


def checksum_text(sums: dict[str, str]) -> bytes:
    return "".join(f"{digest}  {name}\n" for name, digest in sorted(sums.items())).encode()


def write_checksums(directory: str | Path) -> Path:
    """(Re)write ``checksums.sha256`` of the checkpoint directory's weight and state files: how a checkpoint
    whose files were changed on purpose is accepted again."""
    directory = Path(directory)
    sums = {n: sha256_of((directory / n).read_bytes()) for n in (WEIGHTS, STATE_TENSORS, STATE_JSON)
            if (directory / n).is_file()}
    return atomic_write_bytes(directory / CHECKSUMS, checksum_text(sums))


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
    sums_file = checksum_file(path)
    expected = read_checksums(sums_file).get(path.name)
    if expected is None:
        return
    found = sha256_of(data) if data is not None else _file_sha256(path)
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


def read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(read_verified(path).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CorruptCheckpointError(f"{what} {path} is not valid JSON: {e}") from None


def load_tensors(path: Path, device: str = "cpu") -> dict[str, torch.Tensor]:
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
        if nonfinite(load_tensors(path / WEIGHTS)):
            return None
        return int(json.loads((path / META).read_text()).get("step", 0))
    except (OSError, ValueError, TypeError, AttributeError):
        return None
