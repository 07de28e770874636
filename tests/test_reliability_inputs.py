"""Reliability of what users pass (docs/reliability.md): every kind of image the Python API may be given
(``volt3d.load(...).reconstruct(x)``, ``prepare_views(x)``) is accepted or refused naming its type, shape and
dtype; the commands refuse a bad count or a run directory that is none before anything is written, and
take their positional arguments anywhere among the flags."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from reliability import cli, one_error_line, tiny_checkpoint
from test_engine import TINY, toy_root

import volt3d
from volt3d.checkpoint import save_checkpoint
from volt3d.image_sources import ImageError
from volt3d.inference import prepare_views
from volt3d.models import create_model

pytestmark = pytest.mark.usefixtures("one_thread")

H = W = 64


def _rgba() -> np.ndarray:
    """A dark square on a white, transparent background: uint8 (64, 64, 4)."""
    a = np.zeros((H, W, 4), np.uint8)
    a[..., :3] = 255
    a[16:48, 16:48] = (60, 40, 30, 255)
    return a


RGBA = _rgba()
RGB = RGBA[..., :3].copy()
GREY = np.asarray(Image.fromarray(RGB).convert("L"))


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return volt3d.load(tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny"), device="cpu", fast=False)


def _accepted(items: dict, expected: dict) -> str:
    """prepare_views of each item: one (137, 137, 4) view whose mask came from where ``expected`` says."""
    got = {}
    for name, item in items.items():
        views = prepare_views(item, warn=False)
        assert len(views) == 1 and views[0].rgba.shape == (137, 137, 4), name
        assert (views[0].rgba[..., 3] > 127).mean() > 0.1, name  # the square is found, not lost
        got[name] = views[0].mask_source
    found = {k: "estimated" if v == "segmented" else v for k, v in got.items()}  # no alpha: either estimate
    assert found == expected, got
    by_source: dict[str, list[str]] = {}
    for name, source in got.items():
        by_source.setdefault(source, []).append(name)
    return "accepted: " + "; ".join(f"{', '.join(names)} (mask: {s})" for s, names in by_source.items())


def _pil_images() -> dict[str, Image.Image]:
    rgb, rgba = Image.fromarray(RGB), Image.fromarray(RGBA)
    out = {m: rgb.convert(m) for m in ("1", "L", "P", "I", "F", "RGB", "CMYK", "YCbCr", "HSV", "LAB")}
    out |= {m: rgba.convert(m) for m in ("LA", "PA", "RGBA", "RGBa")}
    out["I;16"] = Image.fromarray(GREY.astype(np.uint16) * 257)  # a 16-bit grey image spans 0..65535
    return out


def test_every_pil_mode_is_accepted(fault):
    case = fault("API", "PIL images of every mode: 1, L, LA, P, PA, I, I;16, F, RGB, RGBA, RGBa, CMYK, "
                        "YCbCr, HSV, LAB")
    images = _pil_images()
    alpha = {"LA", "PA", "RGBA", "RGBa"}
    case.saw(_accepted(images, {m: "alpha" if m in alpha else "estimated" for m in images}))
    case.kept("n/a: reads only")


def test_every_array_dtype_and_layout_is_accepted_or_named(fault):
    case = fault("API", "numpy arrays of every usual dtype: bool, uint8, uint16, int64, float16/32/64 in "
                        "[0, 1]")
    items = {"bool": RGB < 128, "uint8": RGB, "uint16": RGB.astype(np.uint16) * 257,
             "int64": RGB.astype(np.int64), "float16": (RGB / 255).astype(np.float16),
             "float32": (RGB / 255).astype(np.float32), "float64": RGB / 255}
    case.saw(_accepted(items, dict.fromkeys(items, "estimated")))
    case.kept("n/a: reads only")

    case = fault("API", "numpy arrays (H, W), (H, W, 1), (H, W, 2) grey + alpha, (H, W, 3), (H, W, 4)")
    items = {"(H, W)": GREY, "(H, W, 1)": GREY[..., None], "(H, W, 2)": RGBA[..., 2:], "(H, W, 3)": RGB,
             "(H, W, 4)": RGBA}
    alpha = ("(H, W, 2)", "(H, W, 4)")
    case.saw(_accepted(items, {k: "alpha" if k in alpha else "estimated" for k in items}))
    case.kept("n/a: reads only")

    case = fault("API", "torch tensors (C, H, W) and (H, W, C), float in [0, 1] and uint8")
    chw = torch.from_numpy(RGBA).permute(2, 0, 1)
    items = {"(4, H, W) uint8": chw, "(4, H, W) float32": chw.float() / 255,
             "(H, W, 4) uint8": chw.permute(1, 2, 0), "(3, H, W) float64": chw[:3].double() / 255,
             "(H, W, 3) bfloat16": (chw[:3].permute(1, 2, 0) / 255).bfloat16()}
    alpha = ("(4", "(H, W, 4")
    case.saw(_accepted(items, {k: "alpha" if k.startswith(alpha) else "estimated" for k in items}))
    case.kept("n/a: reads only")

    case = fault("API", "a stack of views: numpy (M, H, W, 4) and torch (M, 4, H, W)")
    for stack in (np.stack([RGBA] * 3), torch.from_numpy(np.stack([RGBA] * 3)).permute(0, 3, 1, 2)):
        views = prepare_views(stack)
        assert len(views) == 3 and all(v.mask_source == "alpha" for v in views)
    case.saw("accepted: 3 views each")
    case.kept("n/a: reads only")


def test_paths_and_bytes_are_accepted(tmp_path, model, fault):
    case = fault("API", "`reconstruct(x)` with x a str path, a Path, the bytes of a PNG, a bytearray, a list "
                        "of them")
    path = tmp_path / "square.png"
    Image.fromarray(RGBA).save(path)
    data = path.read_bytes()
    grids = {name: model.reconstruct(x) for name, x in
             {"str": str(path), "Path": path, "bytes": data, "bytearray": bytearray(data),
              "list": [path, data, io.BytesIO(data).getvalue()]}.items()}
    for grid in grids.values():
        assert grid.shape == (32, 32, 32) and np.isfinite(grid).all()
    assert np.array_equal(grids["str"], grids["bytes"])
    case.saw(f"accepted: {', '.join(grids)} -> (32, 32, 32) grids; bytes decode as the file does")
    case.kept("n/a: reads only")


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[object, str]]:
    """fault -> (what is passed to reconstruct, what the message must say)."""
    return {
        "a float image in [0, 255]": (RGB.astype(np.float32), "float images must hold values in [0, 1], "
                                                             "found [30, 255]; divide a 0..255 image by 255"),
        "a float image with NaN": (np.full((H, W, 3), np.nan), "float image with NaN or infinite values"),
        "a complex array": (RGB.astype(np.complex64),
                            "dtype complex64 holds complex values; expected bool, uint8"),
        "an object array": (np.full((H, W), None, dtype=object), "dtype object holds Python objects"),
        "an int32 array holding -5 and 300": (np.array([[-5, 300]] * 32 * 16, np.int32).reshape(32, 32),
                                              "int32 images must hold values in [0, 255], found [-5, 300]"),
        "a 0-D array": (np.array(3.0), "found a 0-D array (one value, 3.0)"),
        "a 1-D array": (np.arange(10), "found a 1-D array of 10 values"),
        "an empty array (0, 0, 3)": (np.zeros((0, 0, 3), np.uint8), "empty array (shape (0, 0, 3))"),
        "a numpy array channels-first (3, H, W)": (np.ascontiguousarray(RGB.transpose(2, 0, 1)),
                                                   "which looks channels-first: transpose it to (H, W, C)"),
        "an array (H, W, 5)": (np.zeros((H, W, 5), np.uint8),
                               "<array uint8 (64, 64, 5)>: expected an array (H, W)"),
        "a 5-D tensor (1, M, 3, H, W) (a model input)": (torch.zeros(1, 2, 3, H, W),
                                                         "a stack of images is several views"),
        "a list nested in the list of images": (
            [[RGB, RGB]], "expected one image (a path, the bytes of an image file, a PIL image, or an "
                          "array/tensor"),
        "None": (None, "images: expected an image or a list of images of one object, found None"),
        "None among the images": ([RGB, None], "image 2 of 2: None: expected one image"),
        "a dict": ({"front": RGB}, "found a dict"),
        "a set": ({str(tmp_path / "a.png")}, "found a set (it has no order: use a list)"),
        "a number": (7, "found an int"),
        "bytes that are not an image": (b"not an image at all", "<19 bytes>: not an image"),
        "empty bytes": (b"", "<0 bytes>: no bytes, expected the contents of an image file"),
        "a URL": ("https://example.com/chair.png", "no such file (URLs are not fetched"),
    }


@pytest.mark.parametrize("name", list(_bad_inputs(Path("."))))
def test_a_bad_input_is_named_by_type_shape_and_dtype(name, model, tmp_path, fault):
    case = fault("API", f"`reconstruct(x)` with {name}")
    x, expected = _bad_inputs(tmp_path)[name]
    with pytest.raises(ValueError) as e:  # ImageError is a ValueError: the CLI's one error line
        model.reconstruct(x)
    message = case.saw(f"{type(e.value).__name__}: {e.value}")
    assert expected in message, message
    assert isinstance(e.value, ImageError) or name in ("None", "a dict", "a set", "a number")
    case.kept("n/a: reads only")


def test_max_views_0_is_refused_at_once(tmp_path, fault):
    case = fault("API", "`volt3d.load(ckpt, max_views=0)` and `prepare_views(x, max_views=0)`")
    for call in (lambda: volt3d.load(tmp_path / "not-even-read", max_views=0),
                 lambda: prepare_views(RGBA, max_views=0)):
        with pytest.raises(ValueError, match=r"max_views must be an integer >= 1 \(the most views per "
                                             r"object\), found 0") as e:
            call()
    case.saw(f"ValueError: {e.value}")
    case.kept("n/a: refused before the checkpoint is read")


# ---- the commands ------------------------------------------------------------------------------------------

def test_overrides_after_a_flag_are_taken_in_order(tiny_yaml, tmp_path, capsys, fault):
    from volt3d.cli import main

    case = fault("training", "`volt3d train --config C lr=0.002 --max-steps 5 warmup_steps=3 lr=0.001` "
                             "(KEY=VALUE before and after flags)")
    capsys.readouterr()
    code = main(["train", "--config", str(tiny_yaml), "--data", str(tmp_path), "--out", str(tmp_path / "run"),
                 "lr=0.002", "--max-steps", "5", "warmup_steps=3", "--print-config", "lr=0.001"])
    out = capsys.readouterr().out
    keys = dict(line.split(": ", 1) for line in out.splitlines() if line.startswith(("lr:", "warmup_steps:",
                                                                                   "max_steps:")))
    assert code == 0 and keys == {"lr": "0.001", "warmup_steps": "3", "max_steps": "5"}, out
    case.saw("accepted: " + ", ".join(f"{k}: {v}" for k, v in keys.items()) + " (the last lr wins)")
    case.kept("n/a: --print-config writes nothing")

    case = fault("training", "`volt3d train ... --max-steps 5 --bogus lr=0.001` (an unknown flag among them)")
    with pytest.raises(SystemExit) as e:
        main(["train", "--config", str(tiny_yaml), "--max-steps", "5", "--bogus", "lr=0.001"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert e.value.code == 2
    assert case.saw(err) == "volt3d train: error: unrecognized arguments: --bogus"  # only the flag is unknown
    case.kept("n/a: refused while parsing")


def test_report_needs_run_directories(tmp_path, capsys, fault):
    case = fault("training", "`volt3d report` on a directory that does not exist")
    missing = tmp_path / "nope"
    code, err = cli(capsys, "report", missing)
    assert code == 1 and f"report: run directory {missing} does not exist" in case.saw(one_error_line(err,
                                                                                                     "report"))
    assert not missing.exists()
    case.kept("yes: nothing made (the directory is not created)")

    case = fault("training", "`volt3d report` on an empty directory")
    empty = tmp_path / "empty"
    empty.mkdir()
    code, err = cli(capsys, "report", empty)
    line = case.saw(one_error_line(err, "report"))
    assert code == 1 and f"report: {empty} is not a run directory: it holds none of metrics.jsonl" in line
    assert list(empty.iterdir()) == []
    case.kept("yes: no empty report written")

    case = fault("training", "`volt3d report` on a file, and `--out` that is a file")
    notes = tmp_path / "notes.txt"
    notes.write_text("x\n")
    code, err = cli(capsys, "report", notes)
    assert code == 1 and "is a file, expected a directory" in case.saw(one_error_line(err, "report"))
    (empty / "metrics.jsonl").write_text('{"step": 1, "loss": 1.0}\n')
    code, err = cli(capsys, "report", empty, "--out", notes)
    assert code == 1 and f"--out {notes}: is a file, expected a directory" in one_error_line(err, "report")
    assert notes.read_text() == "x\n" and sorted(p.name for p in empty.iterdir()) == ["metrics.jsonl"]
    case.kept("yes: the file is unchanged, nothing written")


@pytest.fixture(scope="module")
def toy(tmp_path_factory) -> tuple[Path, Path]:
    """A toy root (3 views per object) and a tiny checkpoint for it."""
    tmp = tmp_path_factory.mktemp("toy")
    root = toy_root(tmp / "root", {"train": 2, "val": 2, "test": 2}, views=3)
    torch.manual_seed(0)
    return root, save_checkpoint(tmp / "ckpt", create_model("evolt", "small", **TINY), {"threshold": 0.3})


@pytest.mark.parametrize("objects", [0, -5])
def test_analyze_refuses_a_bad_count_and_leaves_nothing(objects, toy, tmp_path, capsys, fault):
    root, ckpt = toy
    case = fault("data", f"`volt3d analyze --objects {objects}`")
    out = tmp_path / "analysis"
    code, err = cli(capsys, "analyze", "--checkpoint", ckpt, "--data", root, "--views", 3, "--objects",
                    objects, "--out", out)
    line = case.saw(one_error_line(err, "analyze"))
    assert code == 1 and f"--objects must be >= 1, found {objects}" in line
    assert not out.exists()
    case.kept("yes: no output directory made")


def test_a_failed_analysis_leaves_no_output_directory(toy, tmp_path, capsys, fault):
    root, ckpt = toy
    case = fault("data", "`volt3d analyze` failing half-way (a truncated test render)")
    damaged = Path(shutil.copytree(root, tmp_path / "root"))
    split = json.loads((damaged / "ShapeNet.json").read_text())
    t, m = next((e["taxonomy_id"], e["test"][0]) for e in split if e["test"])
    for png in (damaged / "ShapeNetRendering" / t / m / "rendering").glob("*.png"):
        png.write_bytes(png.read_bytes()[:60])
    out = tmp_path / "new" / "analysis"
    code, err = cli(capsys, "analyze", "--checkpoint", ckpt, "--data", damaged, "--views", 3, "--objects", 2,
                    "--out", out)
    assert code == 1 and "corrupt or truncated image" in case.saw(one_error_line(err, "analyze"))
    assert not (tmp_path / "new").exists()
    case.kept("yes: the directories made for --out are removed again")


def test_evaluate_val_views_is_checked_and_named(toy, tmp_path, capsys, fault):
    root, ckpt = toy
    meta = (ckpt / "meta.json").read_text()
    common = ["evaluate", "--checkpoint", ckpt, "--data", root, "--views", "1", "--workers", 0,
              "--fscore-workers", 1, "--out", tmp_path / "eval"]
    case = fault("data", "`volt3d evaluate --val-views 0`")
    code, err = cli(capsys, *common, "--val-views", 0)
    assert code == 1 and "--val-views must be >= 1, found 0" in case.saw(one_error_line(err, "evaluate"))
    case.kept("yes: nothing written, the checkpoint's meta unchanged")

    case = fault("data", "`volt3d evaluate --val-views 99` on objects with 3 renderings")
    code, err = cli(capsys, *common, "--val-views", 99)
    line = case.saw(one_error_line(err, "evaluate"))
    assert code == 1 and "--val-views 99 requested, but objects have 3 renderings" in line
    assert "choose --val-views up to 3" in line and "choose --views" not in line
    assert not (tmp_path / "eval" / "results.json").exists() and (ckpt / "meta.json").read_text() == meta
    case.kept("yes: nothing written, the checkpoint's meta unchanged")

    case = fault("API", "`volt3d.evaluation.evaluate(..., val_views=0)`")
    from volt3d.evaluation import evaluate

    with pytest.raises(ValueError, match=r"val_views \(--val-views\) must be an integer >= 1, found 0") as e:
        evaluate(ckpt, root, views=[1], val_views=0, num_workers=0, fscore_workers=1, out=tmp_path / "eval")
    case.saw(f"ValueError: {e.value}")
    case.kept("yes: nothing written")
