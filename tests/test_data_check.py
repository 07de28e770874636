"""Bad input: every broken file is reported at once by check_dataset and raised clearly by the loaders."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from volt3d.cli import main
from volt3d.data.binvox import read_binvox, write_binvox
from volt3d.data.camera import read_metadata
from volt3d.data.check import check_dataset
from volt3d.data.r2n2 import ShapeNetR2N2, read_png_rgba
from volt3d.data.show import contact_sheet

BENCH, CHAIR = ("02828884", "sample-bench"), ("03001627", "sample-chair")


@pytest.fixture
def root(sample_root, tmp_path):
    """A writable copy of the real sample."""
    dst = tmp_path / "root"
    shutil.copytree(sample_root, dst)
    for p in dst.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)
    return dst


def _render(root, obj):
    return root / "ShapeNetRendering" / obj[0] / obj[1] / "rendering"


def _vox(root, obj):
    return root / "ShapeNetVox32" / obj[0] / obj[1] / "model.binvox"


def test_clean_sample_has_no_problems(sample_root):
    assert check_dataset(sample_root) == []


def test_every_problem_listed_at_once(root):
    bench, chair = _render(root, BENCH), _render(root, CHAIR)
    raw = (bench / "00.png").read_bytes()
    (bench / "00.png").write_bytes(raw[: len(raw) // 2])  # truncated
    (bench / "01.png").write_bytes(b"not a png at all")  # corrupt
    Image.open(bench / "02.png").convert("RGB").save(bench / "02.png")  # RGB where RGBA expected
    Image.open(bench / "03.png").resize((64, 64)).save(bench / "03.png")  # wrong size
    (bench / "04.png").unlink()  # missing
    lines = (chair / "rendering_metadata.txt").read_text().splitlines()
    lines[3] = "10 120 0 0.8 25"  # elevation out of range
    lines[5] = "10 25 0"  # malformed
    (chair / "rendering_metadata.txt").write_text("\n".join(lines[:20]) + "\n")  # short
    vox = read_binvox(_vox(root, BENCH))
    write_binvox(_vox(root, BENCH), np.zeros((64, 64, 64), bool), vox.scale, vox.translate)  # wrong dims
    _vox(root, CHAIR).write_bytes(b"#binvox 1\ndim 32 32\ndata\n")  # broken header
    split = json.loads((root / "ShapeNet.json").read_text())
    split[1]["val"] = ["ghost"]
    (root / "ShapeNet.json").write_text(json.dumps(split))

    problems = check_dataset(root)
    expected = [
        (bench / "00.png", "corrupt or truncated"),
        (bench / "01.png", "corrupt or truncated"),
        (bench / "02.png", "expected an RGBA image, found mode RGB"),
        (bench / "03.png", "expected 137x137 px, found 64x64"),
        (bench / "04.png", "missing PNG"),
        (chair / "rendering_metadata.txt", "20 metadata lines for 24 renderings"),
        (chair / "rendering_metadata.txt", ":4: elevation 120.0 outside [-90, 90]"),
        (chair / "rendering_metadata.txt", ":6: expected 5 numbers, found 3"),
        (_vox(root, BENCH), "wrong binvox dims: expected (32, 32, 32), found (64, 64, 64)"),
        (_vox(root, CHAIR), "broken binvox header"),
        (root / "ShapeNetRendering" / "03001627" / "ghost", "missing rendering directory"),
        (root / "ShapeNetVox32" / "03001627" / "ghost", "missing binvox"),
    ]
    for path, words in expected:
        assert any(p.startswith(str(path)) and words in p for p in problems), (path, words, problems)
    assert len(problems) == len(expected), problems


def test_loaders_raise_clear_errors(root):
    bench = _render(root, BENCH)
    raw = (bench / "00.png").read_bytes()
    (bench / "00.png").write_bytes(raw[:300])
    with pytest.raises(ValueError, match=r"00\.png: corrupt or truncated"):
        read_png_rgba(bench / "00.png")
    Image.open(bench / "01.png").convert("RGB").save(bench / "01.png")
    with pytest.raises(ValueError, match=r"01\.png: expected an RGBA image, found mode RGB"):
        read_png_rgba(bench / "01.png")
    ds = ShapeNetR2N2(root, root / "ShapeNet.json", n_views=2)
    with pytest.raises(ValueError, match=r"sample-bench/rendering/00\.png: corrupt"):
        ds[0]
    (_render(root, CHAIR) / "rendering_metadata.txt").write_text("10 25 0 0.8 25\n20 26 0\n")
    with pytest.raises(
        ValueError, match=r"sample-chair/rendering/rendering_metadata.txt:2: expected 5 numbers"
    ):
        read_metadata(_render(root, CHAIR) / "rendering_metadata.txt")
    split = json.loads((root / "ShapeNet.json").read_text())
    for e in split:
        e["test"] = []
    (root / "empty.json").write_text(json.dumps(split))
    with pytest.raises(ValueError, match=r"split 'test' of .*empty.json is empty"):
        ShapeNetR2N2(root, root / "empty.json")
    assert check_dataset(root, root / "empty.json") == [f"{root / 'empty.json'}: the split lists no objects"]


def test_cli_check_exit_status_and_show(root, capsys, tmp_path):
    assert main(["data", "check", str(root), "--quiet"]) == 0
    (_render(root, BENCH) / "05.png").write_bytes(b"junk")
    assert main(["data", "check", str(root), "--quiet", "--split-file", str(root / "ShapeNet.json")]) == 1
    assert "05.png: corrupt or truncated" in capsys.readouterr().out
    out = contact_sheet(root, "sample-chair", tmp_path / "sheet.png")
    with Image.open(out) as im:
        assert im.size[0] > 800 and im.size[1] > 300
    assert main(["data", "show", str(root), "no-such-id", "--out", str(tmp_path / "x.png")]) == 1
