"""Reliability of `volt3d train` (docs/reliability.md): bad settings are refused before anything is written,
a non-finite model is never checkpointed, damaged run files are named, one run per directory, a run is never
started over, cut back or resumed as another model without a word (and a damaged last resumes from best),
Ctrl-C saves, a kill anywhere resumes bit for bit, a full disk loses nothing; `volt3d evaluate` checks its
--out first and leaves the checkpoint as it is.

Every test takes the ``fault`` fixture (conftest.py): the cases it tries go into docs/reliability.md."""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import signal
import sys
from pathlib import Path

import pytest
import torch

from volt3d import engine
from volt3d.cli import main
from volt3d.recipe import load_train_config

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_kill_resume import kill_resume  # noqa: E402
from reliability import cli, files, flip_bit, full_disk_for, one_error_line  # noqa: E402
from test_engine import TINY, config, toy_root, weights  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")

@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return toy_root(tmp_path_factory.mktemp("toy"), {"train": 4, "val": 2, "test": 2}, views=3)


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory) -> Path:
    """A run of 2 steps (one epoch): checkpoints/last and best at step 2."""
    out = tmp_path_factory.mktemp("trained") / "run"
    return engine.train(config(data, out, max_steps=2, n_views=3, threads=1, bf16=False))


@pytest.fixture
def run(trained, tmp_path) -> Path:
    """A copy of the trained run, to damage."""
    return Path(shutil.copytree(trained, tmp_path / "run"))


# ---- settings outside their domain: refused at once, nothing written ---------------------------------------

BAD_SETTINGS = [
    ("lr=inf", "config key 'lr': expected a finite number > 0"),
    ("lr=nan", "config key 'lr': expected a finite number > 0"),
    ("lr=0", "config key 'lr': expected a finite number > 0"),
    ("grad_clip=-1", "config key 'grad_clip': expected a finite number > 0 (or none)"),
    ("--max-steps 0", "--max-steps: expected an integer >= 1"),
    ("--max-steps -3", "--max-steps: expected an integer >= 1"),
    ("--time-budget -1", "--time-budget: expected a finite number > 0"),
    ("--epochs 0", "--epochs: expected an integer >= 1"),
    ("--workers -1", "--workers: expected an integer >= 0"),
    ("warmup_steps=-5", "config key 'warmup_steps': expected an integer >= 0"),
    ("batch_size=0", "config key 'batch_size': expected an integer >= 1"),
    ("batch_size=2.5", "config key 'batch_size': expected an integer"),
    ("grad_accum=0", "config key 'grad_accum': expected an integer >= 1"),
    ("min_lr_ratio=2", "config key 'min_lr_ratio': expected a finite number in [0, 1]"),
    ("weight_decay=-0.1", "config key 'weight_decay': expected a finite number >= 0"),
    ("thresholds=[]", "config key 'thresholds': expected at least one value"),
    ("thresholds=[0.5,1.5]", "config key 'thresholds': expected items each a finite number in (0, 1)"),
    ("n_views_range=[5,2]", "config key 'n_views_range': expected [lo, hi] with 1 <= lo <= hi"),
    ("n_views_range=[0,4]", "config key 'n_views_range': expected items each an integer >= 1"),
    ("seed=-1", "config key 'seed': expected an integer >= 0"),
    ("val_every_steps=0", "config key 'val_every_steps': expected an integer >= 1"),
    ("lr_scale.head=-2", "config key 'lr_scale': expected values each a finite number >= 0"),
    ("max_bad_samples=-1", "config key 'max_bad_samples': expected an integer >= 0"),
    ("preprocess.crop_size=0", "config key 'preprocess.crop_size': expected an integer >= 1"),
    ("preprocess.brightness=5", "config key 'preprocess.brightness': expected a finite number in [0, 1]"),
    ("schedule=linear", "config key 'schedule': expected 'cosine' or 'constant'"),
    ("loss=mse", "unknown loss 'mse'"),
    ("lrr=1", "unknown config key 'lrr'"),
    ("--device gpu", "device 'gpu': expected auto, cpu, cuda or cuda:K"),
    ("--device cuda:0", "torch sees no CUDA device"),
    ("val_views=100", "config key 'val_views': expected at most 3 views: the val objects have 3 renderings"),
    ("n_views=5", "config key 'n_views': expected at most 3 views: the train objects have 3 renderings"),
    ("n_views_range=[2,30]", "config key 'n_views_range': expected at most 3 views: the train objects have 3 "
                             "renderings"),
]


@pytest.mark.parametrize("setting, expected", BAD_SETTINGS, ids=[s for s, _ in BAD_SETTINGS])
def test_a_setting_outside_its_domain_is_refused_before_anything_is_written(
        setting, expected, data, tiny_yaml, tmp_path, capsys, fault):
    if "cuda" in setting and torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    case = fault("training", f"`volt3d train {setting}`")
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", data, "--out", tmp_path / "run",
                    *setting.split())
    assert code == 1 and expected in case.saw(one_error_line(err)) and len(err.splitlines()) == 1
    assert not (tmp_path / "run").exists()
    case.kept("nothing written: no run directory was made")


def test_a_config_file_value_outside_its_domain_names_the_file(data, tiny_yaml, tmp_path, capsys, fault):
    case = fault("training", "`--config FILE.yaml` holding `grad_clip: -1`")
    bad = tmp_path / "bad.yaml"
    bad.write_text(tiny_yaml.read_text() + "grad_clip: -1\n")
    code, err = cli(capsys, "train", "--config", bad, "--data", data, "--out", tmp_path / "run")
    line = case.saw(one_error_line(err))
    assert code == 1 and f"{bad}: key 'grad_clip': expected a finite number > 0" in line
    assert not (tmp_path / "run").exists()
    case.kept("nothing written")

    case = fault("training", "`--config FILE.yaml` that is not YAML")
    bad.write_text("lr: [1, 2\n")
    code, err = cli(capsys, "train", "--config", bad, "--data", data, "--out", tmp_path / "run")
    assert code == 1 and f"config file {bad}" in case.saw(one_error_line(err))
    case.kept("nothing written")


def test_out_that_is_a_file_is_named(data, tiny_yaml, tmp_path, capsys, fault):
    case = fault("training", "`--out` names an existing file")
    target = tmp_path / "notes.txt"
    target.write_text("keep me\n")
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", data, "--out", target, "--max-steps", 1)
    assert code == 1 and f"the run directory {target} is a file" in case.saw(one_error_line(err))
    assert target.read_text() == "keep me\n"
    case.kept("yes: the file is unchanged")


# ---- damaged run files on --resume -------------------------------------------------------------------------

def _flip_bit(path: Path) -> None:
    flip_bit(path, 0x01)


def _not_json(path: Path) -> None:
    path.write_text('{"lr": 0.1,')


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:100])


def _no_keys_rechecksummed(path: Path) -> None:
    from volt3d.checkpoint import write_checksums

    path.write_text("{}")
    write_checksums(path.parent)  # as if it had been written so: the check of its keys must catch it


LAST = "checkpoints/last"
DAMAGE = {  # what is done to which file of the run -> what the error line must say
    "config.json is not JSON": ("config.json", _not_json, "config.json is not valid JSON"),
    "training_state.json is not JSON": (f"{LAST}/training_state.json", _not_json,
                                        "training_state.json is corrupt: its sha256"),
    "training_state.json lacks its keys (checksums rewritten to match)": (
        f"{LAST}/training_state.json", _no_keys_rechecksummed,
        "training_state.json: expected an object with keys"),
    "training_state.safetensors truncated": (f"{LAST}/training_state.safetensors", _truncate,
                                             "training_state.safetensors is corrupt: its sha256"),
    "one bit flipped in last/model.safetensors": (f"{LAST}/model.safetensors", _flip_bit,
                                                  "model.safetensors is corrupt: its sha256"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_run_file_is_named_on_resume(damage, run, capsys, fault):
    case = fault("training", f"`volt3d train --resume`: {damage}")
    name, spoil, expected = DAMAGE[damage]
    spoil(run / name)
    before = files(run)
    code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 3)
    line = case.saw(one_error_line(err))
    assert code == 1 and expected in line and str(run / name) in line, line
    assert files(run) == before
    case.kept("yes: every file of the run is as it was (nothing resumed, nothing overwritten)")


def test_resuming_with_another_batch_size_is_refused(run, capsys, fault):
    case = fault("training", "`volt3d train --resume batch_size=4` on a run trained with batch_size 2")
    before = files(run / "checkpoints")
    code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 3, "batch_size=4")
    line = case.saw(one_error_line(err))
    assert code == 1 and f"cannot resume {run / 'checkpoints' / 'last'} with batch_size 4: it was trained " \
        "with batch_size 2" in line
    assert files(run / "checkpoints") == before
    case.kept("yes: the checkpoints are untouched")


# ---- a run is never started over, cut back or resumed as another model without a word ----------------------

def test_a_run_directory_holding_a_run_is_not_started_over(run, data, tiny_yaml, capsys, fault):
    case = fault("training", "`volt3d train --max-steps 1` without `--resume` into a run directory holding a "
                             "finished run")
    before = files(run)
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", data, "--out", run, "--max-steps", 1)
    line = case.saw(one_error_line(err))
    assert code == 1 and f"{run} already holds a training run (checkpoints/last at step 2, model 'evolt' " \
        "preset 'small'): continue it with --resume" in line and "replace it with --overwrite" in line
    assert files(run) == before
    case.kept("yes: every file of the run, byte for byte")

    case = fault("training", "`volt3d train --resume --overwrite`")
    code, err = cli(capsys, "train", "--resume", "--overwrite", "--out", run, "--max-steps", 3)
    assert code == 1 and "contradict each other" in case.saw(one_error_line(err))
    assert files(run) == before
    case.kept("yes: every file of the run, byte for byte")

    case = fault("training", "`volt3d train --overwrite --max-steps 1` over that run (with an eval/ of it, "
                             "and a file of the user's beside)")
    (run / "eval").mkdir()
    (run / "eval" / "results.json").write_text("{}")
    (run / "notes.txt").write_text("keep me\n")
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", data, "--out", run, "--max-steps", 1,
                    "--overwrite")
    assert code == 0, err
    assert "(checkpoints/last at step 2, model 'evolt' preset 'small')" in case.saw(
        next(x for x in err.splitlines() if "overwrite: deleted the run" in x))
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "loss" in r] == [1] and sum("stopped" in r for r in records) == 1
    assert json.loads((run / LAST / "meta.json").read_text())["step"] == 1
    assert len((run / "command.txt").read_text().splitlines()) == 1
    assert not (run / "eval").exists() and (run / "notes.txt").read_text() == "keep me\n"
    case.kept("n/a: replaced as asked; metrics.jsonl holds the new run's records only, the old eval/ is "
              "gone, the user's notes.txt stays")


def test_resuming_to_fewer_steps_than_the_run_has_changes_nothing(run, capsys, fault):
    case = fault("training", "`volt3d train --resume --max-steps 1` on a run at step 2")
    before = files(run)
    code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 1)
    line = case.saw(one_error_line(err))
    assert code == 1 and f"cannot resume {run / LAST} to --max-steps 1 (max_steps): the run is already at " \
        "step 2" in line
    assert files(run) == before
    case.kept("yes: every file of the run, config.json too, byte for byte")


RESUME_AS = {  # what `--resume` is given -> what the error line must say
    "--model volt": "as model 'volt' preset 'small': the run holds model 'evolt' preset 'small'; resume "
                    "without --model and --preset",
    "--preset paper": "as model 'evolt' preset 'paper': the run holds model 'evolt' preset 'small'",
    "model_overrides.d=16": "with model_overrides d=16: the run holds model 'evolt' preset 'small' built "
                            "with d=32, and ",
}


@pytest.mark.parametrize("given", list(RESUME_AS))
def test_resuming_as_another_model_names_the_run_s_model(given, run, capsys, fault):
    case = fault("training", f"`volt3d train --resume {given}` on a run of a tiny EVolT-small")
    before = files(run)
    code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 3, *given.split())
    line = case.saw(one_error_line(err))
    assert code == 1 and f"cannot resume {run / LAST} " in line and RESUME_AS[given] in line, line
    assert "size mismatch" not in err and "Missing key" not in err
    assert files(run) == before
    case.kept("yes: every file of the run, byte for byte")


def test_a_damaged_last_checkpoint_is_resumed_from_best(run, trained, tmp_path, capsys, fault):
    from volt3d.checkpoint import verify_checkpoint, write_checksums

    case = fault("training", "`volt3d train --resume` with one bit flipped in last/model.safetensors: the "
                             "way on")
    best = run / "checkpoints" / "best"
    flip_bit(run / LAST / "model.safetensors", 0x01)
    before = files(run)
    code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 3)
    line = case.saw(one_error_line(err))
    assert code == 1 and "model.safetensors is corrupt" in line
    assert f"cannot resume {run / LAST} (--resume-from best resumes {best}, step 2, instead" in line
    assert files(run) == before
    case.kept("yes: every file of the run, byte for byte")

    case = fault("training", "then `volt3d train --resume-from best --max-steps 3`")
    code, err = cli(capsys, "train", "--resume-from", "best", "--out", run, "--max-steps", 3)
    assert code == 0, err
    case.saw(next(x for x in err.splitlines() if "resuming from" in x))
    reference = Path(shutil.copytree(trained, tmp_path / "reference"))
    assert main(["train", "--resume", "--out", str(reference), "--max-steps", "3", "-q"]) == 0
    a, b = weights(run), weights(reference)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    verify_checkpoint(run / LAST)
    assert json.loads((run / LAST / "meta.json").read_text())["step"] == 3
    case.kept("yes: checkpoints/last is whole again, at step 3 with the weights of a resume from a healthy "
              "last, bit for bit")

    case = fault("training", "`volt3d train --resume-from best` where best holds no training state (as a "
                             "best written by an older volt3d)")
    for name in ("training_state.json", "training_state.safetensors"):
        (best / name).unlink()
    write_checksums(best)
    before = files(run)
    code, err = cli(capsys, "train", "--resume-from", "best", "--out", run, "--max-steps", 4)
    line = case.saw(one_error_line(err))
    assert code == 1 and f"{best} holds no training state" in line and f"init_from={best}" in line
    assert files(run) == before
    case.kept("yes: every file of the run, byte for byte")


# ---- evaluate: its --out checked first, the checkpoint left as it is --------------------------------------

def test_evaluate_checks_its_out_first_and_leaves_the_checkpoint_as_it_is(
        run, data, tmp_path, capsys, monkeypatch, fault):
    from volt3d import evaluation
    from volt3d.checkpoint import update_meta, verify_checkpoint

    best = run / "checkpoints" / "best"
    argv = ["evaluate", "--checkpoint", best, "--data", data, "--views", 1, "--workers", 0,
            "--fscore-workers", 1]
    predicted, predict = [], evaluation.predict
    monkeypatch.setattr(evaluation, "predict", lambda *a, **kw: predicted.append(1) or predict(*a, **kw))

    case = fault("training", "`volt3d evaluate --out notes.txt/eval` (a file where its folder would go)")
    notes = tmp_path / "notes.txt"
    notes.write_text("keep me\n")
    before = files(run)
    code, err = cli(capsys, *argv, "--out", notes / "eval")
    line = case.saw(one_error_line(err, "evaluate"))
    assert code == 1 and f"--out {notes / 'eval'}: cannot be made: {notes} is a file" in line
    assert not predicted and files(run) == before and notes.read_text() == "keep me\n"
    case.kept("yes: nothing evaluated, nothing written; the checkpoint and the file are unchanged")

    case = fault("training", "`volt3d evaluate` of a checkpoint whose meta.json holds threshold 0.45 (val "
                             "chooses another)")
    update_meta(best, threshold=0.45)
    before = files(best)
    code, err = cli(capsys, *argv, "--out", tmp_path / "eval")
    assert code == 0 and predicted and (tmp_path / "eval" / "results.json").is_file()
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert f"its meta.json keeps threshold 0.45; val chose {results['threshold']} at 1 views " \
        "(--store-threshold writes it there)" in case.saw(next(x for x in err.splitlines() if "keeps" in x))
    assert files(best) == before
    case.kept("yes: the checkpoint, meta.json included, byte for byte")

    case = fault("training", "`volt3d evaluate --store-threshold`")
    code, err = cli(capsys, *argv, "--out", tmp_path / "eval", "--store-threshold")
    stored = case.saw(next(x for x in err.splitlines() if "stored threshold" in x))
    assert code == 0 and "(chosen on val at 1 views; was 0.45) in its meta.json (--store-threshold)" in stored
    meta = json.loads((best / "meta.json").read_text())
    assert meta["threshold"] == results["threshold"] and meta["metrics"]["val_views"] == 1
    after = files(best)
    assert {k: v for k, v in after.items() if k != "meta.json"} == \
        {k: v for k, v in before.items() if k != "meta.json"}
    verify_checkpoint(best)
    case.kept("yes: only meta.json changed, as asked; the weights and state match their checksums")


def test_evaluate_to_a_place_it_cannot_write_stops_before_evaluating(run, data, capsys, fault):
    import tempfile

    try:
        with tempfile.TemporaryFile(dir="/sys"):
            pytest.skip("/sys is writable here")
    except OSError:
        pass
    case = fault("training", "`volt3d evaluate --out /sys/volt3d-eval` (a folder no file can be made in)")
    before = files(run)
    code, err = cli(capsys, "evaluate", "--checkpoint", run / "checkpoints" / "best", "--data", data,
                    "--views", 1, "--workers", 0, "--out", "/sys/volt3d-eval")
    line = case.saw(one_error_line(err, "evaluate"))
    assert code == 1 and "--out /sys/volt3d-eval: cannot write the results there (/sys: " in line
    assert files(run) == before
    case.kept("yes: nothing evaluated; the checkpoint is unchanged")


# ---- one run per directory; what a killed run leaves behind ------------------------------------------------

def _hold_lock(run: Path, ready, release, die: bool) -> None:
    from volt3d.rundir import RunLock

    RunLock(run).acquire()
    ready.set()
    if die:
        os.kill(os.getpid(), signal.SIGKILL)
    release.wait(60)


def _locked_by_child(run: Path, die: bool):
    ctx = multiprocessing.get_context("fork")
    ready, release = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_hold_lock, args=(run, ready, release, die))
    proc.start()
    assert ready.wait(30)
    return proc, release


def test_a_second_run_into_the_same_directory_is_refused(run, data, capsys, fault):
    case = fault("training", "a second `volt3d train --resume` into a run another process is training")
    proc, release = _locked_by_child(run, die=False)
    try:
        before = files(run / "checkpoints")
        code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 3)
        line = case.saw(one_error_line(err))
        assert code == 1 and f"{run} is in use by another training run (pid {proc.pid} on" in line
        assert files(run / "checkpoints") == before
    finally:
        release.set()
        proc.join(10)
    case.kept("yes: the first run's checkpoints are untouched")

    case = fault("API", "`engine.train` into a directory this process is already training")
    from volt3d.rundir import RunLock, RunLockedError

    with RunLock(run), pytest.raises(RunLockedError) as e:
        engine.train(config(data, run, max_steps=3), resume=True)
    case.saw(f"RunLockedError: {e.value}")
    case.kept("yes: nothing written")


def test_a_lock_and_temporaries_left_by_a_killed_run_are_cleaned_up(run, capsys, fault):
    lock_case = fault("training", "the lock of a run killed with SIGKILL")
    tmp_case = fault("training", "temporaries a kill left in the middle of a checkpoint write")
    proc, _ = _locked_by_child(run, die=True)
    proc.join(10)
    stale = [run / "checkpoints" / ".last.k1ll3d.tmp", run / ".config.json.k1ll3d.tmp"]
    stale[0].mkdir()
    (stale[0] / "model.safetensors").write_bytes(b"half a checkpoint")
    stale[1].write_text("{")
    code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 3)
    assert code == 0, err
    assert f"taking over the lock of pid {proc.pid}" in lock_case.saw(
        next(line for line in err.splitlines() if "lock" in line))
    assert json.loads((run / "checkpoints/last/meta.json").read_text())["step"] == 3
    lock_case.kept("yes: the run resumed from its last checkpoint (step 2 -> 3)")
    removed = next(line for line in err.splitlines() if "removed" in line)
    assert "removed 2 temporary file(s)" in tmp_case.saw(removed)
    assert not any(p.exists() for p in stale)
    tmp_case.kept("yes: the checkpoints are whole; the half-written copies are gone")


def test_kill_at_two_seeded_points_resumes_bit_for_bit(data, tmp_path, fault):
    """The fast version of benchmarks/bench_kill_resume.py: 2 points, 4 steps."""
    case = fault("training", "SIGKILL at 2 seeded random events of a run (steps, checkpoint writes, "
                             "renames), then `--resume`")
    record = kill_resume(data, tmp_path, event_points=2, time_points=0, seed=13,
                         overrides={"model_overrides": TINY, "num_workers": 0, "max_steps": 4,
                                    "val_every_steps": 2, "n_views_range": [1, 3]})
    assert record["killed"] == 2 and record["identical"] == 2 and record["temporaries_left"] == 0, record
    case.saw(f"the resumed runs end with the {record['tensors_compared']} tensors (weights, Adam moments, "
             "RNG) and loop state of an uninterrupted run, bit for bit; no temporaries left")
    case.kept("yes: bit-identical (10+ points: benchmarks/bench_kill_resume.py)")


# ---- never checkpoint a non-finite model -------------------------------------------------------------------

def _nan_after(steps: int):
    """build_optimizer whose optimiser turns one weight NaN from its ``steps``-th step on."""
    build = engine.build_optimizer

    def build_optimizer(model, cfg):
        opt = build(model, cfg)
        step, count = opt.step, [0]

        def nan_step(*a, **kw):
            out = step(*a, **kw)
            count[0] += 1
            if count[0] >= steps:
                with torch.no_grad():
                    next(model.parameters()).fill_(float("nan"))
            return out
        opt.step = nan_step
        return opt
    return build_optimizer


def test_non_finite_weights_are_never_written_over_a_good_checkpoint(run, capsys, monkeypatch, fault):
    case = fault("training", "weights turn NaN after a resume with `ckpt_every_steps=1` (a bad setting)")
    before = files(run / "checkpoints")
    monkeypatch.setattr(engine, "build_optimizer", _nan_after(1))
    code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 4, "ckpt_every_steps=1")
    line = case.saw(one_error_line(err))
    assert code == 1 and "training aborted at step 3: the model's weights hold NaN or inf" in line
    assert f"Last good checkpoint: {run / 'checkpoints' / 'last'} (step 2)" in line
    after = files(run / "checkpoints")
    for name in ("last/model.safetensors", "best/model.safetensors"):  # (last is rewritten at step 2: the
        assert after[name] == before[name]                               # resume validates the epoch's end)
    assert json.loads(after["last/meta.json"])["step"] == 2
    assert all(torch.isfinite(v).all() for v in weights(run).values())
    case.kept("yes: checkpoints/last and best keep the finite step-2 weights, byte for byte")


def test_a_run_whose_loss_stays_nan_names_a_checkpoint_that_exists(
        data, tiny_yaml, tmp_path, capsys, monkeypatch, fault):
    case = fault("training", "the loss is NaN from the first step (`max_nonfinite=2`), no checkpoint yet")
    monkeypatch.setattr(engine, "get_loss", lambda name: lambda logits, target: logits.sum() * float("nan"))
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", data, "--out", tmp_path / "run",
                    "--max-steps", 5, "max_nonfinite=2")
    line = case.saw(one_error_line(err))
    assert code == 1 and "non-finite for 2 consecutive steps" in line
    assert "last good checkpoint: none (no finite checkpoint has been written to this run)" in line
    assert not (tmp_path / "run" / "checkpoints").exists()
    case.kept("n/a: no checkpoint existed, and none was written")


# ---- Ctrl-C ------------------------------------------------------------------------------------------------

def _cli_child(argv: list[str], err_path: str, interrupt_at: int) -> None:
    fd = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(fd, 2)
    sys.stderr = os.fdopen(2, "w", buffering=1)
    get_loss, calls = engine.get_loss, [0]

    def interrupting(name):
        real = get_loss(name)

        def loss(logits, target):
            calls[0] += 1
            if calls[0] == interrupt_at:
                os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C: arrives in the middle of a step
            return real(logits, target)
        return loss

    engine.get_loss = interrupting
    code = main(argv)
    sys.stderr.flush()
    os._exit(code)


def test_ctrl_c_saves_a_checkpoint_and_exits_130(data, tiny_yaml, tmp_path, fault):
    case = fault("training", "Ctrl-C (SIGINT) in the middle of step 2 of 4")
    out, err_path = tmp_path / "run", tmp_path / "stderr.txt"
    argv = ["train", "--config", str(tiny_yaml), "--data", str(data), "--out", str(out), "--max-steps", "4"]
    proc = multiprocessing.get_context("fork").Process(target=_cli_child, args=(argv, str(err_path), 2))
    proc.start()
    proc.join(120)
    err = err_path.read_text().strip()
    assert proc.exitcode == 130 and "Traceback" not in err, err
    line = case.saw(err.splitlines()[-1])
    last = out / "checkpoints" / "last"
    assert line == f"volt3d train: interrupted at step 2: saved {last}; continue with --resume (resume=True)"
    assert json.loads((out / "checkpoints/last/meta.json").read_text())["step"] == 2
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert records[-1]["stopped"] == "interrupted"
    assert main(argv + ["--resume", "-q"]) == 0
    reference = engine.train(load_train_config(None, tiny_yaml, {"data_root": str(data), "max_steps": 4,
                                                                 "out_dir": str(tmp_path / "reference")}))
    a, b = weights(out), weights(reference)
    assert all(torch.equal(a[k], b[k]) for k in a)
    case.kept("yes: checkpoints/last at step 2; `--resume` ends with the weights of an uninterrupted run, "
              "bit for bit")


# ---- a full disk -------------------------------------------------------------------------------------------

def test_a_full_disk_during_a_checkpoint_write_names_it_and_keeps_the_old_one(
        run, capsys, monkeypatch, fault):
    case = fault("training", "the disk fills up while checkpoints/last is written (ENOSPC, /dev/full)")
    before = files(run / "checkpoints")
    full_disk_for(monkeypatch, "model.safetensors")
    code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 3)
    line = case.saw(one_error_line(err))
    last = run / "checkpoints"
    assert code == 1 and "cannot write checkpoint" in line and "No space left on device" in line
    assert "the previous one is intact" in line
    assert files(last) == before and not list(last.glob(".*.tmp"))
    case.kept("yes: the previous checkpoints, byte for byte; no temporary left")


def test_a_read_only_run_directory_is_one_line(run, capsys, monkeypatch, fault):
    case = fault("training", "the run directory is on a read-only file system (EROFS)")
    from volt3d import rundir

    real_open = os.open

    def read_only(path, flags, *args, **kw):
        if str(path).startswith(str(run)) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            raise OSError(30, "Read-only file system", str(path))
        return real_open(path, flags, *args, **kw)

    before = files(run)
    monkeypatch.setattr(rundir.os, "open", read_only)
    code, err = cli(capsys, "train", "--resume", "--out", run, "--max-steps", 3)
    monkeypatch.undo()
    assert code == 1 and f"{run / '.lock'}: Read-only file system" in case.saw(one_error_line(err))
    assert files(run) == before
    case.kept("yes: nothing was changed")
