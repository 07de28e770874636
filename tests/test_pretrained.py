"""The shipped models (docs/pretrained.md; the default, docs/pretrained-vtt-r2n2-conv.md): they load by name
everywhere a checkpoint is taken, and reconstruct freshly generated objects of the large procedural set's
test split above a measured floor."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import volt3d
from volt3d import checkpoint, metrics
from volt3d.checkpoint import shipped_data
from volt3d.cli import main
from volt3d.data.binvox import read_binvox
from volt3d.data.procedural import generate as gen
from volt3d.data.procedural.shapes import FAMILIES

# The set whose split the model was trained on (its meta; docs/pretrained.md): objects, seed, generator.
LARGE_PER_CATEGORY, LARGE_SEED, GENERATOR = shipped_data("evolt-small")
PER_CATEGORY = 2  # test objects generated here, per category: 26 in all
# Mean IoU of these 26 objects (generator v2) measured when the weights were shipped (2026-12-16): 0.7690
# at 24 views, 0.6421 at 1 view (evolt-small-wise, the default of 2026-12-22: 0.7617 and 0.6314;
# vtt-r2n2-small, the default of 2026-12-25 morning: 0.7841 and 0.6435; vtt-r2n2-conv-small, the default
# of 2026-12-25 midday: 0.7843 and 0.6682; vtt-r2n2-conv-1v-small, the default since that afternoon: 0.7919
# and 0.6947); the floors leave a margin for other
# CPUs' bf16 rounding and Mesa versions.
# The category mean shape scores 0.40 on the v2 test objects (docs/pretrained.md).
IOU_FLOOR_24 = 0.70
IOU_FLOOR_1 = 0.58


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> list[tuple[str, Path, Path]]:
    """(taxonomy id, rendering dir, binvox) of PER_CATEGORY test-split objects per category, made now."""
    idx = {t: gen.split_indices(LARGE_PER_CATEGORY, LARGE_SEED, t, "test")[:PER_CATEGORY] for t in FAMILIES}
    out = gen.generate_objects(tmp_path_factory.mktemp("fresh"), idx, LARGE_SEED, GENERATOR)
    return [(e["taxonomy_id"], out / "ShapeNetRendering" / e["taxonomy_id"] / m / "rendering",
             out / "ShapeNetVox32" / e["taxonomy_id"] / m / "model.binvox")
            for e in json.loads((out / "ShapeNet.json").read_text()) for m in e["test"]]


def test_the_shipped_model_is_in_the_package():
    weights, meta = checkpoint.resolve("evolt-small")
    assert weights.parent == checkpoint.PRETRAINED_DIR and weights.stat().st_size <= 10 * 2**20
    m = json.loads(meta.read_text())
    assert m["model"]["name"] == "evolt" and m["model"]["preset"] == "small"
    assert m["threshold_source"] == "val" and m["pretrained"]["data"]["sha256"]


def test_a_local_path_of_that_name_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "evolt-small").mkdir()
    with pytest.raises(FileNotFoundError, match="no checkpoint at evolt-small"):
        checkpoint.resolve("evolt-small")


@pytest.mark.parametrize("name", ["evolt-small", volt3d.DEFAULT_MODEL])
def test_reconstructs_fresh_test_objects_above_the_floor(fresh, name):
    model = volt3d.load(name)
    ious = {1: [], 24: []}
    for _tax, views, vox in fresh:
        images = sorted(views.glob("*.png"))
        gt = read_binvox(vox).occupancy[None]
        for m in ious:
            grid = model.reconstruct(images[:m])
            ious[m].append(metrics.iou_batch(grid[None], gt, (model.threshold,))[0, 0])
    iou1, iou24 = float(np.mean(ious[1])), float(np.mean(ious[24]))
    print(
        f"shipped {name} on {len(fresh)} fresh test objects: IoU {iou24:.4f} at 24 views, "
        f"{iou1:.4f} at 1 view"
    )
    assert iou24 >= IOU_FLOOR_24 and iou1 >= IOU_FLOOR_1
    assert iou24 > iou1  # more views help


def test_commands_take_the_name_and_default_to_it(fresh, tmp_path, capsys):
    _tax, views, _vox = fresh[0]
    images = [str(p) for p in sorted(views.glob("*.png"))[:3]]
    assert main(["reconstruct", *images, "--out", str(tmp_path / "a.npy")]) == 0  # no --checkpoint
    default = volt3d.DEFAULT_MODEL
    assert main(["reconstruct", "--checkpoint", default, *images, "--out", str(tmp_path / "b.npy")]) == 0
    assert main(["reconstruct", "--checkpoint", "evolt-small", *images, "--out", str(tmp_path / "c.npy")]) \
        == 0
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy"))
    assert not np.array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "c.npy"))  # another model
    assert volt3d.load().meta["pretrained"]["name"] == default  # the API's default too


def test_the_default_is_a_shipped_view_token_transformer():
    """The default is VTT (docs/view-tokens.md) on 64² views, within the 10 MB a shipped model may take,
    and its card names where it started and the data it saw, both cameras."""
    assert volt3d.DEFAULT_MODEL in checkpoint.PRETRAINED
    weights, meta = checkpoint.resolve(volt3d.DEFAULT_MODEL)
    assert weights.stat().st_size <= 10 * 2**20
    m = json.loads(meta.read_text())
    assert m["model"]["name"] == "vtt" and m["input_size"] == 64 and m["threshold_source"] == "val"
    assert m["pretrained"]["data"]["cameras"] == ["r2n2", "photo"] and m["pretrained"]["started_from"]["name"]
    assert volt3d.load().model.__class__.__name__ != volt3d.load("evolt-small").model.__class__.__name__
    # the defaults before it stay loadable by name: vtt-r2n2-small (2026-12-25, morning), another model, and
    # vtt-r2n2-conv-small (that midday), the same network, which the default was trained on from
    before = volt3d.load("vtt-r2n2-small")
    assert before.meta["pretrained"]["name"] == "vtt-r2n2-small" != volt3d.DEFAULT_MODEL
    assert before.meta["pretrained"]["recipe"]["overrides"] != m["pretrained"]["recipe"]["overrides"]
    conv = volt3d.load("vtt-r2n2-conv-small")
    assert conv.meta["pretrained"]["name"] == "vtt-r2n2-conv-small" != volt3d.DEFAULT_MODEL
    assert conv.meta["pretrained"]["recipe"]["overrides"] == m["pretrained"]["recipe"]["overrides"]
    assert m["pretrained"]["started_from"]["name"] == "vtt-r2n2-conv-small"
    assert m["config"]["n_views_range"] == [1, 8] != conv.meta["config"]["n_views_range"]
    from safetensors.torch import load_file

    new, old = (load_file(checkpoint.resolve(n)[0]) for n in (volt3d.DEFAULT_MODEL, "vtt-r2n2-conv-small"))
    assert new.keys() == old.keys() and any(not torch.equal(new[k], old[k]) for k in new)


def test_evolt_small_wise_is_a_shipped_interpolation_of_two_shipped_models():
    """evolt-small-wise (the default until 2026-12-25) = (1 - a) evolt-small + a evolt-small-photo, tensor
    by tensor (docs/pretrained-wise.md)."""
    from safetensors.torch import load_file

    weights, meta = checkpoint.resolve("evolt-small-wise")
    assert weights.stat().st_size <= 10 * 2**20
    alpha = json.loads(meta.read_text())["pretrained"]["interpolation"]["alpha"]
    mix, a, b = (load_file(checkpoint.resolve(n)[0]) for n in ("evolt-small-wise", "evolt-small",
                                                                "evolt-small-photo"))
    key = next(k for k in mix if mix[k].is_floating_point() and mix[k].numel() > 100)
    expected = (1 - alpha) * a[key].double() + alpha * b[key].double()
    assert 0 < alpha < 1 and torch.allclose(mix[key].double(), expected, atol=1e-6)
    assert not torch.equal(a[key], b[key])


def test_the_default_does_not_depend_on_the_order_of_the_views(fresh):
    """No view code anywhere (the paper's encoder has no positional encoding): the same views in another
    order give the same grid, other views another."""
    model = volt3d.load()
    images = sorted(fresh[3][1].glob("*.png"))[:5]
    a = model.reconstruct(images)
    b = model.reconstruct([images[i] for i in (3, 0, 4, 2, 1)])
    c = model.reconstruct(images[:2])
    np.testing.assert_allclose(a, b, atol=1e-4)
    assert np.abs(a - c).max() > 1e-2  # other views, another grid: the check can fail


def test_evaluating_the_shipped_model_leaves_it_unchanged(fresh, tmp_path, monkeypatch):
    """evaluate picks a threshold on the given data's val split; the packaged meta is never rewritten."""
    from volt3d.evaluation import evaluate

    root = Path(fresh[0][1]).parents[3]
    tax = sorted({t for t, _, _ in fresh})
    split = [
        {
            "taxonomy_id": t,
            "taxonomy_name": FAMILIES[t][0],
            "train": [],
            "val": [p.parent.name for tt, p, _ in fresh if tt == t][:1],
            "test": [p.parent.name for tt, p, _ in fresh if tt == t][1:],
        }
        for t in tax[:3]
    ]
    (tmp_path / "split.json").write_text(json.dumps(split))
    _, meta = checkpoint.resolve("evolt-small")
    before = meta.read_bytes()
    monkeypatch.chdir(tmp_path)
    res = evaluate(
        "evolt-small",
        root,
        split_file=tmp_path / "split.json",
        views=(2,),
        num_workers=0,
        fscore_workers=1,
        progress=False,
    )
    assert (
        res["per_view"]["2"]["n"] == 3
        and (tmp_path / "runs/pretrained/evolt-small/eval/results.json").is_file()
    )
    assert meta.read_bytes() == before


def _fine_tune_v2():
    from scripts import experiment

    return experiment("fine_tune_v2")


def test_the_shipped_model_names_the_model_it_started_from_not_itself():
    """The v2 model was fine-tuned from the v1 model (30,000 steps on the v1 large set): its meta and card
    name that model's data and step, and shipping the same run again keeps them (it once named itself)."""
    pre = checkpoint.load_meta("evolt-small")["pretrained"]
    start = pre["started_from"]
    assert start["data"]["generator"] == {"shapes": "v1", "materials": "v1"}
    assert start["data"]["sha256"] != pre["data"]["sha256"]
    card = (Path(__file__).resolve().parents[1] / "docs" / "pretrained.md").read_text()
    assert f"{start['step']:,} steps on the large procedural set of generator v1" in card
    assert start["data"]["sha256"] in card

    started_from = _fine_tune_v2().started_from
    assert started_from(pre, pre["data"]["sha256"], pre["step"]) == start  # shipped again: kept
    v1 = {**start, "test": {}, "card": "docs/pretrained.md"}
    assert started_from(v1, pre["data"]["sha256"], pre["step"]) == start  # the first ship: v1's fields
