"""A run directory's lock, and the clean-up of what an interrupted write left in it.

One training process at a time writes a run directory. :class:`RunLock` holds ``RUN/.lock``: a POSIX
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
