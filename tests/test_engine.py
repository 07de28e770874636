"""The training loop: exact resume, non-finite steps, gradient accumulation, overfitting, DDP on gloo."""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch
import torch.nn.functional as F
import yaml
from PIL import Image

from volt3d import engine, evaluation, step
from volt3d.config import to_dict
from volt3d.data import batching
from volt3d.data.binvox import write_binvox
from volt3d.recipe import TrainConfig, load_train_config

# A tiny EVolT (43k parameters, 32² input): a registered model, shrunk.
TINY = {"input_size": 32, "small_channels": [8, 16], "d": 32, "heads": 2, "d_ff": 64, "enc_layers": 1,
        "dec_layers": 1, "embed_pool": 1}


def toy_root(root: Path, n: dict[str, int], views: int = 6, seed: int = 0) -> Path:
    """An R2N2-layout root of boxes; a box's views show its x, y size as a rectangle, its z size as a bar.

    Two categories; ``n`` = objects per split, e.g. {"train": 4, "val": 2, "test": 2}.
    """
    rng = np.random.default_rng(seed)
    entries = [{"taxonomy_id": t, "taxonomy_name": name, "train": [], "val": [], "test": []}
               for t, name in (("00000001", "box"), ("00000002", "slab"))]
    k = 0
    for split, count in n.items():
        for _ in range(count):
            entry = entries[k % 2]
            model_id = f"obj{k:03d}"
            entry[split].append(model_id)
            sx, sy, sz = rng.integers(6, 28, 3)
            occ = np.zeros((32, 32, 32), bool)
            lo, hi = 16 - np.array([sx, sy, sz]) // 2, 16 + (np.array([sx, sy, sz]) + 1) // 2
            occ[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = True
            vox = root / "ShapeNetVox32" / entry["taxonomy_id"] / model_id
            vox.mkdir(parents=True)
            write_binvox(vox / "model.binvox", occ)
            ren = root / "ShapeNetRendering" / entry["taxonomy_id"] / model_id / "rendering"
            ren.mkdir(parents=True)
            colour = rng.integers(0, 200, 3)
            names = []
            for v in range(views):
                img = np.zeros((137, 137, 4), np.uint8)
                w, h = int(sx * 3 + rng.integers(-2, 3)), int(sy * 3 + rng.integers(-2, 3))
                img[60 - h // 2 : 60 + h // 2, 68 - w // 2 : 68 + w // 2] = [*colour, 255]
                img[118:124, 68 - int(sz * 3) // 2 : 68 + int(sz * 3) // 2] = [*colour, 255]  # z as a bar
                Image.fromarray(img, "RGBA").save(ren / f"{v:02d}.png")
                names.append(f"{v:02d}.png")
            (ren / "renderings.txt").write_text("\n".join(names) + "\n")
            (ren / "rendering_metadata.txt").write_text("0 25 0 0.8 25\n" * views)
            k += 1
    (root / "ShapeNet.json").write_text(json.dumps(entries))
    return root


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return toy_root(tmp_path_factory.mktemp("toy"), {"train": 8, "val": 2, "test": 2})


def config(data: Path, out: Path, **kw) -> TrainConfig:
    base = dict(model="evolt", preset="small", model_overrides=TINY, data_root=str(data), out_dir=str(out),
                batch_size=2, n_views=2, val_views=2, lr=3e-3, warmup_steps=2, num_workers=0, progress=False,
                tensorboard=False, log_every=1, epochs=100, preprocess={"horizontal_flip": False},
                loss="bce", n_views_range=None)
    return load_train_config(TrainConfig(), overrides={**base, **kw})


def weights(run: Path, name: str = "last") -> dict[str, torch.Tensor]:
    return safetensors.torch.load_file(run / "checkpoints" / name / "model.safetensors")


def test_resume_is_exact(data, tmp_path):
    """N steps in one go == N/2 steps, stop, resume, N/2 more: mid-epoch, random view counts, augmented.

    The thread count is fixed: by default the ThreadGovernor follows the machine's load, and a float sum
    split over 1 or 2 threads rounds differently (the suite under load once failed here that way)."""
    kw = dict(n_views_range=[1, 3], schedule_steps=6, threads=1)
    full = engine.train(config(data, tmp_path / "full", max_steps=6, **kw))
    half = config(data, tmp_path / "half", max_steps=3, **kw)
    at_half = weights(engine.train(half))
    state = json.loads((tmp_path / "half" / "checkpoints" / "last" / "training_state.json").read_text())
    # Stopped mid-epoch (an epoch is 4 batches).
    assert state["loop"]["step"] == 3 and state["loop"]["batch_in_epoch"] == 3
    # The second half in 2 persistent DataLoader workers: the draws do not depend on who loads.
    resumed = engine.train(config(data, tmp_path / "half", max_steps=6, num_workers=2, **kw), resume=True)
    a, b = weights(full), weights(resumed)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=lambda m, k=k: f"{k}: {m}")
    assert any(not torch.equal(a[k], at_half[k]) for k in a)  # the second half did train
    log = [json.loads(x) for x in (tmp_path / "half" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r.get("split") == "train" and "loss" in r] == [1, 2, 3, 4, 5, 6]


def test_init_from_fine_tunes_from_a_checkpoint(data, tmp_path):
    """init_from starts a run at another run's weights (optimiser, step afresh); another model is refused."""
    source = engine.train(config(data, tmp_path / "source", max_steps=3, threads=1))
    start = weights(source)
    tuned = engine.train(config(data, tmp_path / "tuned", max_steps=1, threads=1, lr=1e-9, warmup_steps=0,
                                init_from=str(source / "checkpoints" / "last")))
    state = json.loads((tuned / "checkpoints" / "last" / "training_state.json").read_text())
    assert state["loop"]["step"] == 1
    after, fresh = weights(tuned), weights(engine.train(config(data, tmp_path / "fresh", max_steps=1,
                                                                threads=1, lr=1e-9, warmup_steps=0)))
    start = {k: v for k, v in start.items() if "running_" not in k and "num_batches" not in k}  # not BN stats
    for k in start:  # one step at lr 1e-9 moves no weight by more than ~1e-9
        torch.testing.assert_close(after[k], start[k], rtol=0, atol=1e-6, msg=lambda m, k=k: f"{k}: {m}")
    assert any(not torch.allclose(fresh[k], start[k], atol=1e-3) for k in start)  # not the fresh init
    other = {**TINY, "d": 16, "d_ff": 32}
    with pytest.raises(ValueError, match=r"init_from .*source.*does not fit this run's model"):
        engine.train(config(data, tmp_path / "other", max_steps=1, model_overrides=other,
                            init_from=str(source / "checkpoints" / "last")))


def test_init_partial_starts_another_model_from_the_tensors_that_fit(data, tmp_path, caplog):
    """init_partial: a VTT starts from an EVolT's CNN trunk (``embedding.trunk.*`` -> ``trunk.*``) and
    volume decoder (same names); its token blocks, projection and head keep their initialisation."""
    source = engine.train(config(data, tmp_path / "source", max_steps=3, threads=1))
    start = weights(source)
    vtt = {k: TINY[k] for k in ("input_size", "small_channels", "d", "heads", "d_ff", "enc_layers",
                                "dec_layers")}
    last = str(source / "checkpoints" / "last")
    kw = dict(model="vtt", model_overrides=vtt, max_steps=1, threads=1, lr=1e-9, warmup_steps=0)
    with pytest.raises(ValueError, match="init_partial copies only what fits"):
        engine.train(config(data, tmp_path / "strict", init_from=last, **kw))
    with caplog.at_level(logging.INFO, logger="volt3d"):
        run = engine.train(config(data, tmp_path / "tuned", init_from=last, init_partial=True, **kw))
    tuned = weights(run)
    fresh = weights(engine.train(config(data, tmp_path / "fresh", **kw)))
    copied = [k for k in tuned if k.startswith(("trunk.", "decoder.blocks.")) and "running_" not in k
              and "num_batches" not in k]
    assert copied and len(copied) < len(tuned)
    for k in copied:
        src = start["embedding." + k] if k.startswith("trunk.") else start[k]
        torch.testing.assert_close(tuned[k], src, rtol=0, atol=1e-6, msg=lambda m, k=k: f"{k}: {m}")
    for k in ("proj.weight", "head.out.weight"):
        torch.testing.assert_close(tuned[k], fresh[k], rtol=0, atol=1e-6, msg=lambda m, k=k: f"{k}: {m}")
    assert "tensors copied" in caplog.text


def test_nonfinite_steps_are_skipped_then_abort(data, tmp_path, monkeypatch):
    calls = {"n": 0}

    def nan_first(k):
        def loss(logits, target):
            calls["n"] += 1
            out = F.binary_cross_entropy_with_logits(logits, target)
            return out * float("nan") if calls["n"] <= k else out
        return lambda name: loss

    monkeypatch.setattr(engine, "get_loss", nan_first(2))
    with pytest.warns(RuntimeWarning, match="non-finite loss"):
        run = engine.train(config(data, tmp_path / "skip", max_steps=4, max_nonfinite=3))
    w = weights(run)
    assert all(torch.isfinite(v).all() for v in w.values())
    assert json.loads((run / "checkpoints" / "last" / "meta.json").read_text())["step"] == 4

    calls["n"] = 0
    monkeypatch.setattr(engine, "get_loss", nan_first(100))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(engine.NonFiniteLossError, match="non-finite for 3 consecutive steps"):
            engine.train(config(data, tmp_path / "abort", max_steps=10, max_nonfinite=3))


@pytest.mark.parametrize("model", ["evolt", "volt"])
def test_overfits_four_objects(tmp_path, model):
    """A tiny EVolT, and a tiny VolT (one block: the plain view attention learns), memorise 4 objects:
    test IoU > 0.9 by the evaluation protocol (test = train here)."""
    root = toy_root(tmp_path / "four", {"train": 4}, views=4)
    entries = json.loads((root / "ShapeNet.json").read_text())
    for e in entries:
        e["val"], e["test"] = list(e["train"]), list(e["train"])
    (root / "ShapeNet.json").write_text(json.dumps(entries))
    plain = {"train_background": None, "brightness": 0, "contrast": 0, "saturation": 0, "lighting_std": 0,
             "horizontal_flip": False, "channel_permutation": False}
    run = engine.train(config(root, tmp_path / "run", model=model, max_steps=300, epochs=10**6, batch_size=4,
                              lr=1e-2, warmup_steps=5, val_views=4, val_every=150, log_every=25,
                              preprocess=plain))
    results = evaluation.evaluate(run, root, views=[1, 4], num_workers=0, fscore_workers=1, progress=False)
    assert results["per_view"]["4"]["iou"] > 0.9
    assert results["per_view"]["1"]["iou"] > 0.9 and results["per_view"]["4"]["fscore"] > 0.6
    first = json.loads((run / "metrics.jsonl").read_text().splitlines()[0])
    assert first["loss"] > 2 * json.loads((run / "metrics.jsonl").read_text().splitlines()[-3])["loss"]
    # no val objects: one threshold given (chosen on another set's val) is the threshold, not the checkpoint's
    for e in entries:
        e["val"] = []
    (root / "ShapeNet.json").write_text(json.dumps(entries))
    given = evaluation.evaluate(run, root, views=[4], thresholds=[0.4], out=tmp_path / "given", num_workers=0,
                                fscore_workers=1, progress=False)
    assert given["threshold"] == 0.4 and given["threshold_source"] == "given"
    assert given["per_view"]["4"]["iou"] == results["per_view"]["4"]["iou_per_threshold"]["0.4"]


def test_gradient_accumulation_matches_the_large_batch(data, tmp_path):
    """batch 4 == batch 2 × grad_accum 2 (frozen trunk: BatchNorm in eval mode, batches do not interact).
    fp32: bf16 rounds a batch of 4 and two of 2 differently (the fast path has its own test, test_fast)."""
    kw = dict(max_steps=3, n_views_range=[1, 3], model_overrides={**TINY, "freeze_backbone": True},
              bf16=False)
    runs = [engine.train(config(data, tmp_path / "a", batch_size=4, **kw)),
            engine.train(config(data, tmp_path / "b", batch_size=2, grad_accum=2, **kw))]
    logs = [[r for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if "loss" in r]
            for run in runs]
    for key in ("loss", "grad_norm", "views"):
        np.testing.assert_allclose(*[[r[key] for r in log] for log in logs], rtol=1e-5, err_msg=key)
    a, b = weights(runs[0]), weights(runs[1])
    for k in a:  # Adam turns float noise in ~zero gradients into ±lr·noise/eps, so not bitwise
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=2e-5, msg=k)


def test_time_budget_bf16_channels_last(data, tmp_path):
    """A run out of time stops cleanly after the step that crossed the budget, validates and checkpoints;
    bf16 autocast and channels_last run on CPU."""
    run = engine.train(config(data, tmp_path / "t", time_budget_minutes=1e-4, bf16=True, channels_last=True))
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert records[-1]["stopped"] == "time_budget" and records[-1]["step"] == 1
    assert any("val_iou" in r for r in records)
    assert json.loads((run / "checkpoints" / "last" / "meta.json").read_text())["step"] == 1
    assert (run / "checkpoints" / "best" / "model.safetensors").is_file()


def test_channels_last_trains_a_3d_cnn(data, tmp_path, monkeypatch):
    """channels_last reaches the 2-D convolutions only: Pix2Vox's Conv3d kernels have no 4-D layout."""
    built, create = [], engine.create_model

    def create_model(*args, **kwargs):
        built.append(create(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(engine, "create_model", create_model)
    run = engine.train(config(data, tmp_path / "p", model="pix2vox_f", model_overrides={}, max_steps=2,
                              channels_last=True))
    assert json.loads((run / "checkpoints" / "last" / "meta.json").read_text())["step"] == 2
    (model,) = built
    convs = [m for m in model.modules() if isinstance(m, torch.nn.Conv2d | torch.nn.Conv3d)]
    assert {type(m) for m in convs} == {torch.nn.Conv2d, torch.nn.Conv3d}
    for m in convs:
        fmt = torch.channels_last if isinstance(m, torch.nn.Conv2d) else torch.contiguous_format
        assert m.weight.is_contiguous(memory_format=fmt), m


def test_lr_schedule_warmup_then_cosine():
    f = [step.lr_factor(s, horizon=10, warmup=2, min_ratio=0.1) for s in range(11)]
    assert f[0] == 0.5 and f[1] == 1.0 and f[2] == 1.0
    assert all(a > b for a, b in zip(f[2:], f[3:], strict=False))
    assert math.isclose(f[10], 0.1)
    assert math.isclose(step.lr_factor(3, horizon=10, warmup=2, min_ratio=0.1, time_fraction=1.0), 0.1)


def test_batches_split_like_distributed_sampler():
    """W ranks of batch b see, per step, the objects one process sees with batch W·b; resumes skip batches."""
    one = batching.TrainBatches(10, 4, n_views=2, n_views_range=(1, 5), seed=3)
    two = [batching.TrainBatches(10, 2, n_views=2, n_views_range=(1, 5), rank=r, world=2, seed=3)
           for r in (0, 1)]
    for s in [one, *two]:
        s.set_epoch(1)
    for n, (a, b0, b1) in enumerate(zip(one, *two, strict=True)):
        assert sorted(k[0] for k in a) == sorted(k[0] for k in b0 + b1)
        assert {k[1] for k in a + b0 + b1} == {one.view_count(n)}
    full = list(one)
    one.set_epoch(1, skip=1)
    assert len(full) == 2 and list(one) == full[1:]
    one.set_epoch(2)
    assert list(one) != full


def test_ddp_two_processes_on_gloo(data, tmp_path):
    """``torchrun --nproc_per_node 2 -m volt3d.cli train``: DDP on gloo; rank 0 alone logs and checkpoints;
    2 ranks × batch 2 give the weights of 1 process × batch 4."""
    frozen = {**TINY, "freeze_backbone": True}  # BatchNorm in eval mode, so batches do not interact
    # fp32, as in the gradient-accumulation test: bf16 rounds one batch of 4 and two of 2 differently.
    kw = dict(max_steps=3, n_views_range=[1, 3], model_overrides=frozen, device="cpu", bf16=False)
    cfg = tmp_path / "ddp.yaml"
    cfg.write_text(yaml.safe_dump(json.loads(json.dumps(to_dict(config(data, tmp_path / "ddp", **kw))))))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
                           "--master_port", str(_free_port()), "-m", "volt3d.cli", "train",
                           "--config", str(cfg), "--out", str(tmp_path / "ddp")],
                          capture_output=True, text=True, env=env, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "ddp"
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "loss" in r] == [1, 2, 3]  # one writer
    assert [r["step"] for r in records if "val_iou" in r] == [2, 3]  # end of epoch 0, then the stop
    meta = json.loads((out / "checkpoints" / "last" / "meta.json").read_text())
    assert meta["step"] == 3 and meta["epoch"] == 1  # 8 objects / (2 ranks × 2): 2 steps an epoch
    single = engine.train(config(data, tmp_path / "one", batch_size=4, **kw))
    a, b = weights(out), weights(single)
    for k in a:  # Adam turns float noise in ~zero gradients into ±lr·noise/eps, so not bitwise
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=2e-5, msg=k)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_config_layers_file_then_overrides(tmp_path):
    """Preset, then YAML, then key=value (dotted keys merge into mappings); types follow the fields."""
    path = tmp_path / "cfg.yaml"
    path.write_text("preset: paper\nlr: 2.0e-4\nmodel_overrides: {enc_layers: 6, d: 256}\n"
                    "n_views_range: [1, 8]\n")
    overrides = ["model_overrides.enc_layers=8", "time_budget_minutes=1", "bf16=false"]
    cfg = load_train_config(None, path, overrides)
    assert cfg.preset == "paper" and cfg.batch_size == 64 and cfg.lr == 2e-4  # paper preset, then the file
    assert cfg.model_overrides == {"enc_layers": 8, "d": 256}
    assert cfg.n_views_range == (1, 8) and isinstance(cfg.time_budget_minutes, float) and cfg.bf16 is False
    with pytest.raises(KeyError, match="unknown config key 'lrr'"):
        load_train_config(None, None, ["lrr=1"])
    with pytest.raises(ValueError, match="n_views_range"):
        load_train_config(None, None, ["n_views_range=[5,2]"])


def test_validation_every_k_steps_gives_a_learning_curve(data, tmp_path):
    """val_every_steps validates (and checkpoints) mid-epoch, keeps training afterwards, and the best
    checkpoint is the step with the highest val IoU. No time share for validations (eval_overhead): a
    tiny model's validation costs more than its steps, so every scheduled one would wait."""
    run = engine.train(config(data, tmp_path / "v", max_steps=7, epochs=10**6, val_every=10**6,
                              val_every_steps=3, eval_overhead=None))
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    vals = [r for r in records if r.get("split") == "val"]
    assert [r["step"] for r in vals] == [3, 6, 7]  # every 3 steps, and after the last one
    assert [r["step"] for r in records if "loss" in r] == list(range(1, 8))  # training went on after each
    best = max(vals, key=lambda r: r["val_iou_best_threshold"])
    meta = json.loads((run / "checkpoints" / "best" / "meta.json").read_text())
    assert meta["step"] == best["step"]
    with pytest.raises(ValueError, match="val_every_steps"):
        config(data, tmp_path / "bad", val_every_steps=0)


def test_lr_scale_multiplies_the_lr_of_named_parts(data, tmp_path):
    """lr_scale: the longest matching name prefix sets a part's LR multiplier; the rest keep 1."""
    from volt3d.models import create_model

    model = create_model("evolt", "small", **TINY)
    cfg = config(data, tmp_path / "s", lr_scale={"decoder": 2.0, "decoder.queries": 5.0, "head": 3.0})
    opt = engine.build_optimizer(model, cfg)
    scale_of = {id(p): g["lr_scale"] for g in opt.param_groups for p in g["params"]}
    for name, p in model.named_parameters():
        want = (5.0 if name == "decoder.queries" else 2.0 if name.startswith("decoder.")
                else 3.0 if name.startswith("head.") else 1.0)
        assert scale_of[id(p)] == want, name
    run = engine.train(config(data, tmp_path / "r", max_steps=2, lr_scale={"head": 3.0}, warmup_steps=1,
                              schedule="constant"))
    state = json.loads((run / "checkpoints" / "last" / "training_state.json").read_text())
    lrs = sorted({g["lr"] for g in state["optimizer"]["param_groups"]})
    assert lrs == pytest.approx([3e-3, 9e-3])
