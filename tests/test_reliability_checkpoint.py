"""Reliability of checkpoints through the Python API (docs/reliability.md): a changed byte is caught by the
checksums and named, malformed metas name the key, a full disk keeps the old checkpoint, the shipped model
and checkpoints from before checksums still load."""

from __future__ import annotations

import json
import os
import shutil

import pytest
import torch
from reliability import TINY_MODEL as TINY
from reliability import flip_bit, full_disk_for

import volt3d
from volt3d import checkpoint as ck
from volt3d.models import create_model


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return create_model("evolt", "small", **TINY).eval()


@pytest.fixture
def saved(model, tmp_path):
    """A resumable checkpoint (weights, optimiser and loop state) of the tiny EVolT."""
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    return ck.save_checkpoint(tmp_path / "last", model, {"step": 5, "threshold": 0.4}, optimizer=opt,
                              train_state={"step": 5, "epoch": 1})


def _flip(path, at=None):
    flip_bit(path, 0x10, at)


def test_a_flipped_bit_in_the_weights_is_named(saved, model, fault):
    case = fault("API", "one bit flipped in model.safetensors, then `volt3d.load`")
    _flip(saved / "model.safetensors")
    with pytest.raises(ck.CorruptCheckpointError) as e:
        volt3d.load(saved, device="cpu")
    assert f"{saved / 'model.safetensors'} is corrupt: its sha256" in case.saw(str(e.value))
    case.kept("yes: nothing is loaded from the damaged file; the message points to best/last")

    case = fault("API", "one bit flipped in training_state.safetensors, then `load_training_state`")
    shutil.rmtree(saved)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    ck.save_checkpoint(saved, model, {"step": 5}, optimizer=opt, train_state={"step": 5})
    _flip(saved / "training_state.safetensors")
    fresh = create_model("evolt", "small", **TINY)
    before = {k: v.clone() for k, v in fresh.state_dict().items()}
    with pytest.raises(ck.CorruptCheckpointError) as e:
        ck.load_training_state(saved, fresh, torch.optim.AdamW(fresh.parameters()))
    assert "training_state.safetensors is corrupt" in case.saw(str(e.value))
    assert all(torch.equal(before[k], v) for k, v in fresh.state_dict().items())
    case.kept("yes: the model given is left untouched (checked before anything is loaded)")


def test_a_truncated_file_without_checksums_is_named(saved, fault):
    case = fault("API", "a truncated model.safetensors in a checkpoint from before checksums")
    (saved / ck.CHECKSUMS).unlink()
    (saved / "model.safetensors").write_bytes((saved / "model.safetensors").read_bytes()[:64])
    with pytest.raises(ck.CorruptCheckpointError) as e:
        ck.load_model(saved)
    assert "is not a readable safetensors file (truncated or corrupt)" in case.saw(str(e.value))
    case.kept("n/a: the file was already damaged; the error names it")


def test_a_checkpoint_from_before_checksums_loads_as_it_did(saved, model, fault):
    case = fault("API", "a checkpoint written before checksums existed (no checksums.sha256)")
    (saved / ck.CHECKSUMS).unlink()
    loaded, meta = ck.load_model(saved)
    x = torch.randn(1, 2, 3, 32, 32)
    torch.testing.assert_close(loaded(x), model(x), rtol=0, atol=0)
    case.saw(f"loads (step {meta['step']}), the same outputs as the model saved")
    case.kept("yes: weights and outputs identical")


def test_the_shipped_model_has_no_checksum_file_and_loads(fault):
    case = fault("API", "the shipped `evolt-small` (a NAME.safetensors + NAME.json pair, no NAME.sha256)")
    weights, meta = ck.resolve("evolt-small")
    assert not weights.with_suffix(".sha256").exists()
    model, meta = ck.load_model("evolt-small")
    case.saw(f"loads by name: {meta['model']['name']} preset {meta['model']['preset']}, threshold "
             f"{meta['threshold']} (the rule: a pair is checked only where a NAME.sha256 lies beside it)")
    case.kept("yes: loaded unchanged")


def test_a_checksum_file_that_is_not_one_is_named(saved, fault):
    case = fault("API", "checksums.sha256 that is not in sha256sum format")
    (saved / ck.CHECKSUMS).write_text("not a checksum\n")
    with pytest.raises(ck.CorruptCheckpointError) as e:
        ck.load_model(saved)
    assert f"{saved / ck.CHECKSUMS}, line 1: expected 'SHA256  FILE'" in case.saw(str(e.value))
    case.kept("yes: the checkpoint's own files are untouched")


META_DAMAGE = {
    "meta.json is not JSON": ("{'model': }", "is not valid JSON"),
    "meta.json `model` is text": ({"model": "evolt"}, "key 'model': expected an object {name, preset"),
    "meta.json `threshold` is 7": ({"threshold": 7}, "key 'threshold': expected a number in (0, 1), found 7"),
    "meta.json `input_size` is text": ({"input_size": "big"}, "key 'input_size': expected a positive int"),
    "meta.json `preprocess` is a list": ({"preprocess": [1]}, "key 'preprocess': expected an object"),
    "meta.json `model.overrides` is a list": ({"model": {"name": "evolt", "overrides": [1]}},
                                              "key 'model.overrides': expected an object"),
}


@pytest.mark.parametrize("damage", list(META_DAMAGE))
def test_a_malformed_meta_names_its_key(damage, saved, fault):
    case = fault("API", f"`volt3d.load` of a checkpoint whose {damage}")
    change, expected = META_DAMAGE[damage]
    meta = json.loads((saved / "meta.json").read_text())
    (saved / "meta.json").write_text(change if isinstance(change, str) else json.dumps({**meta, **change}))
    with pytest.raises(ValueError) as e:
        volt3d.load(saved, device="cpu")
    message = case.saw(str(e.value))
    assert str(saved / "meta.json") in message and expected in message
    case.kept("n/a: the file is reported as it is")


def test_non_finite_weights_are_refused(model, tmp_path, fault):
    case = fault("API", "`volt3d.load` of a checkpoint holding NaN weights (written by an older volt3d)")
    nan = create_model("evolt", "small", **TINY)
    with torch.no_grad():
        next(nan.parameters()).fill_(float("nan"))
    path = ck.save_checkpoint(tmp_path / "nan", nan, {})
    with pytest.raises(ck.CorruptCheckpointError) as e:
        volt3d.load(path, device="cpu")
    assert "holds non-finite weights (NaN or inf in 1 tensors" in case.saw(str(e.value))
    case.kept("n/a: refused with the reason")


def test_a_full_disk_keeps_the_previous_checkpoint(saved, model, monkeypatch, fault):
    case = fault("API", "`save_checkpoint` while the disk is full (ENOSPC from /dev/full)")
    before = {p.name: p.read_bytes() for p in saved.iterdir()}
    full_disk_for(monkeypatch, "training_state.json")
    with pytest.raises(OSError) as e:
        ck.save_checkpoint(saved, model, {"step": 6}, optimizer=torch.optim.AdamW(model.parameters()),
                           train_state={"step": 6})
    assert e.value.errno == 28 and f"cannot write checkpoint {saved} (training_state.json)" in case.saw(
        str(e.value.strerror))
    assert {p.name: p.read_bytes() for p in saved.iterdir()} == before
    assert sorted(p.name for p in saved.parent.iterdir()) == ["last"]
    case.kept("yes: the previous checkpoint, byte for byte; no temporary left")


def test_evaluate_writing_the_threshold_keeps_the_checksums_valid(saved, fault):
    case = fault("API", "`update_meta` (what `volt3d evaluate` does to store the val threshold)")
    ck.update_meta(saved, threshold=0.25, threshold_source="val")
    names = ck.verify_checkpoint(saved)
    loaded, meta = ck.load_model(saved)
    assert meta["threshold"] == 0.25 and "model.safetensors" in names
    case.saw(f"checksums still match ({', '.join(names)}); the new threshold is read back")
    case.kept("yes: weights and state unchanged")


def test_a_crafted_pickle_runs_nothing(tmp_path, monkeypatch, fault):
    import pickle

    class Payload:
        def __reduce__(self):
            return (os.system, ("touch pwned",))

    case = fault("API", "a `.pth` holding a pickle that would run a command")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "evil.pth").write_bytes(pickle.dumps({"state_dict": Payload()}, protocol=2))
    with pytest.raises(ValueError) as e:
        ck.load_model(tmp_path / "evil.pth")
    assert "refused to load" in case.saw(str(e.value)) and "weights_only" in str(e.value)
    assert not (tmp_path / "pwned").exists()
    case.kept("yes: nothing ran (no file created)")
