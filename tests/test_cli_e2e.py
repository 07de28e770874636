"""The CLI end to end on a tiny generated dataset (train → evaluate → analyze → report), and its errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from volt3d.cli import main
from volt3d.data.procedural.generate import generate_dataset

TINY = "{input_size: 32, small_channels: [8, 16], d: 32, heads: 2, d_ff: 64, enc_layers: 1, dec_layers: 1}"
CATEGORIES = ["03001627", "04379243"]  # chair, table


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return generate_dataset(tmp_path_factory.mktemp("proc") / "data", per_category=5, seed=0,
                            categories=CATEGORIES, progress=False)


@pytest.fixture(scope="module")
def run(data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "evolt-tiny"
    rc = main(["train", "--model", "evolt", "--preset", "small", "--data", str(data), "--out", str(out),
               "--max-steps", "4", f"model_overrides={TINY}", "batch_size=2", "n_views_range=[1,3]",
               "val_views=3", "num_workers=0", "progress=false", "log_every=1"])
    assert rc == 0
    return out


def test_train_writes_a_self_describing_run(run):
    for name in ("config.json", "config.yaml", "command.txt", "metrics.jsonl"):
        assert (run / name).is_file(), name
    assert list((run / "tensorboard").iterdir())
    config = json.loads((run / "config.json").read_text())
    assert config["model"] == "evolt" and config["model_overrides"]["d"] == 32 and config["max_steps"] == 4
    assert "volt3d train" in (run / "command.txt").read_text()
    meta = json.loads((run / "checkpoints" / "best" / "meta.json").read_text())
    assert meta["model"] == {"name": "evolt", "preset": "small", "overrides": config["model_overrides"]}
    assert meta["input_size"] == 32 and meta["preprocess"]["input_size"] == 32
    assert meta["threshold_source"] == "val" and meta["threshold"] in (0.2, 0.3, 0.4, 0.5)
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "loss" in r] == [1, 2, 3, 4]
    assert any("val_iou" in r for r in records)


def test_evaluate_analyze_report(run, data, tmp_path, capsys):
    ckpt = run / "checkpoints" / "best"
    assert main(["evaluate", "--checkpoint", str(ckpt), "--data", str(data), "--views", "1,3,24",
                 "--workers", "0", "--fscore-workers", "1", "--quiet", "--store-threshold"]) == 0
    results = json.loads((run / "eval" / "results.json").read_text())
    assert set(results["per_view"]) == {"1", "3", "24"} and results["threshold_source"] == "val"
    v24 = results["per_view"]["24"]
    assert v24["n"] == 2 and set(v24["per_category"]) == set(CATEGORIES)
    assert 0 <= v24["iou"] <= v24["iou_max_over_thresholds"] <= 1 and 0 <= v24["fscore"] <= 1
    assert v24["per_category"]["03001627"]["name"] == "chair"
    assert "| " in (run / "eval" / "results.md").read_text()
    meta = json.loads((ckpt / "meta.json").read_text())
    assert meta["threshold"] == results["threshold"] and meta["metrics"]["val_views"] == 24

    assert main(["analyze", "--checkpoint", str(ckpt), "--data", str(data), "--out", str(run / "analysis"),
                 "--objects", "2", "--views", "24"]) == 0
    assert (run / "analysis" / "analysis.json").is_file()
    assert list((run / "analysis").glob("*.png"))

    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 0
    html = (tmp_path / "report" / "report.html").read_text()
    assert "EVolT" in html and "volt3d train" in html


def test_evaluate_splits_the_objects_across_ranks_and_gathers(run, data, tmp_path, monkeypatch):
    """What two torchrun processes do, played in one process: each evaluates its own block of the val and
    test objects (distributed.shard) and gathers the per-object scores; rank 0's results equal those of
    a single process, and only rank 0 writes."""
    from volt3d import evaluation
    from volt3d.distributed import DistInfo

    ckpt = run / "checkpoints" / "best"
    kw = dict(views=[1, 3], num_workers=0, fscore_workers=1, fscore_max_objects=1, progress=False)
    single = evaluation.evaluate(ckpt, data, out=tmp_path / "single", **kw)
    sent, sizes = [], {0: [], 1: []}  # what rank 1 sends, in call order; the lengths each rank sends

    def sharded(rank: int) -> dict:
        calls = iter(range(10**6))

        def gather(info, obj):
            sizes[rank].append(len(obj))
            if rank == 1:
                sent.append(obj)
                return [obj, obj]  # rank 1's own results are not looked at
            return [obj, sent[next(calls)]]

        monkeypatch.setattr(evaluation, "setup_distributed", lambda device: DistInfo(rank, 2))
        monkeypatch.setattr(evaluation, "gather", gather)
        return evaluation.evaluate(ckpt, data, out=tmp_path / f"rank{rank}", **kw)

    sharded(1)
    assert not (tmp_path / "rank1").exists()  # only rank 0 writes
    merged = sharded(0)
    assert (tmp_path / "rank0" / "results.json").is_file()
    n_test = single["per_view"]["1"]["n"]
    assert sizes[0][1] + sizes[1][1] == n_test and sizes[0][1] > 0 and sizes[1][1] > 0  # one block each
    assert merged["threshold"] == single["threshold"]
    assert merged["val_iou"] == pytest.approx(single["val_iou"])
    for m in ("1", "3"):
        a, b = merged["per_view"][m], single["per_view"][m]
        assert a["n"] == b["n"] and a["fscore_n"] == b["fscore_n"] == 1  # the first object only
        assert a["iou"] == pytest.approx(b["iou"], abs=1e-6)
        assert a["fscore"] == pytest.approx(b["fscore"], abs=1e-6)
        assert a["per_category"].keys() == b["per_category"].keys()


def test_clear_errors(run, data, tmp_path, capsys):
    def error(argv) -> str:
        capsys.readouterr()
        assert main(argv) == 1
        return capsys.readouterr().err

    missing = str(tmp_path / "nope")
    assert "no checkpoint at" in error(["evaluate", "--checkpoint", missing, "--data", str(data)])
    ckpt = run / "checkpoints" / "best"
    err = error(["evaluate", "--checkpoint", str(ckpt), "--data", str(data), "--views", "30", "--quiet"])
    assert "30 requested" in err and "24 renderings" in err
    (tmp_path / "empty").mkdir()
    err = error(["train", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "r")])
    assert "ShapeNetRendering/" in err
    other = tmp_path / "other"
    other.mkdir()
    meta = json.loads((ckpt / "meta.json").read_text())
    (other / "model.safetensors").write_bytes((ckpt / "model.safetensors").read_bytes())
    (other / "meta.json").write_text(json.dumps({**meta, "model": {**meta["model"], "name": "volt9"}}))
    assert "volt9" in error(["evaluate", "--checkpoint", str(other), "--data", str(data)])
    (other / "meta.json").write_text(json.dumps({**meta, "model": {**meta["model"], "name": "volt"}}))
    assert "does not fit model" in error(["evaluate", "--checkpoint", str(other), "--data", str(data)])
    assert "unknown config key 'lrr'" in error(["train", "--data", str(data), "--out", str(tmp_path / "r"),
                                                "lrr=1"])


def test_help_is_complete(capsys):
    from volt3d import evaluation, images, inference
    from volt3d.cli import engine as cli_engine
    from volt3d.cli import inference as cli_inference

    assert cli_engine.EVAL_VIEWS == evaluation.EVAL_VIEWS
    for name, value in [("FORMATS", inference.FORMATS), ("MAX_VIEWS", inference.MAX_VIEWS),
                        ("METHODS", inference.METHODS), ("MAX_PIXELS", images.MAX_PIXELS),
                        ("MAX_FILE_BYTES", images.MAX_FILE_BYTES)]:
        assert getattr(cli_inference, name) == value, name
    for cmd in ("train", "evaluate", "analyze", "report", "demo", "reconstruct", "app", "paper",
                "data generate", "data check", "data show", "config keys"):
        with pytest.raises(SystemExit):
            main([*cmd.split(), "--help"])
        out = capsys.readouterr().out
        assert out.startswith(f"usage: volt3d {cmd}") and "--debug" in out and "--quiet" in out


def test_parser_imports_no_torch():
    """Building the parser, all ``volt3d --help`` does, imports no torch, trimesh or scipy (seconds of
    start-up): each command imports what it needs when it runs."""
    code = ("import sys, volt3d.cli; volt3d.cli.build_parser(); "
            "print(sorted({'torch', 'trimesh', 'scipy'} & set(sys.modules)))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "[]"
