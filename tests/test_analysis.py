"""volt3d analyze on tiny untrained VolT/EVolT and the real two-object sample (plumbing only)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import torch.nn as nn

from volt3d import analysis, metrics, plots
from volt3d.models import create_model

TINY = dict(d=32, heads=2, d_ff=64, small_channels=(8, 16, 32, 64), dec_layers=1)


@pytest.fixture(scope="module")
def tiny_models():
    torch.manual_seed(0)
    return [(lab, create_model(name, "small", **TINY).eval(), {"threshold": 0.3})
            for lab, name in (("VolT", "volt"), ("EVolT", "evolt"))]


def evaluation(scale: float) -> dict:
    per_view = {str(v): {"n": 2, "iou": scale * v / 24, "fscore": scale * v / 48, "per_category": {}}
                for v in (1, 4, 12, 24)}
    return {"model": {"name": "evolt", "preset": "small"}, "per_view": per_view}


class NoAttention(nn.Module):
    """A model without attention (like the CNN baselines): predicts a fixed box."""

    input_size = 64

    def forward(self, images):
        logits = torch.full((images.shape[0], 32, 32, 32), -5.0)
        logits[:, 8:24, 8:24, 8:24] = 5.0
        return logits


def test_analyze_writes_figures_and_json(tmp_path, sample_root, tiny_models):
    models = [*tiny_models, ("Box", NoAttention(), {"threshold": 0.5})]
    evals = {"VolT": evaluation(0.6), "EVolT": evaluation(0.7)}
    res = analysis.analyze(models, sample_root, tmp_path, n_objects=100, n_views=24, evaluations=evals,
                           qualitative_objects=2, batch_size=2)
    for name in ("divergence", "divergence_kde", "attention", "views", "qualitative"):
        assert (tmp_path / f"{name}.png").stat().st_size > 5000, name
    saved = json.loads((tmp_path / "analysis.json").read_text())
    assert saved["n_objects"] == 2 and len(saved["objects"]) == 2  # the sample has 2 test objects
    assert saved["models"]["Box"]["divergence"] is None
    assert saved["models"]["Box"]["iou_mean"] > 0  # the fixed box overlaps both objects
    assert saved["models"]["EVolT"]["per_view"]["views"] == [1, 4, 12, 24]
    dv = saved["models"]["VolT"]["divergence"]
    assert len(dv["mean"]) == 4 and np.array(dv["per_object"]).shape == (2, 4)  # small preset: L = 4
    assert res["figures"] == saved["figures"]

    # D of the JSON equals D recomputed by hand from the model's own attention of object 0
    from volt3d.data.r2n2 import ShapeNetR2N2
    from volt3d.data.transforms import Preprocess, PreprocessConfig

    ds = ShapeNetR2N2(sample_root, split_file=sample_root / "ShapeNet.json", n_views=24,
                      preprocess=Preprocess(PreprocessConfig(input_size=128)))
    obj = saved["objects"][0]
    i = ds.items.index((obj["taxonomy_id"], obj["model_id"]))
    with torch.no_grad():
        _, attn = tiny_models[0][1](ds[i]["images"][None], return_attention=True)
    by_hand = [metrics.view_divergence(a[0].mean(0)) for a in attn["encoder"]]
    assert np.allclose(dv["per_object"][0], by_hand, rtol=1e-4, atol=1e-9)


def test_analyze_checkpoints_finds_evaluation(tmp_path, sample_root, tiny_models):
    from volt3d.checkpoint import save_checkpoint

    run = tmp_path / "run"
    save_checkpoint(run / "checkpoints" / "best", tiny_models[1][1], {"threshold": 0.4})
    (run / "config.json").write_text("{}")
    (run / "eval.json").write_text(json.dumps(evaluation(0.5)))
    res = analysis.analyze_checkpoints([run], sample_root, tmp_path / "out", n_objects=1,
                                       qualitative_objects=1, qualitative_views=(2, 3))
    (lab,) = res["models"]
    assert lab == "EVolT (small)" and res["models"][lab]["threshold"] == 0.4
    assert res["models"][lab]["per_view"]["iou"][-1] == pytest.approx(0.5)
    assert (tmp_path / "out" / "qualitative.png").is_file() and (tmp_path / "out" / "views.png").is_file()


def test_analyze_says_when_a_model_has_no_view_attention(tmp_path, sample_root, capsys):
    """VTT with pooled mixing (the shipped default's) fuses views without attention: the command says so
    rather than leaving the divergence figures out silently; an EVolT beside it still gets them."""
    from volt3d.checkpoint import save_checkpoint
    from volt3d.cli import main

    torch.manual_seed(0)
    pooled = create_model("vtt", "small", mixing="pooled", readout="pooled", d=32, heads=2, d_ff=64)
    runs = {"pooled": pooled, "evolt": create_model("evolt", "small", **TINY)}
    for name, model in runs.items():
        save_checkpoint(tmp_path / name, model.eval(), {"threshold": 0.3})
    assert main(["analyze", "--checkpoint", str(tmp_path / "pooled"), str(tmp_path / "evolt"), "--data",
                 str(sample_root), "--objects", "1", "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    saved = json.loads((tmp_path / "out" / "analysis.json").read_text())
    (no_attention,) = [lab for lab, m in saved["models"].items() if m["divergence"] is None]
    assert no_attention.startswith("VTT") and f"{no_attention}: no view-to-view attention" in out
    assert "EVolT" not in out.split("wrote")[0]
    assert (tmp_path / "out" / "divergence.png").is_file()


def test_render_voxels():
    empty = plots.render_voxels(np.zeros((32, 32, 32)), size=96)
    assert empty.shape == (96, 96, 3) and np.all(empty == 1)
    small, big = np.zeros((32, 32, 32)), np.zeros((32, 32, 32))
    small[12:20, 12:20, 12:20] = 1
    big[4:28, 4:28, 4:28] = 1
    a, b = plots.render_voxels(small, size=96), plots.render_voxels(big, size=96)
    cover = [(im < 1).any(-1).mean() for im in (a, b)]
    assert 0 < cover[0] < cover[1] < 1
    # three visible faces, three shades (plus the darker face borders)
    shades = np.unique(np.round(b[(b < 1).any(-1)][:, 2], 4))
    assert 3 <= len(shades) <= 6
