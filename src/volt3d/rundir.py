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

What a run directory may become, decided before anything is written to it: :func:`claim_run` refuses to
start a run over one that is there (:class:`RunExistsError`, naming its step and model) unless the call
resumes it or asks to overwrite it (:func:`clear_run` then deletes it first, so that nothing of the two
runs mixes); :func:`check_resume` refuses to resume a checkpoint with settings it cannot continue under.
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


# What `volt3d train` writes into a run directory (a directory holding any of them holds a run), and what
# is made there from its checkpoints (evaluate, analyze, report): what ``overwrite`` deletes.
RUN_FILES = ("checkpoints", "metrics.jsonl", "config.json", "config.yaml", "command.txt", "tensorboard")
RUN_RESULTS = ("eval", "analysis", "report.html", "report.md")


class RunExistsError(FileExistsError):
    """The run directory holds a run, and the call neither resumes it nor asks to overwrite it."""


def checkpoint_meta(path: Path) -> dict | None:
    """The ``meta.json`` of the checkpoint directory ``path`` (or of ``path.old``, which a write cut short
    leaves); None when neither can be read."""
    for d in (path, path.with_name(path.name + ".old")):
        try:
            meta = json.loads((d / "meta.json").read_text())
        except (OSError, ValueError):
            continue
        if isinstance(meta, dict):
            return meta
    return None


def _model_text(spec) -> str:
    spec = spec if isinstance(spec, dict) else {}
    return f"model {spec.get('name')!r} preset {spec.get('preset', 'small')!r}"


def describe_run(run: Path) -> str:
    """What ``run`` holds, for a message: its newest checkpoint (step, model) or, before the first one, its
    files."""
    for name in ("last", "best"):
        meta = checkpoint_meta(run / "checkpoints" / name)
        if meta is not None:
            return f"checkpoints/{name} at step {meta.get('step', '?')}, {_model_text(meta.get('model'))}"
    return ", ".join(n for n in RUN_FILES if (run / n).exists()) + ", no checkpoint yet"


def claim_run(run: Path, *, resume: bool, overwrite: bool) -> None:
    """Refuse to start a run in ``run`` over the one it holds, before anything is written: unless ``resume``
    (continue it) or ``overwrite`` (replace it, :func:`clear_run`), a directory holding any of
    :data:`RUN_FILES` is refused with :class:`RunExistsError`, naming its step and model."""
    if resume and overwrite:
        raise ValueError("--resume and --overwrite (resume=True, overwrite=True) contradict each other: "
                         "--resume continues the run, --overwrite deletes it and starts afresh; give one")
    if not resume and not overwrite and any((run / n).exists() for n in RUN_FILES):
        raise RunExistsError(
            f"{run} already holds a training run ({describe_run(run)}): continue it with --resume "
            "(resume=True), replace it with --overwrite (overwrite=True: deletes its checkpoints, metrics "
            "and results first), or train into another --out")


def clear_run(run: Path) -> list[Path]:
    """Delete what a run wrote into ``run`` (:data:`RUN_FILES`) and what was made from it there
    (:data:`RUN_RESULTS`), so that a run started over it mixes with nothing; other files stay. Returns
    what was deleted. Call it only with the run's lock held."""
    what = describe_run(run)
    removed = []
    for p in (run / n for n in (*RUN_FILES, *RUN_RESULTS)):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
        else:
            continue
        removed.append(p)
    if removed:
        logger.info(f"overwrite: deleted the run that was in {run} ({what}): "
                    + ", ".join(p.name for p in removed))
    return removed


def resume_source(run: Path, cfg, *, resume: bool, resume_from: str, overwrite: bool,
                  log: bool = True) -> Path | None:
    """What ``volt3d train`` may do with ``run``, decided before anything is built or written: the
    checkpoint to resume (``RUN/checkpoints/RESUME_FROM``, "last" or "best"), or None to start afresh
    (``resume`` without a checkpoint, a new directory, or ``overwrite``). Refuses a run it would start over
    (:func:`claim_run`) and a resume that cannot continue (:func:`check_resume`)."""
    if resume_from not in ("last", "best"):
        raise ValueError(f"resume_from: expected 'last' or 'best', found {resume_from!r}")
    claim_run(run, resume=resume, overwrite=overwrite)
    source = run / "checkpoints" / resume_from
    if not resume:
        return None
    if not (source.is_dir() or source.with_name(source.name + ".old").is_dir()):
        if resume_from != "last":
            raise FileNotFoundError(f"no checkpoint {source} to resume from (--resume-from {resume_from})")
        if log:
            logger.info(f"no checkpoint in {source}: starting afresh")
        return None
    check_resume(source, cfg)
    if log and resume_from != "last":
        logger.info(f"resuming from {source}; checkpoints/last is replaced at the next save")
    return source


def check_resume(source: Path, cfg) -> None:
    """Refuse to resume the checkpoint ``source`` (``RUN/checkpoints/last`` or ``best``) under the
    TrainConfig ``cfg`` where it cannot continue, from its meta alone, before anything is built, read into
    a model or written: another model or preset; another batch_size or grad_accum (its position in the
    data and its LR schedule count batches of its size); a max_steps or epochs it has already passed; a
    checkpoint without training state. A meta that cannot be read passes: loading names what is wrong."""
    old = source.with_name(source.name + ".old")
    if source.name != "last" and not any((d / "training_state.json").is_file() for d in (source, old)):
        raise FileNotFoundError(
            f"{source} holds no training state (training_state.json: optimiser, RNG and loop position), "
            f"so it cannot be resumed; start a new run from its weights instead: init_from={source} --out "
            "NEW_RUN")
    meta = checkpoint_meta(source)
    if meta is None:
        return
    spec = meta.get("model") if isinstance(meta.get("model"), dict) else {}
    if spec and (spec.get("name"), spec.get("preset", "small")) != (cfg.model, cfg.preset):
        raise ValueError(f"cannot resume {source} as model {cfg.model!r} preset {cfg.preset!r}: the run "
                         f"holds {_model_text(spec)}; resume without --model and --preset (the run's own are "
                         f"kept), or train {cfg.model!r} into another --out (nothing was changed)")
    saved = meta.get("config") if isinstance(meta.get("config"), dict) else {}
    for key in ("batch_size", "grad_accum"):
        if key in saved and saved[key] != getattr(cfg, key):
            raise ValueError(f"cannot resume {source} with {key} {getattr(cfg, key)}: it was trained with "
                             f"{key} {saved[key]}, and its position in the data and its LR schedule count "
                             f"batches of that size; resume with {key}={saved[key]}, or train into a new "
                             "directory")
    for key, flag, at in (("max_steps", "--max-steps", "step"), ("epochs", "--epochs", "epoch")):
        limit, reached = getattr(cfg, key), meta.get(at)
        if limit is not None and isinstance(reached, int) and limit < reached:
            raise ValueError(f"cannot resume {source} to {flag} {limit} ({key}): the run is already at {at} "
                             f"{reached}; give {flag} above {reached} to train it further (nothing was "
                             "changed)")


def check_weights_fit(source: Path, model) -> None:
    """Refuse to resume ``source`` into ``model`` (built with this run's model_overrides) when its weights
    do not fit, from the header of its ``model.safetensors`` (the weights themselves are not read): the
    error names both sets of overrides instead of PyTorch's list of mismatched keys."""
    import safetensors

    meta = checkpoint_meta(source) or {}
    spec = meta.get("model") if isinstance(meta.get("model"), dict) else {}
    own = model.volt3d_spec
    if json.loads(json.dumps(own["overrides"])) == spec.get("overrides", {}):
        return
    weights = next((d / "model.safetensors" for d in (source, source.with_name(source.name + ".old"))
                    if (d / "model.safetensors").is_file()), None)
    if weights is None:
        return  # loading names what is missing
    try:
        with safetensors.safe_open(str(weights), framework="pt") as f:
            saved = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    except (OSError, TypeError, safetensors.SafetensorError):
        return  # loading names what is wrong with it
    mine = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    bad = sorted(set(saved) ^ set(mine)) + [f"{k}: checkpoint {saved[k]} vs model {mine[k]}"
                                            for k in sorted(set(saved) & set(mine)) if saved[k] != mine[k]]
    if bad:
        theirs, ours = spec.get("overrides") or {}, json.loads(json.dumps(own["overrides"]))
        keys = sorted(k for k in {*theirs, *ours} if theirs.get(k) != ours.get(k))
        asked = ", ".join(f"{k}={ours.get(k)}" for k in keys)
        held = ", ".join(f"{k}={theirs.get(k)}" for k in keys)
        raise ValueError(f"cannot resume {source} with model_overrides {asked}: the run holds "
                         f"{_model_text(spec)} built with {held}, and {len(bad)} of its weights do not fit "
                         f"(e.g. {bad[0]}); resume without those model_overrides (the run's own are kept), "
                         "or train into another --out (nothing was changed)")


def resume_state(source: Path, model, optimizer, map_location) -> dict:
    """:func:`volt3d.checkpoint.load_training_state` of ``source``; a damaged ``last`` is refused saying how
    to resume from ``best`` instead, where it can be (it holds training state and finite weights)."""
    from volt3d.checkpoint import CorruptCheckpointError, healthy_step, load_training_state

    try:
        return load_training_state(source, model, optimizer, map_location=map_location)
    except CorruptCheckpointError as e:
        best = source.with_name("best")
        step = healthy_step(best) if (best / "training_state.json").is_file() else None
        if source.name != "last" or step is None:
            raise
        raise CorruptCheckpointError(f"cannot resume {source} (--resume-from best resumes {best}, step "
                                     f"{step}, instead; resume_from='best'): {e}") from None
