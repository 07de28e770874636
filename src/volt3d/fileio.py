"""Atomic file writes: a reader of ``path`` sees the old file or the new one, never part of one.

Each write puts its bytes in ``.NAME.<pid>.tmp`` beside ``NAME`` (:func:`temporary_path`), fsyncs it,
renames it over ``NAME`` and fsyncs the directory, so the new file also survives a power cut once the
call returns. A process killed in the middle leaves only the temporary, which
:func:`volt3d.rundir.remove_stale_temporaries` deletes. One process writes one path at a time (the run
lock, :class:`volt3d.rundir.RunLock`, keeps a second training process out of a run directory).

:func:`check_path` and :func:`check_output_dir` are the one place that says what a path given by a user
actually is (missing, a file where a folder is expected, a folder where a file is expected).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def temporary_path(path: Path) -> Path:
    """Where the bytes of ``path`` go before the rename: ``.NAME.<pid>.tmp`` in the same directory."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def fsync_dir(path: str | Path) -> None:
    """Make the renames in directory ``path`` durable; a file system that cannot fsync a directory is
    left as it is."""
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
    """Write ``data`` to ``path`` (its folder made if missing) through :func:`temporary_path`: fsync,
    rename, fsync of the folder. An OSError (disk full, read-only) names ``path`` and leaves neither a
    partial file nor the temporary behind."""
    path = Path(path)
    tmp = temporary_path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if isinstance(e, OSError):
            raise OSError(e.errno, f"cannot write {path}: {e.strerror or e}", str(path)) from e
        raise
    fsync_dir(path.parent)
    return path


def check_path(path: str | os.PathLike, kind: str, what: str) -> Path:
    """``path`` as a Path when it is an existing ``kind`` ("file" or "directory"); otherwise an error that
    says what the path actually is: ``WHAT PATH does not exist`` (FileNotFoundError), ``WHAT PATH: is
    a directory, expected a file`` (IsADirectoryError), ``...: is a file, expected a directory``
    (NotADirectoryError). ``what`` names the path for the reader: a flag (``--data``), a role (``split
    file``), or both."""
    path = Path(path)
    if kind not in ("file", "directory"):
        raise ValueError(f"check_path: kind must be 'file' or 'directory', found {kind!r}")
    if not path.exists():
        parent = next((p for p in path.parents if p.exists()), None)
        also = f" ({parent} is a file)" if parent is not None and not parent.is_dir() else ""
        raise FileNotFoundError(f"{what} {path} does not exist{also}")
    if kind == "file" and path.is_dir():
        raise IsADirectoryError(f"{what} {path}: is a directory, expected a file")
    if kind == "directory" and not path.is_dir():
        raise NotADirectoryError(f"{what} {path}: is a file, expected a directory")
    return path


def check_output_dir(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a Path when it is a directory or can be made one (nothing on the way to it is a file);
    NotADirectoryError naming ``what`` and the file in the way otherwise. Makes nothing."""
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists():
            if p == path and not p.is_dir():
                raise NotADirectoryError(f"{what} {path}: is a file, expected a directory")
            if not p.is_dir():
                raise NotADirectoryError(f"{what} {path}: cannot be made: {p} is a file, not a directory")
            return path
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    return atomic_write_bytes(path, text.encode())


def json_bytes(obj: Any, *, indent: int = 2) -> bytes:
    """``obj`` as the JSON that :func:`atomic_write_json` writes: indented, keys in their order, a final
    newline."""
    return (json.dumps(obj, indent=indent) + "\n").encode()


def atomic_write_json(path: str | Path, obj: Any, *, indent: int = 2) -> Path:
    """:func:`atomic_write_bytes` of :func:`json_bytes`."""
    return atomic_write_bytes(path, json_bytes(obj, indent=indent))


__all__ = ["atomic_write_bytes", "atomic_write_json", "atomic_write_text", "check_output_dir", "check_path",
           "fsync_dir", "json_bytes", "temporary_path"]


@contextlib.contextmanager
def exclusive(folder: str | os.PathLike, what: str) -> Iterator[None]:
    """Hold an exclusive lock on the directory ``folder`` (``flock`` on the directory itself: no file is
    added, so a dataset's checksum does not change) while writing ``what`` into it. A second process that
    tries meanwhile gets a RuntimeError naming the folder at once, rather than both writing (and removing)
    the same temporary files. Where the platform has no ``flock`` the lock is skipped."""
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(f"{folder}: another process is writing {what} there now; wait for it to "
                               "finish (or stop it), then run this again: it resumes") from None
        yield
    finally:
        os.close(fd)
