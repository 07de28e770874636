"""The domain-gap report: each statistic on arrays with a known answer, the comparison, the command."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from PIL import Image

from volt3d.cli import main
from volt3d.data.gap import (
    STATS,
    compare,
    image_stats,
    list_objects,
    markdown_table,
    silhouette_stats,
    voxel_stats,
)


def _blank(v: int = 1) -> np.ndarray:
    return np.zeros((v, 137, 137, 4), dtype=np.uint8)


def test_image_stats_flat_rectangle_with_soft_edge():
    views = _blank()
    views[0, 50:70, 40:70, :3] = 100  # 20 x 30 opaque grey
    views[0, 50:70, 40:70, 3] = 255
    views[0, 49, 40:70, 3] = 128  # one antialiased row above it
    views[0, 49, 40:70, :3] = 100
    s = {k: float(v[0]) for k, v in image_stats(views).items()}
    assert s["side_px"] == 30
    assert s["coverage"] == pytest.approx(630 / 137**2)
    assert s["grey_mean"] == pytest.approx(100) and s["grey_std"] == pytest.approx(0, abs=1e-9)
    assert s["colour_fraction"] == 0
    assert s["partial_alpha"] == pytest.approx(30 / 630)
    # the step to the transparent (black) background is silhouette, not texture
    assert s["texture"] == pytest.approx(0, abs=1e-9)


def test_image_stats_ramp_colour_and_spread():
    views = _blank()
    x = np.arange(40)
    views[0, 20:60, 30:70, 0] = 50 + 3 * x  # red ramp: grey = 0.299 * 3 per px
    views[0, 20:60, 30:70, 1:3] = 50
    views[0, 20:60, 30:70, 3] = 255
    s = {k: float(v[0]) for k, v in image_stats(views).items()}
    assert s["texture"] == pytest.approx(0.299 * 3)
    assert s["colour_fraction"] == pytest.approx(np.mean(3 * x > 20))
    assert s["grey_std"] == pytest.approx(np.std(0.299 * (50 + 3 * x)), rel=1e-6)

    two = _blank()
    two[0, :, :68, :3], two[0, :, 68:, :3] = 40, 200  # two greys side by side
    two[0, ..., 3] = 255
    g = np.r_[np.full(68, 40.0), np.full(69, 200.0)]
    s = image_stats(two)
    assert s["grey_mean"][0] == pytest.approx(g.mean()) and s["grey_std"][0] == pytest.approx(g.std())
    assert s["coverage"][0] == 1 and s["side_px"][0] == 137


def test_image_stats_views_independent_and_empty_view():
    views = _blank(3)
    views[0, ..., :3], views[0, ..., 3] = 90, 255  # fully opaque view beside an empty one
    views[2, 10:20, 10:50, :3], views[2, 10:20, 10:50, 3] = (200, 20, 20), 255
    s = image_stats(views)
    for k, v in s.items():
        alone = image_stats(views[2:3])[k][0]
        assert v[2] == pytest.approx(alone, nan_ok=True), k
    assert s["texture"][0] == pytest.approx(0) and s["coverage"][1] == 0
    assert math.isnan(s["grey_mean"][1]) and math.isnan(s["side_px"][1])
    assert s["colour_fraction"][2] == 1 and s["side_px"][2] == 40
    with pytest.raises(ValueError, match="RGBA"):
        image_stats(views[..., :3])


def test_silhouette_stats():
    yy, xx = np.mgrid[:137, :137]
    disc = (yy - 68) ** 2 + (xx - 68) ** 2 <= 40**2
    s = silhouette_stats(disc)
    assert 1.0 < s["compactness"] < 1.15 and s["solidity"] > 0.97
    u = np.zeros((137, 137), dtype=bool)
    u[30:60, 30:60] = True
    u[30:50, 40:50] = False  # a notch 20 deep and 10 wide: area 700 of a 900 hull
    s = silhouette_stats(u)
    assert s["solidity"] == pytest.approx(700 / 900, abs=0.01)
    bar = np.zeros((137, 137), dtype=bool)
    bar[60:63, 10:130] = True
    assert silhouette_stats(bar)["compactness"] == pytest.approx(246**2 / (4 * math.pi * 360), rel=0.05)
    assert all(math.isnan(v) for v in silhouette_stats(np.zeros((8, 8))).values())


def test_voxel_stats():
    occ = np.zeros((32, 32, 32), dtype=bool)
    occ[5:15, 3:23, 10:14] = True  # 10 x 20 x 4 block
    s = voxel_stats(occ)
    assert s["occupancy"] == pytest.approx(800 / 32**3)
    assert (s["extent_x"], s["extent_y"], s["extent_z"]) == pytest.approx((10 / 32, 20 / 32, 4 / 32))
    assert s["thin_fraction"] == pytest.approx(1 - (8 * 18 * 2) / 800)
    plate = np.zeros((32, 32, 32), dtype=bool)
    plate[2:30, 16, 2:30] = True
    assert voxel_stats(plate)["thin_fraction"] == 1
    assert math.isnan(voxel_stats(np.zeros((32, 32, 32), dtype=bool))["occupancy"])


def _record(tax: str, name: str, model: str, grey: float) -> dict:
    return {"taxonomy_id": tax, "taxonomy_name": name, "model_id": model, **dict.fromkeys(STATS, 1.0),
            "grey_mean": grey}


def test_compare_flags_large_and_uncovered():
    real = [_record("a", "chair", "r1", 100.0), _record("b", "lamp", "r2", 200.0)]
    proc = [_record("a", "chair", "p1", 140.0), _record("a", "chair", "p2", 160.0),
            _record("b", "lamp", "p3", 190.0), _record("b", "lamp", "p4", 210.0),
            _record("c", "car", "p5", 0.0)]
    rows = {(r["taxonomy_name"], r["stat"]): r for r in compare(real, proc)}
    assert {n for n, _ in rows} == {"chair", "lamp"}, "only categories present in both"
    chair, lamp = rows[("chair", "grey_mean")], rows[("lamp", "grey_mean")]
    assert chair["difference"] == 50 and chair["real_range"] == 100 and chair["relative"] == 0.5
    assert chair["large"] and chair["uncovered"]
    assert lamp["difference"] == 0 and not lamp["large"] and not lamp["uncovered"]
    assert not rows[("chair", "coverage")]["large"], "no real range, no large difference"
    table = markdown_table(list(rows.values()))
    assert "| grey mean (opaque) | 100 → 150 (**+50**) † | 200 → 200 (+0.000) |" in table
    cells = {line.replace("\\|", "").count("|") for line in table.splitlines()}
    assert cells == {4}, "every row has 3 cells: a | in a label must be escaped"


@pytest.fixture
def two_chairs(sample_root, tmp_path):
    """The sample plus a second chair and an incomplete one (no binvox)."""
    root = tmp_path / "root"
    shutil.copytree(sample_root, root)
    for p in root.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)
    for sub in ("ShapeNetRendering", "ShapeNetVox32"):
        shutil.copytree(root / sub / "03001627" / "sample-chair", root / sub / "03001627" / "a-chair")
    chairs = root / "ShapeNetRendering" / "03001627"
    shutil.copytree(chairs / "sample-chair", chairs / "0-part")
    return root


def test_list_objects_limits_and_skips_incomplete(two_chairs):
    everything = list_objects(two_chairs)
    assert [o[2] for o in everything] == ["sample-bench", "a-chair", "sample-chair"]
    assert [o[1] for o in everything] == ["bench", "chair", "chair"]
    first = list_objects(two_chairs, per_category=1, categories=["chair"])
    assert first == [("03001627", "chair", "a-chair")]


def test_cli_on_the_real_sample(sample_root, tmp_path, capsys):
    out = tmp_path / "gap"
    assert main(["data", "gap", "--real", str(sample_root), "--procedural", str(sample_root),
                 "--out", str(out)]) == 0
    assert "gap.json" in capsys.readouterr().out
    report = json.loads((out / "gap.json").read_text())
    bench = next(o for o in report["real"]["objects"] if o["taxonomy_name"] == "bench")
    alpha = np.stack([np.asarray(Image.open(p))[..., 3] for p in sorted(
        (sample_root / "ShapeNetRendering/02828884/sample-bench/rendering").glob("*.png"))])
    assert bench["coverage"] == pytest.approx((alpha > 0).mean())
    assert bench["partial_alpha"] == pytest.approx(
        np.mean(((alpha > 0) & (alpha < 255)).sum((1, 2)) / (alpha > 0).sum((1, 2))))
    assert all(isinstance(bench[k], float) for k in STATS)
    rows = report["procedural"][0]["comparison"]
    assert len(rows) == 2 * len(STATS)
    assert all(r["difference"] == 0 and not r["large"] and not r["uncovered"] for r in rows)
    assert "| statistic | bench | chair |" in (out / "gap.md").read_text()
    with Image.open(out / "gap.png") as im:
        assert im.width > 1000 and im.height > 200
