"""SIGKILL at seeded random points of training, then resume: the final weights, optimiser state, RNG state
and loop position are bit-identical to an uninterrupted run's, on CPU (issue 13; docs/reliability.md).

    python benchmarks/bench_kill_resume.py                        # 12 points, writes kill_resume.json
    python benchmarks/bench_kill_resume.py --event-points 2 --time-points 0 --out /tmp/k.json

Two kinds of point, both drawn from a seeded RNG. An *event* point kills the trainer from inside at its
k-th event (an optimiser step, the start of an atomic file write, a rename; so a kill lands in the middle of
a checkpoint write, between the files of one, or in the swap of the new directory for the old), k uniform
over the events an uninterrupted run makes. A *time* point kills it from outside after a delay uniform over
the uninterrupted run's duration. Every run is a forked child of this process (SIGKILL gives it no chance to
clean up); a killed run is resumed until it finishes (a kill before the first checkpoint resumes from
nothing), then its ``checkpoints/last`` (and ``best``) are compared tensor by tensor with the uninterrupted
run's, and its checkpoint folder is checked for temporaries left by the kill (a point is ok when both
hold). The tiny EVolT of the tests on their toy data: 3 epochs of 4 steps, a checkpoint every step, a
validation every 3, random view counts, 2 DataLoader workers.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import random
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import safetensors.torch
import torch

REPO = Path(__file__).resolve().parents[1]

# A tiny EVolT (tests/test_engine.py) on the toy boxes: a checkpoint every step, a validation every 3.
RUN = dict(model="evolt", preset="small", batch_size=2, n_views_range=[1, 3], val_views=2, lr=3e-3,
           warmup_steps=2, log_every=1, epochs=100, max_steps=12, ckpt_every_steps=1, val_every_steps=3,
           threads=1, bf16=False, tensorboard=False, progress=False, preprocess={"horizontal_flip": False},
           loss="bce", eval_overhead=None)  # validations on their step schedule, not on the machine's speed


def _events(kill_at: int | None, count: list[int]) -> None:
    """Count this process's events (optimiser steps, file writes, renames); SIGKILL itself at ``kill_at``."""
    from volt3d import engine, fileio

    def tick() -> None:
        count[0] += 1
        if kill_at is not None and count[0] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)

    write, replace, build = fileio.atomic_write_bytes, os.replace, engine.build_optimizer

    def atomic_write_bytes(path, data):
        tick()
        return write(path, data)

    def os_replace(src, dst, **kw):
        tick()
        return replace(src, dst, **kw)

    def build_optimizer(model, cfg):
        opt = build(model, cfg)
        step = opt.step

        def counted_step(*a, **kw):
            out = step(*a, **kw)
            tick()
            return out
        opt.step = counted_step
        return opt

    fileio.atomic_write_bytes = atomic_write_bytes
    os.replace = os_replace
    engine.build_optimizer = build_optimizer


def _child(cfg: dict, kill_at: int | None, events_file: str | None) -> None:
    import warnings

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    from volt3d.engine import train
    from volt3d.recipe import TrainConfig, load_train_config

    count = [0]
    _events(kill_at, count)
    train(load_train_config(TrainConfig(), overrides=cfg), resume=True)
    if events_file:
        Path(events_file).write_text(str(count[0]))


def run_child(cfg: dict, *, kill_at: int | None = None, delay: float | None = None,
              events_file: Path | None = None) -> int:
    """Train ``cfg`` (resuming) in a forked child; kill it at event ``kill_at`` or after ``delay`` s. Its exit
    code (-9 when killed)."""
    ctx = multiprocessing.get_context("fork")
    proc = ctx.Process(target=_child, args=(cfg, kill_at, str(events_file) if events_file else None))
    proc.start()
    if delay is not None:
        proc.join(delay)
        if proc.is_alive():
            os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    return proc.exitcode


def final_state(run: Path) -> dict[str, Any]:
    """What a resumed run must reproduce: the tensors of last (and best), and last's loop and RNG JSON."""
    out: dict[str, Any] = {}
    for name in ("last", "best"):
        d = run / "checkpoints" / name
        if not d.is_dir():
            continue
        for f in ("model.safetensors", "training_state.safetensors"):
            if (d / f).is_file():
                out.update({f"{name}/{f}/{k}": v for k, v in safetensors.torch.load_file(d / f).items()})
        if (d / "training_state.json").is_file():
            js = json.loads((d / "training_state.json").read_text())
            js["loop"].pop("elapsed", None)  # seconds: the only parts of the state that are timings
            js["loop"].pop("overhead_s", None)
            out[f"{name}/training_state.json"] = js
    return out


def differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    diff = [f"only in one: {k}" for k in sorted(set(a) ^ set(b))]
    for k in sorted(set(a) & set(b)):
        same = torch.equal(a[k], b[k]) if isinstance(a[k], torch.Tensor) else a[k] == b[k]
        if not same:
            diff.append(k)
    return diff


def kill_resume(data: Path, work: Path, *, event_points: int, time_points: int, seed: int,
                overrides: dict | None = None, max_resumes: int = 3) -> dict:
    """Run the uninterrupted reference, then each point: kill, resume, compare. Returns the record."""
    cfg = {**RUN, "data_root": str(data), **(overrides or {})}
    ref = work / "reference"
    t = time.perf_counter()
    code = run_child({**cfg, "out_dir": str(ref)}, events_file=work / "events.txt")
    ref_seconds = time.perf_counter() - t
    if code != 0:
        raise RuntimeError(f"the uninterrupted run failed (exit {code})")
    n_events = int((work / "events.txt").read_text())
    expected = final_state(ref)
    rng = random.Random(seed)
    points = [("event", k) for k in sorted(rng.sample(range(1, n_events + 1), min(event_points, n_events)))]
    points += [("time", round(rng.uniform(0.05, 0.95) * ref_seconds, 3)) for _ in range(time_points)]
    results = []
    for i, (kind, where) in enumerate(points):
        out = work / f"point{i}"
        run_cfg = {**cfg, "out_dir": str(out)}
        code = run_child(run_cfg, kill_at=where if kind == "event" else None,
                         delay=where if kind == "time" else None)
        killed = code == -signal.SIGKILL
        state, step = out / "checkpoints" / "last" / "training_state.json", None
        if state.is_file():
            step = json.loads(state.read_text())["loop"]["step"]
        temps = sorted(p.name for p in (out / "checkpoints").glob(".*.tmp"))
        resumes, code = 0, code if not killed else None
        while code != 0 and resumes < max_resumes:
            code = run_child(run_cfg)
            resumes += 1
        diff = differences(expected, final_state(out)) if code == 0 else ["the resumed run failed"]
        left = sorted(p.name for p in (out / "checkpoints").glob(".*.tmp"))
        results.append({"kind": kind, "at": where, "killed": killed, "last_step_at_kill": step,
                        "temporaries_at_kill": temps, "temporaries_after_resume": left, "resumes": resumes,
                        "identical": not diff, "differences": diff[:5], "ok": not diff and not left})
        shutil.rmtree(out, ignore_errors=True)
    return {"events_per_run": n_events, "reference_seconds": round(ref_seconds, 2),
            "tensors_compared": sum(isinstance(v, torch.Tensor) for v in expected.values()),
            "points": results, "identical": sum(r["identical"] for r in results),
            "killed": sum(r["killed"] for r in results), "ok": sum(r["ok"] for r in results),
            "temporaries_left": sum(bool(r["temporaries_after_resume"]) for r in results)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--event-points", type=int, default=6)
    p.add_argument("--time-points", type=int, default=6)
    p.add_argument("--seed", type=int, default=13)
    p.add_argument("--workers", type=int, default=2, help="DataLoader workers of the runs (default 2)")
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "kill_resume.json")
    args = p.parse_args()
    torch.set_num_threads(1)
    sys.path.insert(0, str(REPO / "tests"))
    from test_engine import TINY, toy_root

    work = Path(tempfile.mkdtemp(prefix="volt3d-kill-"))
    load_before = os.getloadavg()
    t = time.perf_counter()
    try:
        data = toy_root(work / "data", {"train": 8, "val": 2, "test": 2}, views=6)
        record = kill_resume(data, work, event_points=args.event_points, time_points=args.time_points,
                             seed=args.seed, overrides={"model_overrides": TINY, "num_workers": args.workers})
    finally:
        shutil.rmtree(work, ignore_errors=True)
    record.update(command=" ".join(["python", *sys.argv]), seed=args.seed, run=RUN, workers=args.workers,
                  machine=f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores, torch "
                          f"{torch.__version__}", load_before=load_before, load_after=os.getloadavg(),
                  wall_s=round(time.perf_counter() - t, 1))
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    keys = ("events_per_run", "killed", "identical", "temporaries_left", "ok", "tensors_compared", "wall_s",
            "load_before")
    print(json.dumps({k: record[k] for k in keys}, indent=1))
    for r in record["points"]:
        print(f"  {r['kind']:5} {r['at']!s:>7}  killed={r['killed']!s:5} last step {r['last_step_at_kill']}, "
              f"temporaries {len(r['temporaries_at_kill'])} -> {len(r['temporaries_after_resume'])}, resumes "
              f"{r['resumes']}: {'identical' if r['identical'] else r['differences']}")
    return 0 if record["ok"] == len(record["points"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
