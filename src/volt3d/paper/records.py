"""Run records: the small outputs of each finished run, kept beside the results (``RESULTS/runs/NAME/``) so
that they are committed with them.

A plan resumed on a fresh machine has no run directories (they hold checkpoints and are not committed).
:func:`restore` copies each run's recorded files back into its run directory, so the runs finished in an
earlier session are skipped and still enter the tables; only the figures that need a model
(``volt3d.paper.figures.figures``) are limited to the runs whose checkpoints are on this machine.
The work log (``paper-state.json``: minutes and load per stage) is recorded and restored the same way.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from volt3d.fileio import atomic_write_bytes, atomic_write_json
from volt3d.paper.plan import PaperPlan, RunSpec

#: What a run directory holds besides its checkpoints: the training marker, the metrics log, the test
#: evaluation and the real-object evaluation (relative paths).
RECORD_FILES = ("paper-train.json", "metrics.jsonl", "eval/results.json", "real/results.json")
STATE = "paper-state.json"
#: Where a record says which commit, machine and data produced it.
ORIGIN = "record.json"


def record_dir(plan: PaperPlan, name: str) -> Path:
    return Path(plan.results) / "runs" / name


def _copy_if_changed(src: Path, dst: Path) -> bool:
    """Copy ``src`` over ``dst`` (atomically) unless ``dst`` holds the same bytes; True if it copied."""
    data = src.read_bytes()
    if dst.is_file() and dst.read_bytes() == data:
        return False
    atomic_write_bytes(dst, data)
    return True


def save(plan: PaperPlan, run: RunSpec, origin: dict) -> list[str]:
    """Copy ``run``'s recorded files that its run directory holds into its record (unchanged files are
    not rewritten) and write ``record.json`` (``origin``: commit, date, machine, data sha256) when a file
    changed or none exists. Returns the files copied."""
    d, r = plan.run_dir(run.name), record_dir(plan, run.name)
    copied = [f for f in RECORD_FILES if (d / f).is_file() and _copy_if_changed(d / f, r / f)]
    if copied or (r.is_dir() and not (r / ORIGIN).is_file()):
        files = sorted(f for f in RECORD_FILES if (r / f).is_file())
        atomic_write_json(r / ORIGIN, {**origin, "files": files})
    return copied


def origin_of(plan: PaperPlan, name: str) -> dict | None:
    p = record_dir(plan, name) / ORIGIN
    return json.loads(p.read_text()) if p.is_file() else None


def restore(plan: PaperPlan, runs: Iterable[RunSpec], data_sha256: str | None) -> list[str]:
    """Copy into each run directory the recorded files it lacks (files it has are never overwritten).
    A record made on other data bytes than ``data_sha256`` is an error naming it (its numbers would be
    mixed with runs on these bytes) unless its checksum starts with one of ``plan.accept_data``: the
    caller's statement that those bytes count as the same data (e.g. the same generator on another CPU,
    whose renders differ in rounding); :func:`other_data` lists such runs for the document.
    Returns the names of the runs something was restored for."""
    restored = []
    for run in runs:
        r, d = record_dir(plan, run.name), plan.run_dir(run.name)
        if not r.is_dir():
            continue
        origin = origin_of(plan, run.name) or {}
        recorded = origin.get("data_sha256")
        accepted = any(recorded.startswith(a) for a in plan.accept_data) if recorded else False
        if data_sha256 and recorded and recorded != data_sha256 and not accepted:
            raise ValueError(f"{r / ORIGIN}: run {run.name!r} was recorded on data sha256 {recorded[:12]}… "
                             f"but {plan.data} has {data_sha256[:12]}…; regenerate the data or delete {r} to "
                             "train the run again (or pass --accept-data with its checksum if the bytes "
                             "count as the same data)")
        missing = [f for f in RECORD_FILES if (r / f).is_file() and not (d / f).is_file()]
        for f in missing:
            _copy_if_changed(r / f, d / f)
        if missing:
            restored.append(run.name)
    return restored


def save_state(plan: PaperPlan) -> None:
    src = Path(plan.out) / STATE
    if src.is_file():
        _copy_if_changed(src, Path(plan.results) / "runs" / STATE)


def restore_state(plan: PaperPlan) -> bool:
    """Copy the recorded work log into ``OUT`` when ``OUT`` has none; True if it did."""
    src, dst = Path(plan.results) / "runs" / STATE, Path(plan.out) / STATE
    if src.is_file() and not dst.is_file():
        _copy_if_changed(src, dst)
        return True
    return False


def has_checkpoint(plan: PaperPlan, name: str) -> bool:
    return (plan.run_dir(name) / "checkpoints" / "best" / "model.safetensors").is_file()


def other_data(plan: PaperPlan, runs: Iterable[RunSpec], data_sha256: str | None) -> dict[str, str]:
    """``{run: data sha256}`` of the recorded runs made on other bytes than ``data_sha256``."""
    out = {}
    for run in runs:
        recorded = (origin_of(plan, run.name) or {}).get("data_sha256")
        if recorded and data_sha256 and recorded != data_sha256:
            out[run.name] = recorded
    return out
