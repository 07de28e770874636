"""Reliability with bad data (docs/reliability.md): an unreadable sample is skipped, logged and counted while
training goes on, up to ``max_bad_samples``; `volt3d data check` names each bad file; a bad split file, a
missing object and a corrupt test render are one line naming the file; `volt3d data generate` never rewrites
a root holding another dataset unless asked to."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from reliability import cli, files, one_error_line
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



SCHEMA = 'expected a JSON list of {"taxonomy_id"'


def _schema_cases(entries: list) -> dict[str, tuple[object, str]]:
    """fault -> (the content of ShapeNet.json, what the error line must say after the file's name)."""
    first, rest, tid = entries[0], entries[1:], entries[0]["taxonomy_id"]
    ids = "expected a list of model ids (text), found"
    return {
        "ShapeNet.json that is `[]`": ([], f": the split lists no categories (an empty list); {SCHEMA}"),
        "ShapeNet.json that is a list of garbage (`[1, \"x\"]`)": (
            [1, "x"], ': entry 0 is a number (1), expected an object {"taxonomy_id", "taxonomy_name"'),
        "ShapeNet.json that is an object, not a list": ({"train": []}, f": {SCHEMA}"),
        "a ShapeNet.json entry whose `taxonomy_id` is a number": (
            [{**first, "taxonomy_id": 3}, *rest],
            ": entry 0: key 'taxonomy_id': expected text, found a number (3)"),
        "a ShapeNet.json entry whose `train` is text": (
            [{**first, "train": "obj000"}, *rest], f": entry 0 ({tid}): key 'train': {ids} text"),
        "a ShapeNet.json entry whose `test` lists numbers": (
            [{**first, "test": [1, 2]}, *rest],
            f": entry 0 ({tid}): key 'test': {ids} an item that is a number (1)"),
    }


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_a_split_file_off_its_schema_is_one_line_naming_file_and_schema(clean, tiny_yaml, tmp_path, capsys,
                                                                        command, fault):
    root = Path(shutil.copytree(clean, tmp_path / "root"))
    split = root / "ShapeNet.json"
    cases = _schema_cases(json.loads(split.read_text()))
    argv = ["train", "--config", tiny_yaml, "--data", root, "--out", tmp_path / "run"]
    kept = "nothing written"
    if command == "evaluate":
        torch.manual_seed(0)
        ckpt = save_checkpoint(tmp_path / "ckpt", create_model("evolt", "small", **TINY), {"threshold": 0.3})
        argv = ["evaluate", "--checkpoint", ckpt, "--data", root, "--views", "1", "--workers", 0,
                "--fscore-workers", 1, "--out", tmp_path / "run"]
        cases = {k: v for k, v in cases.items() if "`[]`" in k or "`test`" in k}
        kept = "nothing written; the checkpoint's meta is unchanged"
    for name, (content, expected) in cases.items():
        case = fault("data", f"`volt3d {command}` with {name}")
        split.write_text(json.dumps(content))
        code, err = cli(capsys, *argv)
        line = case.saw(one_error_line(err, command))
        assert code == 1 and f"{split}{expected}" in line and len(err.splitlines()) == 1, err
        assert "unexpected" not in line and "Warning" not in err
        assert not (tmp_path / "run").exists()
        case.kept(kept)


def test_a_path_of_the_wrong_kind_says_what_it_is(clean, tiny_yaml, tmp_path, capsys, fault):
    notes, folder, nowhere = tmp_path / "notes.txt", tmp_path / "folder", tmp_path / "nowhere"
    notes.write_text("not a dataset\n")
    folder.mkdir()
    run = ["--data", clean, "--out", tmp_path / "run"]
    train = ["train", "--config", tiny_yaml, *run]
    dir_not_file, file_not_dir = "is a directory, expected a file", "is a file, expected a directory"
    cases = [
        ("`volt3d train --data` that is a file", [*train, "--data", notes],
         f"dataset root {notes}: {file_not_dir}"),
        ("`volt3d train --split-file` that is a directory", [*train, "--split-file", folder],
         f"split file {folder}: {dir_not_file}"),
        ("`volt3d train --config` that is a directory", ["train", "--config", folder, *run],
         f"config file {folder}: {dir_not_file}"),
        ("`volt3d evaluate --data` that does not exist", ["evaluate", "--data", nowhere],
         f"--data {nowhere} does not exist"),
        ("`volt3d analyze --split-file` that is a directory",
         ["analyze", "--data", clean, "--split-file", folder],
         f"--split-file {folder}: {dir_not_file}"),
        ("`volt3d data check` on a file", ["data", "check", notes], f"dataset root {notes}: {file_not_dir}"),
        ("`volt3d data generate --out` inside a file", ["data", "generate", "--out", notes / "set",
                                                        "--per-category", 1],
         f"--out {notes / 'set'}: cannot be made: {notes} is a file, not a directory"),
        ("`volt3d data show --out` that is a directory", ["data", "show", clean, "obj000", "--out", folder],
         f"--out {folder}: is a directory, expected a file name such as sheet.png"),
    ]
    for fault_text, argv, expected in cases:
        case = fault("data", fault_text)
        command = " ".join(argv[:2]) if argv[0] == "data" else argv[0]
        code, err = cli(capsys, *argv)
        assert code == 1 and expected in case.saw(one_error_line(err, command)), err
        assert not (tmp_path / "run").exists() and not list(folder.iterdir())
        case.kept("nothing written")


# ---- `volt3d data generate` over a root that holds a dataset -----------------------------------------------

@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> Path:
    """A root written by `volt3d data generate --per-category 3 --categories chair` (generator v2)."""
    from volt3d.cli import main

    root = tmp_path_factory.mktemp("generated") / "root"
    assert main(["data", "generate", "--out", str(root), "--per-category", "3", "--categories", "chair",
                 "--workers", "1", "-q"]) == 0
    return root


def _listed(split: Path) -> set[str]:
    return {m for e in json.loads(split.read_text()) for part in ("train", "val", "test") for m in e[part]}


def test_generate_over_another_dataset_is_refused_unless_overwrite(generated, tmp_path, capsys, fault):
    from volt3d.data.check import check_dataset

    root = Path(shutil.copytree(generated, tmp_path / "root"))
    split = root / "ShapeNet.json"
    before = files(root)
    generate = ["data", "generate", "--out", root, "--workers", 1]

    case = fault("data", "`volt3d data generate --per-category 2` on a root generated with "
                         "`--per-category 3`")
    code, err = cli(capsys, *generate, "--per-category", 2, "--categories", "chair")
    line = case.saw(one_error_line(err, "data generate"))
    assert code == 1 and f"{root} holds another dataset: {split} lists 3 objects of 1 category (chair 3); " \
        "these arguments write 2 objects of 1 category (chair 2); generate into another --out" in line
    assert "--overwrite" in line and files(root) == before
    case.kept("yes: every file of the root, byte for byte")

    case = fault("data", "`volt3d data generate --categories chair table` on that root (other categories)")
    code, err = cli(capsys, *generate, "--per-category", 3, "--categories", "chair", "table")
    line = case.saw(one_error_line(err, "data generate"))
    assert code == 1 and "these arguments write 6 objects of 2 categories (chair 3, table 3)" in line
    assert files(root) == before
    case.kept("yes: every file of the root, byte for byte")

    case = fault("data", "`volt3d data generate` with the arguments that wrote the root, again")
    code, err = cli(capsys, *generate, "--per-category", 3, "--categories", "chair")
    assert code == 0 and files(root) == before, err
    case.saw(f"exit status 0, stderr {err!r}: the root is complete, nothing is drawn again")
    case.kept("yes: every file of the root, byte for byte")

    case = fault("data", "`volt3d data generate --per-category 2 --overwrite` on that root")
    old = _listed(split)
    code, err = cli(capsys, *generate, "--per-category", 2, "--categories", "chair", "--overwrite")
    assert code == 0, err
    case.saw(next(x for x in err.splitlines() if "overwrite: deleted" in x))
    new, after = _listed(split), files(root)
    assert len(new) == 2 and new < old
    gone = (old - new).pop()
    assert not any(gone in name for name in after)  # deleted, not orphaned
    assert all(after[k] == before[k] for k in after if k != "ShapeNet.json")  # the others: not drawn again
    assert check_dataset(root) == []
    case.kept("n/a: replaced as asked; the 2 objects the new split lists are the same bytes (not drawn "
              "again), the third is deleted, not orphaned")


def test_generate_over_a_split_made_by_hand_is_refused(clean, tmp_path, capsys, fault):
    case = fault("data", "`volt3d data generate --generator v1` on a root with a ShapeNet.json made by hand "
                         "and no generator.json")
    root = Path(shutil.copytree(clean, tmp_path / "root"))
    before = files(root)
    code, err = cli(capsys, "data", "generate", "--out", root, "--per-category", 1, "--categories", "chair",
                    "--generator", "v1", "--workers", 1)
    line = case.saw(one_error_line(err, "data generate"))
    assert code == 1 and f"{root} holds another dataset: {root / 'ShapeNet.json'} lists 10 objects of 2 " \
        "categories (box 5, slab 5); these arguments write 1 object of 1 category (chair 1); there is no " \
        "generator.json beside it (a v1 dataset, or one not made by volt3d data generate)" in line
    assert files(root) == before
    case.kept("yes: every file of the root, ShapeNet.json included, byte for byte")
