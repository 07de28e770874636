"""Reliability with bad data (docs/reliability.md): an unreadable sample is skipped, logged and counted while
training goes on, up to ``max_bad_samples``; `volt3d data check` names each bad file; a bad split file, a
missing object and a corrupt test render are one line naming the file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from reliability import cli, one_error_line
from test_engine import TINY, toy_root

from volt3d.checkpoint import save_checkpoint
from volt3d.models import create_model

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    return toy_root(tmp_path_factory.mktemp("toy"), {"train": 6, "val": 2, "test": 2}, views=3)


def _objects(root: Path, split: str) -> list[tuple[str, str]]:
    return [(e["taxonomy_id"], m) for e in json.loads((root / "ShapeNet.json").read_text()) for m in e[split]]


@pytest.fixture(scope="module")
def damaged(clean, tmp_path_factory) -> tuple[Path, dict[str, Path]]:
    """The toy root with three bad training objects: a truncated PNG, a truncated binvox, a listed PNG that
    is missing."""
    root = Path(shutil.copytree(clean, tmp_path_factory.mktemp("damaged") / "root"))
    (t0, m0), (t1, m1), (t2, m2) = _objects(root, "train")[:3]
    png = root / "ShapeNetRendering" / t0 / m0 / "rendering" / "01.png"
    png.write_bytes(png.read_bytes()[:60])
    vox = root / "ShapeNetVox32" / t1 / m1 / "model.binvox"
    vox.write_bytes(vox.read_bytes()[:-7])
    gone = root / "ShapeNetRendering" / t2 / m2 / "rendering" / "02.png"
    gone.unlink()
    return root, {"png": png, "binvox": vox, "missing": gone}


def test_unreadable_samples_are_skipped_logged_and_counted(damaged, tiny_yaml, tmp_path, capsys, fault):
    root, bad = damaged
    cases = {"png": fault("data", "a truncated render PNG in the training split"),
             "binvox": fault("data", "a truncated model.binvox in the training split"),
             "missing": fault("data", "a render listed in renderings.txt but missing")}
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", root, "--out", tmp_path / "run",
                    "--max-steps", 3)
    assert code == 0, err
    warnings = [line for line in err.splitlines() if "skipped an unreadable sample" in line]
    assert len(warnings) == 3, err
    for key, case in cases.items():
        line = next(w for w in warnings if str(bad[key]) in w)
        assert line.startswith("volt3d train: warning: skipped an unreadable sample (") and \
            "at most max_bad_samples=20), replaced by the next object" in case.saw(line)
    records = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert records[-1]["stopped"] == "max_steps" and records[-1]["bad_samples"] == 3
    assert any(r.get("bad_samples") for r in records if "loss" in r)
    assert json.loads((tmp_path / "run/checkpoints/last/meta.json").read_text())["step"] == 3
    for case in cases.values():
        case.kept("yes: training went on (3 of 3 steps, checkpoints written); the count is in metrics.jsonl "
                  "(bad_samples) and the messages in its last record")


def test_more_bad_samples_than_the_limit_stop_the_run(damaged, tiny_yaml, tmp_path, capsys, fault):
    root, bad = damaged
    case = fault("data", "more unreadable samples than `max_bad_samples=1`")
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", root, "--out", tmp_path / "run",
                    "--max-steps", 3, "max_bad_samples=1")
    line = case.saw(one_error_line(err))
    assert code == 1 and "training aborted: 2 unreadable samples, more than max_bad_samples=1" in line
    assert f"volt3d data check {root}" in line and "Last good checkpoint: none" in line
    case.kept("n/a: stopped in the first step, before any checkpoint")


def test_data_check_names_every_bad_file(damaged, capsys, fault):
    from volt3d.cli import main

    root, bad = damaged
    case = fault("data", "`volt3d data check` on a root with a truncated PNG, a truncated binvox, a missing "
                         "render")
    capsys.readouterr()
    assert main(["data", "check", str(root)]) == 1
    out = capsys.readouterr()
    lines = out.out.splitlines()
    for path in bad.values():
        assert any(str(path) in line for line in lines), path
    case.saw(f"{len(lines)} lines, one per problem, each naming the file; stderr: {out.err.strip()}")
    case.kept("n/a: reads only")


def test_a_bad_split_file_is_one_line(clean, tiny_yaml, tmp_path, capsys, fault):
    root = Path(shutil.copytree(clean, tmp_path / "root"))
    split = root / "ShapeNet.json"
    entries = json.loads(split.read_text())

    case = fault("data", "ShapeNet.json that is not JSON")
    split.write_text("[{")
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", root, "--out", tmp_path / "run")
    assert code == 1 and f"{split}: not valid JSON" in case.saw(one_error_line(err))
    case.kept("nothing written")

    case = fault("data", "a ShapeNet.json entry without its `val` key")
    split.write_text(json.dumps([{k: v for k, v in entries[0].items() if k != "val"}, *entries[1:]]))
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", root, "--out", tmp_path / "run")
    assert code == 1 and f"{split}: entry 0 lacks keys ['val']" in case.saw(one_error_line(err))
    case.kept("nothing written")

    case = fault("data", "the split lists an object that is not on disk")
    entries[0]["train"].append("not-there")
    split.write_text(json.dumps(entries))
    code, err = cli(capsys, "train", "--config", tiny_yaml, "--data", root, "--out", tmp_path / "run")
    assert code == 1 and "not on disk" in case.saw(one_error_line(err)) and "not-there" in err
    assert not (tmp_path / "run").exists()
    case.kept("nothing written")


def test_a_corrupt_test_render_stops_evaluate_with_one_line(clean, tmp_path, capsys, fault):
    case = fault("data", "`volt3d evaluate --workers 1` on a test split with a truncated PNG")
    root = Path(shutil.copytree(clean, tmp_path / "root"))
    t, m = _objects(root, "test")[0]
    png = root / "ShapeNetRendering" / t / m / "rendering" / "00.png"
    png.write_bytes(png.read_bytes()[:60])
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "ckpt", create_model("evolt", "small", **TINY), {"threshold": 0.3})
    code, err = cli(capsys, "evaluate", "--checkpoint", ckpt, "--data", root, "--views", "1", "--workers", 1,
                    "--fscore-workers", 1, "--out", tmp_path / "eval")
    line = case.saw(one_error_line(err, "evaluate"))
    assert code == 1 and f"{png}: corrupt or truncated image" in line and "Original Traceback" not in err
    assert not (tmp_path / "eval" / "results.json").exists()
    case.kept("yes: no partial results.json; the checkpoint's meta is unchanged")
