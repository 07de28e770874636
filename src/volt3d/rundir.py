"""A run directory's lock, and the clean-up of what an interrupted write left in it.

One training process at a time writes a run directory, and this module holds what it writes besides the
checkpoints: :class:`RunLog` (``metrics.jsonl``, TensorBoard) and :func:`write_run_files` (the resolved
config and the command). :class:`RunLock` holds ``RUN/.lock``: a POSIX
record lock (``fcntl.lockf``), which the kernel drops when its process ends, however it ends, so the lock
of a process that was killed is simply taken over; unlike ``flock`` it is not inherited by the DataLoader
workers a run forks, which outlive a killed parent by a few seconds. The file records the holder's pid,
host and start time for the message a second run gets. POSIX locks are per process, so the paths this
process holds are also kept in :data:`_HELD` (a second ``train`` into the same directory from the same
process is refused too).

:func:`remove_stale_temporaries` deletes the ``.NAME.*.tmp`` files and directories that the atomic writes
of :mod:`volt3d.checkpoint` leave behind when the process dies in the middle of one; it is called with the
lock held, so no live writer's temporaries are touched.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import socket
import time
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: no lock, with a warning (volt3d is developed on Linux)
    fcntl = None

logger = logging.getLogger(__name__)

LOCK_NAME = ".lock"
_HELD: set[str] = set()


class RunLockedError(RuntimeError):
    """The run directory is being written by another training process."""


class RunLock:
    """``with RunLock(run):`` holds ``run/.lock`` (creating ``run``); :class:`RunLockedError` naming the
    holder when another process (or this one) holds it."""

    def __init__(self, run: str | os.PathLike):
        self.run = Path(run)
        self.path = self.run / LOCK_NAME
        self.fd: int | None = None
        self.key = ""

    def acquire(self) -> RunLock:
        self.run.mkdir(parents=True, exist_ok=True)
        self.key = os.path.realpath(self.path)
        if self.key in _HELD:
            raise RunLockedError(f"{self.run} is already being trained by this process; train into another "
                                 "directory (--out)")
        if fcntl is None:
            logger.warning(f"no file locks on this system: nothing stops a second run writing {self.run}")
            _HELD.add(self.key)
            return self
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            if e.errno in (errno.EAGAIN, errno.EACCES):  # held by another process
                raise RunLockedError(f"{self.run} is in use by another training run ({holder}); wait for "
                                     "it to finish or stop it, or train into another directory (--out)"
                                     ) from None
            logger.warning(f"cannot lock {self.path} ({e.strerror}): nothing stops a second run writing it")
            _HELD.add(self.key)
            return self
        previous = os.pread(fd, 4096, 0).decode(errors="replace").strip()
        if previous:
            logger.info(f"{self.path}: taking over the lock of {previous}, which is no longer running")
        stamp = f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}"
        os.ftruncate(fd, 0)
        os.pwrite(fd, (stamp + "\n").encode(), 0)
        self.fd = fd
        _HELD.add(self.key)
        return self

    def release(self) -> None:
        _HELD.discard(self.key)
        if self.fd is not None:
            try:
                os.ftruncate(self.fd, 0)  # the file stays (removing it would race a waiting locker)
            except OSError:
                pass
            os.close(self.fd)  # drops the lock
            self.fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def remove_stale_temporaries(*folders: str | os.PathLike) -> list[Path]:
    """Delete the ``.NAME.*.tmp`` files and directories directly in ``folders`` (what a write killed half-way
    leaves); returns them. Call it only with the run's lock held."""
    removed = []
    for folder in map(Path, folders):
        if not folder.is_dir():
            continue
        for p in sorted(folder.iterdir()):
            if not (p.name.startswith(".") and p.name.endswith(".tmp")):
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            removed.append(p)
    if removed:
        logger.info(f"removed {len(removed)} temporary file(s) left by an interrupted write: "
                    + ", ".join(str(p) for p in removed[:5]) + (" ..." if len(removed) > 5 else ""))
    return removed


class RunLog:
    """``metrics.jsonl`` (one JSON object per line, each with its wall-clock ``time``) and TensorBoard
    scalars (nested mappings as ``key/sub``), written by rank 0 only."""

    def __init__(self, run: Path, *, tensorboard: bool):
        self.path = run / "metrics.jsonl"
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run / "tensorboard"))

    def __call__(self, record: dict) -> None:
        try:
            with open(self.path, "a") as f:
                f.write(json.dumps({"time": time.time(), **record}) + "\n")
        except OSError as e:
            raise OSError(e.errno, f"cannot write {self.path}: {e.strerror or e}", str(self.path)) from e
        if self.writer is not None:
            for key, value in record.items():
                if isinstance(value, dict):
                    for k, v in value.items():
                        if isinstance(v, float | int):
                            self.writer.add_scalar(f"{key}/{k}", v, record["step"])
                elif isinstance(value, float | int) and key not in ("step", "epoch"):
                    self.writer.add_scalar(key, value, record["step"])
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def write_run_files(run: Path, config: dict, command: str | None, resumed: bool) -> None:
    """``config.json`` and ``config.yaml`` (the resolved config), and the command appended to
    ``command.txt`` (marked ``# resumed`` when it continues the run)."""
    import yaml

    from volt3d.fileio import atomic_write_json, atomic_write_text

    atomic_write_json(run / "config.json", config)
    atomic_write_text(run / "config.yaml", yaml.safe_dump(json.loads(json.dumps(config)), sort_keys=False))
    if command:
        with open(run / "command.txt", "a") as f:
            f.write(("# resumed\n" if resumed else "") + command + "\n")
