"""Reliability of `volt3d reconstruct` (docs/reliability.md): every bad image, output or checkpoint is one
line naming it, exit 1, and nothing half-written is left where the output was to go."""

from __future__ import annotations

import json
import os
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from reliability import cli, flip_bit, one_error_line, tiny_checkpoint

from volt3d.images import ImageError, prepare_image

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "best")


@pytest.fixture(scope="module")
def views(sample_root) -> list[Path]:
    return sorted((sample_root / "ShapeNetRendering").glob("03001627/*/rendering/0[0-2].png"))


def _png_header_only(path: Path, side: int) -> Path:
    """A PNG whose header claims side × side pixels (a few hundred bytes on disk: a decompression bomb)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
                     + chunk(b"IEND", b""))
    return path


def _bad_inputs(tmp: Path, views: list[Path]) -> dict[str, tuple[list, str]]:
    """name -> (extra arguments, what the error line must say)."""
    text = tmp / "notes.png"
    text.write_text("not a picture\n")
    cut = tmp / "cut.png"
    cut.write_bytes(views[0].read_bytes()[:200])
    empty = tmp / "empty.png"
    empty.write_bytes(b"")
    folder = tmp / "folder.png"
    folder.mkdir()
    bomb = _png_header_only(tmp / "bomb.png", 60_000)
    out = str(tmp / "out" / "object.glb")
    v = [str(p) for p in views]
    return {
        "an image that does not exist": ([str(tmp / "nope.png"), "--out", out], "nope.png: no such file"),
        "a text file named .png": ([str(text), "--out", out], "notes.png: not an image"),
        "a truncated PNG": ([str(cut), "--out", out], "cut.png: "),
        "an empty file": ([str(empty), "--out", out], "empty.png: empty file"),
        "a directory given as an image": ([str(folder), "--out", out], "folder.png: is a directory"),
        "a PNG whose header claims 60,000 × 60,000 px": ([str(bomb), "--out", out], "bomb.png: "),
        "`--out` with an unknown extension": ([*v, "--out", str(tmp / "out" / "object.stl")],
                                              "unknown extension '.stl'"),
        "`--out` that is a directory": ([*v, "--out", str(tmp / "out.glb")], "is a directory"),
        "`--out` in a directory that does not exist": ([*v, "--out", str(tmp / "no" / "such" / "o.glb")],
                                                       "output directory"),
        "`--threshold 1.5`": ([*v, "--out", out, "--threshold", "1.5"], "--threshold must be in (0, 1)"),
        "more images than `--max-views`": ([*v, "--out", out, "--max-views", "2"],
                                           "3 images given, the limit"),
        "two masks for three images": ([*v, "--out", out, "--mask", v[0], v[1]], "2 masks for 3 images"),
        "`--max-views 0`": ([*v, "--out", out, "--max-views", "0"], "--max-views must be >= 1, found 0"),
        "a mask that does not exist": ([v[0], "--out", out, "--mask", str(tmp / "nomask.png")],
                                       "nomask.png: no such file"),
        "`--out` inside a file": ([*v, "--out", str(text / "o.glb")],
                                  "notes.png: is a file, expected a directory"),
        "`--save-views` that is a file": ([*v, "--out", out, "--save-views", str(text)],
                                          "--save-views " + str(text) + ": is a file, expected a directory"),
        "`VOLT3D_MAX_PIXELS` that is not a number": (
            [*v, "--out", out], "VOLT3D_MAX_PIXELS: expected a number of pixels >= 1 (e.g. 200000000), "
                                "found 'lots'"),
    }


CASES = ["an image that does not exist", "a text file named .png", "a truncated PNG", "an empty file",
         "a directory given as an image", "a PNG whose header claims 60,000 × 60,000 px",
         "`--out` with an unknown extension", "`--out` that is a directory",
         "`--out` in a directory that does not exist", "`--threshold 1.5`", "more images than `--max-views`",
         "two masks for three images", "`--max-views 0`", "a mask that does not exist",
         "`--out` inside a file", "`--save-views` that is a file", "`VOLT3D_MAX_PIXELS` that is not a number"]


@pytest.mark.parametrize("name", CASES)
def test_bad_input_is_one_line_naming_it(name, ckpt, views, tmp_path, capsys, monkeypatch, fault):
    case = fault("reconstruct", name)
    if "VOLT3D_MAX_PIXELS" in name:
        monkeypatch.setenv("VOLT3D_MAX_PIXELS", "lots")
    (tmp_path / "out").mkdir()
    (tmp_path / "out.glb").mkdir()
    args, expected = _bad_inputs(tmp_path, views)[name]
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, *args)
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and expected in line and len(err.splitlines()) == 1, err
    assert list((tmp_path / "out").iterdir()) == []
    case.kept("nothing written where the output was to go")


def _flip(path: Path) -> None:
    flip_bit(path, 0x04)


def _model_is_text(path: Path) -> None:
    meta = json.loads((path / "meta.json").read_text())
    (path / "meta.json").write_text(json.dumps({**meta, "model": "evolt"}))


CHECKPOINTS = {
    "`--checkpoint` that does not exist": (None, "no checkpoint at"),
    "`--checkpoint` with one bit flipped in its weights": (lambda p: _flip(p / "model.safetensors"),
                                                           "model.safetensors is corrupt: its sha256"),
    "`--checkpoint` whose meta.json names its model as text": (_model_is_text,
                                                               "key 'model': expected an object"),
    "`--checkpoint` whose meta.json is cut short": (
        lambda p: (p / "meta.json").write_text((p / "meta.json").read_text()[:40]), "is not valid JSON"),
}


@pytest.mark.parametrize("name", list(CHECKPOINTS))
def test_a_bad_checkpoint_is_one_line_naming_it(name, ckpt, views, tmp_path, capsys, fault):
    case = fault("reconstruct", name)
    spoil, expected = CHECKPOINTS[name]
    path = tmp_path / "missing"
    if spoil is not None:
        path = Path(shutil.copytree(ckpt, tmp_path / "ckpt"))
        spoil(path)
    out = tmp_path / "object.glb"
    code, err = cli(capsys, "reconstruct", "--checkpoint", path, *views, "--out", out)
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and expected in line and str(path) in line
    assert not out.exists()
    case.kept("nothing written")


def test_cuda_without_cuda_is_one_line(ckpt, views, tmp_path, capsys, fault):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    case = fault("reconstruct", "`--device cuda:0` on a machine without CUDA")
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, *views, "--out", tmp_path / "o.glb",
                    "--device", "cuda:0")
    assert code == 1 and "torch sees no CUDA device; use --device cpu" in case.saw(one_error_line(err,
                                                                                                  "reconstruct"))
    case.kept("nothing written")


@pytest.mark.parametrize("ext", [".glb", ".npy", ".binvox"])
def test_a_full_disk_leaves_no_partial_output(ext, ckpt, views, tmp_path, capsys, fault):
    case = fault("reconstruct", f"the disk is full when the {ext} output is written (ENOSPC, /dev/full)")
    out = tmp_path / f"object{ext}"
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    tmp.symlink_to("/dev/full")  # where the atomic write puts its bytes first
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, *views, "--out", out, "--threshold", "0.2")
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and f"cannot write {out}: No space left on device" in line
    assert sorted(tmp_path.iterdir()) == []
    case.kept("yes: no partial output, no temporary left")


def test_photos_without_alpha(ckpt, views, tmp_path, capsys, fault):
    rgba = np.asarray(Image.open(views[0]).convert("RGBA")).astype(np.float32)
    a = rgba[..., 3:] / 255.0
    h, w = a.shape[:2]
    backgrounds = {"noise": np.random.default_rng(0).integers(0, 256, (h, w, 3)),
                   "gradient": np.linspace(60, 250, w)[None, :, None] * np.ones((h, 1, 3))}
    for name, bg in backgrounds.items():
        Image.fromarray((rgba[..., :3] * a + bg * (1 - a)).astype(np.uint8)).save(tmp_path / f"{name}.jpg")

    case = fault("reconstruct", "an RGB photo whose background is noise (no plain background to matte)")
    out = tmp_path / "out" / "object.npy"
    out.parent.mkdir()
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, tmp_path / "noise.jpg", "--out", out)
    line = case.saw(err.splitlines()[-1])
    assert code == 0 and out.is_file() and "noise.jpg: no alpha channel; mask from the segmenter" in line
    case.kept("yes: the output is written")

    case = fault("reconstruct", "the same photo with the segmenter off (the border matting alone, API)")
    with pytest.raises(ImageError) as e:
        prepare_image(tmp_path / "noise.jpg", segmenter=None)
    line = case.saw(str(e.value))
    assert "noise.jpg: no object found against the background" in line
    assert "the border's colour varies by" in line and "% of the border is not" not in line  # the failing one
    case.kept("nothing written")

    case = fault("reconstruct", "an RGB image of one flat grey (no object at all)")
    Image.fromarray(np.full((120, 160, 3), 128, np.uint8)).save(tmp_path / "grey.jpg")
    out.unlink()
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, tmp_path / "grey.jpg", "--out", out)
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and "grey.jpg: no object found" in line and not out.exists()
    case.kept("nothing written")

    case = fault("reconstruct", "an RGB photo on a gradient background")
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, tmp_path / "gradient.jpg", "--out", out)
    assert code == 0 and out.is_file() and np.load(out).shape == (32, 32, 32)
    assert "gradient.jpg: no alpha channel; mask " in case.saw(err.splitlines()[-1])  # segmented or estimated
    case.kept("yes: the output is written")


def test_a_checkpoint_named_by_its_weights_file(ckpt, views, tmp_path, capsys, fault):
    from volt3d.cli import main

    case = fault("reconstruct", "`--checkpoint DIR/model.safetensors` (the weights file of a checkpoint "
                                "directory)")
    out = tmp_path / "object.npy"
    capsys.readouterr()
    code = main(["reconstruct", "--checkpoint", str(ckpt / "model.safetensors"), *map(str, views), "--out",
                 str(out)])
    printed = capsys.readouterr().out.strip()
    assert code == 0 and out.is_file() and printed.startswith(f"wrote {out} from 3 view(s)"), printed
    case.saw(f"accepted (its directory is read): {printed}")
    case.kept("yes: the output is written")

    case = fault("reconstruct", "`--checkpoint DIR/model.safetensors` whose meta.json is missing")
    bare = Path(shutil.copytree(ckpt, tmp_path / "bare"))
    (bare / "meta.json").unlink()
    code, err = cli(capsys, "reconstruct", "--checkpoint", bare / "model.safetensors", *views, "--out", out)
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and "its meta file is missing: expected meta.json beside it" in line, line
    case.kept("nothing written")

    case = fault("reconstruct", "`--checkpoint` that is an image file")
    image = Path(shutil.copy(views[0], tmp_path / "view.png"))
    code, err = cli(capsys, "reconstruct", "--checkpoint", image, *views, "--out", tmp_path / "o.glb")
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and f"no checkpoint at {image}: is a .png file, not a checkpoint" in line
    case.kept("nothing written")

    case = fault("reconstruct", "`--checkpoint` that is a directory holding no checkpoint")
    (tmp_path / "empty").mkdir()
    code, err = cli(capsys, "reconstruct", "--checkpoint", tmp_path / "empty", *views, "--out",
                    tmp_path / "o.glb")
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and "the directory holds neither model.safetensors + meta.json nor checkpoints/best" \
        in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bare", "empty", "object.npy", "view.png"]
    case.kept("nothing written")


def test_a_given_mask_replaces_alpha_with_a_note(ckpt, views, tmp_path, capsys, fault):
    from volt3d.cli.inference import RECONSTRUCT_HELP

    case = fault("reconstruct", "`--mask` for an RGBA image (a given mask wins over its alpha)")
    image, mask = Path(shutil.copy(views[0], tmp_path / "view.png")), tmp_path / "mask.png"
    Image.open(image).getchannel("A").save(mask)
    out = tmp_path / "object.npy"
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, image, "--mask", mask, "--out", out)
    note = [line for line in err.splitlines() if "alpha" in line]
    assert code == 0 and out.is_file() and len(note) == 1, err
    assert f"{image}: has an alpha channel; the given mask {mask} replaces it" in case.saw(note[0])
    order = "its --mask if one is given, which replaces the image's alpha channel"
    assert order in " ".join(RECONSTRUCT_HELP.split())
    case.kept("yes: the output is written; --help and docs/cli.md give that order (mask, alpha, estimate)")


def test_a_huge_image_is_one_clean_line_and_the_limit_can_be_raised(ckpt, views, tmp_path, capsys,
                                                                     monkeypatch, fault):
    import warnings

    case = fault("reconstruct", "a 12000 × 12000 PNG (over PIL's own decompression-bomb warning limit)")
    big = _png_header_only(tmp_path / "big.png", 12_000)
    out = tmp_path / "out" / "object.npy"
    out.parent.mkdir()
    with warnings.catch_warnings():
        warnings.simplefilter("always")  # a PIL warning would be shown, as a log line of main
        code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, big, "--out", out)
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and len(err.splitlines()) == 1 and "DecompressionBomb" not in err, err
    assert "big.png: 12000×12000 = 144 MP, the limit is 50 MP" in line and "--max-pixels" in line
    case.kept("nothing written")

    case = fault("reconstruct", "`--max-pixels 200000000` for that PNG (the limit raised: it is decoded)")
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, big, "--out", out, "--max-pixels", "2e8")
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and "big.png: broken or truncated image data" in line and "DecompressionBomb" not in err
    case.kept("nothing written")

    case = fault("reconstruct", "`VOLT3D_MAX_PIXELS=10000` for a 137 × 137 render")
    monkeypatch.setenv("VOLT3D_MAX_PIXELS", "10000")
    view = Path(shutil.copy(views[0], tmp_path / "view.png"))
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, view, "--out", out)
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and "137×137 = 0.0188 MP, the limit is 0.01 MP" in line
    code, err = cli(capsys, "reconstruct", "--checkpoint", ckpt, view, "--out", out, "--max-pixels", 20000)
    assert code == 0 and out.is_file(), err  # the flag wins over the variable
    case.kept("nothing written; with --max-pixels 20000 (the flag wins) the output is written")


def test_save_views_never_replaces_an_input_and_asks_before_replacing_saved_ones(ckpt, views, tmp_path,
                                                                                capsys, fault):
    folder = tmp_path / "in"
    folder.mkdir()
    inputs = [folder / "photo.png", folder / "00_photo.png"]  # view 0 of photo.png is saved as 00_photo.png
    for src, dst in zip(views, inputs, strict=False):
        shutil.copy(src, dst)
    before = {p: p.read_bytes() for p in inputs}
    out = tmp_path / "object.npy"

    case = fault("reconstruct", "`--save-views` into the inputs' folder, where a framed view's name "
                                "(00_photo.png) is an input's")
    args = ("reconstruct", "--checkpoint", ckpt, *inputs, "--out", out, "--save-views")
    code, err = cli(capsys, *args, folder)
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and "would replace the input" in line and "00_photo.png" in line
    assert {p: p.read_bytes() for p in inputs} == before and not out.exists()
    case.kept("yes: every input byte for byte; nothing written")

    case = fault("reconstruct", "`--save-views DIR` again, where an earlier run saved its views")
    saved = tmp_path / "saved"
    assert cli(capsys, "reconstruct", "--checkpoint", ckpt, inputs[0], "--out", out, "--save-views",
               saved)[0] == 0
    first = (saved / "00_photo.png").read_bytes()
    out.unlink()
    code, err = cli(capsys, *args, saved)
    line = case.saw(one_error_line(err, "reconstruct"))
    assert code == 1 and "are there already (00_photo.png)" in line and "--overwrite" in line
    assert (saved / "00_photo.png").read_bytes() == first and not out.exists()
    case.kept("yes: the saved views as they were; nothing written")

    code, _ = cli(capsys, *args, saved, "--overwrite")
    assert code == 0 and out.is_file() and sorted(p.name for p in saved.iterdir()) == ["00_photo.png",
                                                                                        "01_00_photo.png"]
