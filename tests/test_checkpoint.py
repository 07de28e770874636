"""Checkpoints: safetensors + JSON round trip, atomic writes, no unpickling of untrusted data."""

from __future__ import annotations

import json
import os
import pickle
import random

import numpy as np
import pytest
import torch

from volt3d import checkpoint as ck
from volt3d import fileio
from volt3d.models import create_model

TINY = {"input_size": 32, "small_channels": [8, 16], "d": 32, "heads": 2, "d_ff": 64, "enc_layers": 1,
        "dec_layers": 1}


@pytest.fixture
def model():
    torch.manual_seed(0)
    return create_model("evolt", "small", **TINY)


def test_round_trip_rebuilds_the_model(model, tmp_path):
    x = torch.randn(1, 3, 3, 32, 32)
    model.eval()
    meta = {"step": 7, "threshold": 0.4, "preprocess": {"input_size": 32}}
    path = ck.save_checkpoint(tmp_path / "ckpt", model, meta)
    assert sorted(p.name for p in path.iterdir()) == ["checksums.sha256", "meta.json", "model.safetensors"]
    loaded, meta = ck.load_model(path)
    assert meta["model"] == {"name": "evolt", "preset": "small", "overrides": TINY}
    assert meta["step"] == 7 and meta["threshold"] == 0.4 and meta["input_size"] == 32
    assert meta["format"] == ck.FORMAT and "volt3d_version" in meta
    torch.testing.assert_close(loaded(x), model(x), rtol=0, atol=0)
    # A run directory resolves to its best checkpoint; a .safetensors file with a .json beside it too.
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    os.replace(path, tmp_path / "run" / "checkpoints" / "best")
    assert ck.load_model(tmp_path / "run")[1]["step"] == 7
    flat, best = tmp_path / "flat.safetensors", tmp_path / "run" / "checkpoints" / "best"
    flat.write_bytes((best / "model.safetensors").read_bytes())
    flat.with_suffix(".json").write_text((best / "meta.json").read_text())
    torch.testing.assert_close(ck.load_model(flat)[0](x), model(x), rtol=0, atol=0)


def test_training_state_restores_optimizer_and_rng(model, tmp_path):
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    model(torch.randn(2, 2, 3, 32, 32)).mean().backward()
    opt.step()
    torch.manual_seed(1), np.random.seed(2), random.seed(3)
    ck.save_checkpoint(tmp_path / "last", model, {}, optimizer=opt, train_state={"step": 1, "epoch": 0})
    expected = (torch.rand(3), np.random.rand(3), random.random())
    torch.manual_seed(9), np.random.seed(9), random.seed(9)
    fresh = create_model("evolt", "small", **TINY)
    opt2 = torch.optim.AdamW(fresh.parameters(), lr=5.0)
    loop = ck.load_training_state(tmp_path / "last", fresh, opt2)
    assert loop == {"step": 1, "epoch": 0}
    assert torch.equal(torch.rand(3), expected[0]) and np.array_equal(np.random.rand(3), expected[1])
    assert random.random() == expected[2]
    assert opt2.param_groups[0]["lr"] == 1e-3
    for p, q in zip(model.parameters(), fresh.parameters(), strict=True):
        assert torch.equal(p, q)
        assert torch.equal(opt.state[p]["exp_avg_sq"], opt2.state[q]["exp_avg_sq"])


def test_write_is_atomic(model, tmp_path, monkeypatch):
    path = ck.save_checkpoint(tmp_path / "last", model, {"step": 1})
    before = {p.name: p.read_bytes() for p in path.iterdir()}

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(fileio, "atomic_write_json", crash)  # dies after the weights, before the meta
    with torch.no_grad():
        next(model.parameters()).add_(1.0)
    with pytest.raises(OSError, match="disk full"):
        ck.save_checkpoint(tmp_path / "last", model, {"step": 2})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last"]  # no temporary left behind
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before  # the old checkpoint, intact
    monkeypatch.undo()
    ck.save_checkpoint(tmp_path / "last", model, {"step": 2})
    assert json.loads((path / "meta.json").read_text())["step"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last"]


class _Payload:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


def test_crafted_pickle_is_refused(model, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    legacy = tmp_path / "legacy.pth"
    legacy.write_bytes(pickle.dumps({"state_dict": _Payload()}, protocol=2))
    with pytest.raises(ValueError, match="weights_only"):
        ck.load_model(legacy)
    path = ck.save_checkpoint(tmp_path / "ckpt", model, {})
    # A pickle disguised as safetensors.
    (path / "model.safetensors").write_bytes(pickle.dumps(_Payload(), protocol=2))
    with pytest.raises(ValueError, match="model.safetensors is corrupt: its sha256"):
        ck.load_model(path)
    (path / "checksums.sha256").unlink()  # no checksum to catch it: the safetensors parser refuses it
    with pytest.raises(ValueError, match="not a readable safetensors file"):
        ck.load_model(path)
    assert not (tmp_path / "pwned").exists()
    # A plain tensor .pth with its meta inside loads through torch.load(weights_only=True).
    meta = ck.model_meta(model)
    torch.save({"state_dict": model.state_dict(), "meta": meta}, tmp_path / "ok.pth")
    assert ck.load_model(tmp_path / "ok.pth")[1]["model"]["name"] == "evolt"


def test_clear_errors(model, tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        ck.load_model(tmp_path / "missing")
    path = ck.save_checkpoint(tmp_path / "ckpt", model, {})
    meta = json.loads((path / "meta.json").read_text())
    (path / "meta.json").write_text(json.dumps({**meta, "model": {**meta["model"], "name": "nosuchmodel"}}))
    with pytest.raises(ValueError, match="nosuchmodel.*registered models"):
        ck.load_model(path)
    (path / "meta.json").write_text(json.dumps({**meta, "format_version": ck.FORMAT_VERSION + 1}))
    with pytest.raises(ValueError, match="reads 'volt3d-checkpoint' up to"):
        ck.load_model(path)
    wider = {**meta["model"], "overrides": {**TINY, "d": 64}}
    (path / "meta.json").write_text(json.dumps({**meta, "model": wider}))
    with pytest.raises(ValueError, match="does not fit model"):
        ck.load_model(path)
    with pytest.raises(FileNotFoundError, match="no training state"):
        ck.load_training_state(path, model)


def test_small_checkpoint_of_the_old_trunk_still_loads(tmp_path):
    """VolT/EVolT-small checkpoints from before the patchify stem record no trunk overrides; they load
    with the old trunk (LEGACY_SMALL_TRUNK) and say so in their meta."""
    torch.manual_seed(0)
    old = create_model("evolt", "small", d=32, heads=2, d_ff=64, **ck.LEGACY_SMALL_TRUNK).eval()
    path = ck.save_checkpoint(tmp_path / "old", old, {"threshold": 0.3})
    spec_file = path / "meta.json"
    meta = json.loads(spec_file.read_text())
    meta["model"]["overrides"] = {"d": 32, "heads": 2, "d_ff": 64}  # as the old code wrote it
    spec_file.write_text(json.dumps(meta))
    loaded, meta = ck.load_model(path)
    assert meta["model"]["overrides"] == {**ck.LEGACY_SMALL_TRUNK, "d": 32, "heads": 2, "d_ff": 64}
    x = torch.randn(1, 2, 3, 128, 128)
    torch.testing.assert_close(loaded(x), old(x), rtol=0, atol=0)
    other = create_model("volt", "small", d=32, heads=2, d_ff=64).eval()  # a different model: still refused
    path = ck.save_checkpoint(tmp_path / "other", other, {})
    meta = json.loads((path / "meta.json").read_text())
    meta["model"]["name"] = "evolt"
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not fit model"):
        ck.load_model(path)
