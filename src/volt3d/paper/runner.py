"""Executing a plan: the dataset and its checksum, training and evaluating each run (resumable), the
progress line, and the report stage that writes the results and the document."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from volt3d.fileio import atomic_write_json
from volt3d.paper import records
from volt3d.paper.claims import _read, changes, ranking, summarize, tolerance, verdicts
from volt3d.paper.document import compare_previous, document
from volt3d.paper.environment import environment
from volt3d.paper.figures import figures
from volt3d.paper.plan import PaperPlan, RunSpec, estimate, plan_runs, plan_sizes
from volt3d.paper.tables import markdown_table, tables


def dataset_checksum(root: str | Path) -> str:
    """sha256 over the sorted relative paths and the bytes of every file under ``root`` outside hidden files
    and folders (a ``.volt3d-store``, an editor's swap file)."""
    root, h = Path(root), hashlib.sha256()
    hidden = lambda q: any(part.startswith(".") for part in q.relative_to(root).parts)  # noqa: E731
    for p in sorted(q for q in root.rglob("*") if q.is_file() and not hidden(q)):
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def prepare_data(plan: PaperPlan) -> dict[str, Any]:
    """Generate (or complete) the dataset, write the plan's split (:attr:`PaperPlan.split_file`: the test
    split capped at ``test_per_category`` per category, first ids in sorted order) and describe the data:
    preset, root, sizes, generator, sha256 (of the whole root)."""
    from volt3d.data.procedural.generate import DEFAULT, first_indices, generate_dataset, generate_objects

    cats = list(plan.categories) if plan.categories else None
    if plan.subset is not None:
        generate_objects(plan.data, first_indices(plan.per_category, plan.data_seed, plan.subset, cats),
                         plan.data_seed, DEFAULT, per_category=plan.per_category, workers=plan.workers,
                         progress=plan.progress)
    else:
        generate_dataset(plan.data, per_category=plan.per_category, seed=plan.data_seed, workers=plan.workers,
                         categories=cats, progress=plan.progress)
    split = json.loads((plan.data / "ShapeNet.json").read_text())
    k = plan.test_per_category
    scored = [{**e, "test": sorted(e["test"])[:k] if k is not None else e["test"]} for e in split]
    plan.split_file.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(scored, indent=1) + "\n"
    if not plan.split_file.is_file() or plan.split_file.read_text() != text:
        plan.split_file.write_text(text)
    sizes = {s: sum(len(e[s]) for e in split) for s in ("train", "val", "test")}
    return {"preset": f"procedural-{len(split)}", "root": str(plan.data), "per_category": plan.per_category,
            "subset_per_category": plan.subset, "seed": plan.data_seed,
            "generator": f"shapes {DEFAULT.shapes}, materials {DEFAULT.materials}", "split": sizes,
            "scored_test": sum(len(e["test"]) for e in scored), "split_file": str(plan.split_file),
            "sha256": dataset_checksum(plan.data)}


def run_config(plan: PaperPlan, run: RunSpec, cap_minutes: float | None = None):
    """The TrainConfig of one run: the shared recipe, the run's model, overrides and seed."""
    from volt3d.recipe import load_train_config

    n_train = plan_sizes(plan)["train"]
    epochs = math.ceil(plan.steps / max(1, n_train // plan.recipe["batch_size"]))
    return load_train_config(None, None, {
        **plan.train, "model": run.model, "preset": "small", "model_overrides": dict(run.overrides),
        "data_root": str(plan.data), "split_file": str(plan.split_file),
        "out_dir": str(plan.run_dir(run.name)), "max_steps": plan.steps, "seed": run.seed,
        "time_budget_minutes": cap_minutes, "progress": plan.progress,
        "val_every": max(1, epochs // 4)})  # about four validations, and one after the last step


def train_run(plan: PaperPlan, run: RunSpec, cap_minutes: float | None = None) -> dict:
    """Train or resume one run; ``RUN/paper-train.json`` marks it finished (steps, why it stopped)."""
    from volt3d.engine import train
    from volt3d.report import read_metrics

    d = plan.run_dir(run.name)
    marker = d / "paper-train.json"
    if marker.is_file():
        done = json.loads(marker.read_text())
        if done.get("steps_planned") != plan.steps:
            raise ValueError(f"{marker}: run {run.name!r} was trained for {done.get('steps_planned')} steps "
                             f"but this plan asks {plan.steps}; choose another --out or delete {d}")
        return done
    t0 = time.perf_counter()
    train(run_config(plan, run, cap_minutes), resume=True,
          command=f"volt3d paper --out {plan.out} --only {run.name}")
    stops = [r for r in read_metrics(d / "metrics.jsonl") if "stopped" in r]
    last = stops[-1] if stops else {}
    info = {"steps_planned": plan.steps, "steps": last.get("step"), "stopped": last.get("stopped"),
            "train_s": last.get("elapsed_s"), "session_wall_s": time.perf_counter() - t0,
            "time_cap_minutes": cap_minutes}
    atomic_write_json(marker, info)
    return info


def evaluate_run(plan: PaperPlan, run: RunSpec, root: str | Path | None = None,
                 sub: str = "eval") -> dict | None:
    """The protocol on the test split of ``root`` (default: the plan's data) into ``RUN/sub``; skipped when
    its results.json exists. On the real sample (no val there) the threshold chosen on procedural val
    is used."""
    from volt3d.evaluation import evaluate

    d = plan.run_dir(run.name)
    path = d / sub / "results.json"
    if path.is_file():
        return json.loads(path.read_text())
    if not (d / "checkpoints" / "best").is_dir():
        return None
    real = root is not None
    with warnings.catch_warnings():
        if real:
            warnings.simplefilter("ignore", RuntimeWarning)  # "no val objects": expected there
        return evaluate(d / "checkpoints" / "best", root or plan.data, None if real else plan.split_file,
                        out=d / sub,
                        views=sorted({1, 8, max(plan.views)} & set(plan.views)) if real else run.views,
                        batch_size=plan.eval_batch, num_workers=0 if real else plan.recipe["num_workers"],
                        fscore_workers=1 if real else plan.fscore_workers,
                        progress=plan.progress and not real, store_threshold=not real)


def _load() -> float | None:
    return round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None


class Progress:
    """Prints the stage (run k of n), the time so far and the ETA: the cost-table estimate of what is
    left, scaled by the pace measured on the stages done in this session."""

    def __init__(self, plan: PaperPlan, estimates: dict[str, float], n_runs: int):
        self.plan, self.left, self.n_runs = plan, dict(estimates), n_runs
        self.start, self.est_done, self.act_done = time.perf_counter(), 0.0, 0.0

    def eta_s(self) -> float:
        pace = self.act_done / self.est_done if self.est_done > 0 else 1.0
        return sum(self.left.values()) * pace

    def begin(self, stage: str, k: int | None = None, note: str = "") -> float:
        if self.plan.progress:
            run = f"run {k}/{self.n_runs}: " if k else ""
            so_far = (time.perf_counter() - self.start) / 60
            print(f"[volt3d paper] {run}{stage}{note} | {so_far:.1f} min so far | "
                  f"ETA {self.eta_s() / 60:.1f} min (budget {self.plan.budget_minutes:g} min)", flush=True)
        return time.perf_counter()

    def end(self, stage: str, t0: float, skipped: bool = False) -> float:
        dt, est = time.perf_counter() - t0, self.left.pop(stage, 0.0)
        if not skipped and stage != "data":  # the pace of training and evaluation (data is a fixed guess)
            self.est_done, self.act_done = self.est_done + est, self.act_done + dt
        return dt


def run_plan(plan: PaperPlan, only: Sequence[str] | None = None, command: str = "volt3d paper") -> dict:
    """Execute ``plan`` (finished stages are skipped, an interrupted run resumes), then write the results
    and the document. ``only``: the runs to execute now, in this order (``[]``: none, the report alone);
    finished others still enter the tables.
    Returns the summary written to ``RESULTS/paper.json``."""
    runs = plan_runs(plan)
    unknown = sorted(set(only or ()) - {r.name for r in runs})
    if unknown:
        raise ValueError(f"--only: unknown runs {unknown}; this plan has {', '.join(r.name for r in runs)}")
    by_name = {r.name: r for r in runs}
    todo = [by_name[n] for n in dict.fromkeys(only)] if only is not None else runs  # in the order asked
    est = estimate(plan)
    progress = Progress(plan, {k: v for k, v in est.items() if " " not in k or k.split(" ", 1)[1]
                               in {r.name for r in todo}}, len(todo))
    Path(plan.out).mkdir(parents=True, exist_ok=True)
    records.restore_state(plan)  # a fresh machine: the work log of the earlier sessions, from the record
    state_path = Path(plan.out) / records.STATE
    state = json.loads(state_path.read_text()) if state_path.is_file() else {"stages": {}}

    def stage(name: str, fn, k: int | None = None, done: bool = False):
        t0 = progress.begin(name, k, " (finished: skipped)" if done else "")
        load0 = _load()
        value = fn()
        dt = progress.end(name, t0, skipped=done)
        if not done:
            state["stages"][name] = state["stages"].get(name, 0.0) + dt
            # the 1-minute load average as the stage began and ended, per session (a resumed stage adds one)
            state.setdefault("load", {}).setdefault(name, []).append([load0, _load()])
            atomic_write_json(state_path, state)
            records.save_state(plan)
        return value

    data = stage("data", lambda: prepare_data(plan))
    back = records.restore(plan, runs, data["sha256"])  # runs finished on another machine: skipped here
    if back and plan.progress:
        print(f"[volt3d paper] restored from {Path(plan.results) / 'runs'}: {', '.join(back)}", flush=True)
    for k, run in enumerate(todo, 1):
        d = plan.run_dir(run.name)
        cap = est[f"train {run.name}"] / 60 * plan.time_cap if plan.time_cap else None
        stage(f"train {run.name}", lambda run=run, cap=cap: train_run(plan, run, cap), k,
              done=(d / "paper-train.json").is_file())
        stage(f"eval {run.name}", lambda run=run: evaluate_run(plan, run), k,
              done=(d / "eval" / "results.json").is_file())
        records.save(plan, run, origin(plan, data))
    summary = stage("report", lambda: write_results(plan, runs, data, command=command, stages=state["stages"],
                                                    started=time.perf_counter(), loads=state.get("load")))
    for run in runs:  # the real-object evaluations the report stage added
        records.save(plan, run, origin(plan, data))
    if plan.progress:
        doc = f", document {plan.doc}" if plan.doc else ""
        print(f"[volt3d paper] finished; {sum(state['stages'].values()) / 60:.1f} min of work in all "
              f"sessions; results in {plan.results}{doc}", flush=True)
    return summary


def origin(plan: PaperPlan, data: dict) -> dict:
    """What a run record names as its source: commit, date, machine and the data's sha256."""
    from volt3d.fast import bf16_supported

    env = environment("", own=(plan.results, plan.doc))
    return {"commit": env["commit"], "tree_modified": env["tree_modified"], "date": env["date"],
            "machine": env["machine"], "torch": env["torch"],
            "precision": "bf16 autocast" if bf16_supported() else "fp32 (no native bf16 on this CPU)",
            "data_sha256": data.get("sha256")}


def write_results(plan: PaperPlan, runs: Sequence[RunSpec], data: dict, *, command: str = "volt3d paper",
                  stages: dict[str, float] | None = None, started: float | None = None,
                  loads: dict[str, list] | None = None) -> dict:
    """Real-sample scores, the summary, figures, claims, ``RESULTS/{paper.json, tables.md, claims.md}``
    and the document; returns the summary (with ``claims``)."""
    res = Path(plan.results)
    res.mkdir(parents=True, exist_ok=True)
    real_note = None
    if plan.real_root and (Path(plan.real_root) / "ShapeNet.json").is_file():
        for r in runs:
            if r.role == "main":
                evaluate_run(plan, r, root=plan.real_root, sub="real")
    else:
        real_note = f"real R2N2 sample not found at {plan.real_root}: sim-to-real skipped"
    s = summarize(plan, runs)
    s["missing"] = [r.name for r in runs if not (plan.run_dir(r.name) / "eval" / "results.json").is_file()]
    evals = {r.model: _read(plan.run_dir(r.name) / "eval" / "results.json") for r in runs if r.role == "main"}
    evals = {m: ev for m, ev in evals.items() if ev is not None}
    s["origins"] = {r.name: records.origin_of(plan, r.name) for r in runs}
    s["other_data"] = records.other_data(plan, runs, data.get("sha256"))
    s["figures"] = figures(plan, s, evals)
    s["claims"] = verdicts(s)
    s["noise_tolerance"] = dict(zip(("value", "source"), tolerance(s), strict=True))
    stages = dict(stages or {})
    est = estimate(plan)
    if started is not None:
        stages["report"] = stages.get("report", 0.0) + time.perf_counter() - started
    s["timing"] = {"measured_wall_s": sum(stages.values()), "stages_s": stages, "estimate_s": est,
                   "estimate_total_s": sum(est.values()), "load": dict(loads or {})}
    s["dataset"], s["environment"] = data, environment(command, own=(plan.results, plan.doc))
    s["notes"] = [real_note] if real_note else []
    s["notes"] += compare_previous(s, _read(res / "paper.json"))
    if s["other_data"]:
        shas = sorted(set(s["other_data"].values()))
        s["notes"].append(
            f"runs {', '.join(s['other_data'])} were recorded on data with sha256 "
            f"{', '.join(x[:12] + '…' for x in shas)}, not this report's {data['sha256'][:12]}…; they were "
            f"accepted as the same data (--accept-data): their numbers were measured on those bytes (the "
            "same generator on another kind of CPU writes other last bits: docs/generator.md)")
    s["plan"] = {k: v for k, v in dataclasses.asdict(plan).items() if k != "progress"}
    s["plan"]["train"] = plan.recipe  # resolved, so that the record does not depend on the recipe's defaults
    s["ranking"] = ranking(s)
    s["changes"] = changes(s, _read(Path(plan.previous) / "paper.json") if plan.previous else None)
    t = tables(plan, s, evals)
    claims_md = markdown_table(["claim", "statement", "verdict", "numbers"],
                               [[c["claim"], c["statement"], f"**{c['verdict']}**", c["text"]]
                                for c in s["claims"]])
    (res / "claims.md").write_text(claims_md + "\n")
    (res / "tables.md").write_text("\n\n".join(f"## {k}\n\n{v}" for k, v in t.items()) + "\n")
    atomic_write_json(res / "paper.json", s)
    if plan.doc:
        Path(plan.doc).parent.mkdir(parents=True, exist_ok=True)
        Path(plan.doc).write_text(document(plan, s, t, claims_md))
    return s
