"""Metric cases computed by hand (IoU, F-Score@1%, view divergence D, KDE)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy import ndimage

from volt3d import metrics

G = 32


def box(lo: int, hi: int, shape: int = G) -> np.ndarray:
    g = np.zeros((shape,) * 3, dtype=np.float32)
    g[lo:hi, lo:hi, lo:hi] = 1
    return g


def load_vox(root, taxonomy: str, model: str) -> np.ndarray:
    with open(root / "ShapeNetVox32" / taxonomy / model / "model.binvox", "rb") as f:
        return trimesh.exchange.binvox.load_binvox(f).matrix.astype(bool)


# ---- IoU ----------------------------------------------------------------------------------------

def test_iou_identical_disjoint_empty():
    gt = box(8, 16)
    assert np.allclose(metrics.iou(gt, gt), 1.0)
    far = np.zeros_like(gt)
    far[20:24, 20:24, 20:24] = 1
    assert np.allclose(metrics.iou(far, gt), 0.0)
    empty = np.zeros_like(gt)
    assert np.allclose(metrics.iou(empty, gt), 0.0)
    assert np.allclose(metrics.iou(gt, empty), 0.0)
    assert np.allclose(metrics.iou(empty, empty), 1.0)  # both empty: exact agreement, documented


def test_iou_shrinking_box():
    gt = box(4, 14)  # 10³ = 1000 voxels
    for side in (9, 7, 5, 1):
        pred = box(4, 4 + side)  # inside gt
        assert np.allclose(metrics.iou(pred, gt), side**3 / 1000)
    # half overlap along x: 10·10·5 shared of 10·10·15 in the union
    pred = np.roll(gt, 5, axis=0)
    assert np.allclose(metrics.iou(pred, gt), 500 / 1500)


def test_iou_threshold_semantics_p_ge_t():
    gt = box(0, 2)  # 8 voxels
    probs = np.zeros((G, G, G), dtype=np.float32)
    probs[0, 0, :2] = 0.3
    probs[0, 1, :2] = 0.5
    probs[1, :2, :2] = 0.2
    # occupied = p ≥ t: t=0.2 -> 8 voxels; t=0.3 -> 4; t=0.4 -> 2; t=0.5 -> 2
    assert np.allclose(metrics.iou(probs, gt), [1.0, 0.5, 0.25, 0.25])
    assert np.allclose(metrics.iou(probs, gt, thresholds=(0.21,)), [0.5])


def test_iou_batch_numpy_and_torch_agree():
    rng = np.random.default_rng(0)
    probs = rng.random((3, G, G, G)).astype(np.float32)
    gt = (rng.random((3, G, G, G)) > 0.7).astype(np.float32)
    a = metrics.iou_batch(probs, gt)
    b = metrics.iou_batch(torch.from_numpy(probs), torch.from_numpy(gt))
    assert a.shape == (3, 4) and np.allclose(a, b)
    assert np.allclose(a[1], metrics.iou(probs[1], gt[1]))
    with pytest.raises(ValueError, match="same"):
        metrics.iou_batch(probs, gt[:2])


def test_choose_threshold_and_summarize():
    val = np.array([[0.5, 0.7, 0.6, 0.1], [0.5, 0.5, 0.9, 0.1]])
    assert metrics.choose_threshold(val) == 0.4  # column means 0.5, 0.6, 0.75, 0.1
    with pytest.raises(ValueError, match="expected"):
        metrics.choose_threshold(val[:, :3])
    s = metrics.summarize([1.0, 0.0, 0.0, 0.0], ["a", "b", "b", "b"])
    assert s["overall"] == 0.25  # sample-weighted
    assert s["class_mean"] == 0.5  # mean of category means (1.0, 0.0)
    assert s["per_category"]["b"] == {"n": 3, "mean": 0.0}
    s2 = metrics.summarize(val, ["a", "b"])
    assert np.allclose(s2["overall"], val.mean(0))


# ---- F-score ------------------------------------------------------------------------------------

def test_fscore_identical_empty_disjoint():
    gt = box(8, 20)
    assert metrics.fscore(gt, gt) == 1.0
    empty = np.zeros_like(gt)
    assert metrics.fscore(empty, gt) == 0.0
    assert metrics.fscore(gt, empty) == 0.0
    assert metrics.fscore(empty, empty) == 1.0
    a, b = box(2, 8), box(20, 28)
    assert metrics.fscore(a, b) == 0.0
    with pytest.raises(ValueError, match="binary"):
        metrics.fscore(gt * 0.4, gt)


def test_fscore_shifted_box_known_distance():
    gt = box(10, 22)
    pred = np.roll(gt, 1, axis=0)  # every surface point moves by one voxel = 1/33
    f = metrics.fscore(pred, gt, seed=0)
    assert metrics.fscore(pred, gt, seed=0) == f  # seeded: repeat runs agree exactly
    # The surface of the 12³ box has area 6·11² + 12·11·√2 + 8·(√3/2) (flat faces, chamfers,
    # corners). The two faces normal to x move a full voxel, > 1/3 voxel from anything, so at most
    # 1 - 2·121/area of the points can match; sampling gaps lower it a little further.
    area = 6 * 121 + 12 * 11 * np.sqrt(2) + 8 * np.sqrt(3) / 2
    assert 0.45 < f < 1 - 2 * 121 / area
    # With d = 2 voxels every point of the shifted surface is within reach: F = 1.
    assert metrics.fscore(pred, gt, threshold=2 / 33) == 1.0
    # Two voxels of shift at d = 1.5 voxels: only the x-normal faces fail.
    f2 = metrics.fscore(np.roll(gt, 2, axis=0), gt, threshold=1.5 / 33)
    assert 0.6 < f2 < 1 - 2 * 121 / area + 0.05


def test_fscore_seed_spread(sample_root):
    """The spread quoted in metrics.fscore's docstring (printed with -s)."""
    rng = np.random.default_rng(0)

    def perturb(g, frac):
        band = ndimage.binary_dilation(g) & ~ndimage.binary_erosion(g)
        idx = np.argwhere(band)
        p = g.copy()
        p[tuple(idx[rng.random(len(idx)) < frac].T)] ^= True
        return p

    r2 = ((np.indices((G,) * 3) - 15.5) ** 2).sum(0)
    chair = load_vox(sample_root, "03001627", "sample-chair")
    bench = load_vox(sample_root, "02828884", "sample-bench")
    g = box(10, 22).astype(bool)
    cases = {"box shift 1": (np.roll(g, 1, 0), g), "sphere 10 vs 10.6": (r2 < 10.6**2, r2 < 100),
             "chair 10% flips": (perturb(chair, 0.1), chair), "bench 10% flips": (perturb(bench, 0.1), bench)}
    for name, (p, q) in cases.items():
        f = np.array([metrics.fscore(p, q, seed=s) for s in range(10)])
        print(f"{name}: mean {f.mean():.4f} std {f.std(ddof=1):.4f}")
        assert 0 < f.std(ddof=1) < 0.02, name
    batch = metrics.fscore_batch(np.stack([chair, bench]), np.stack([chair, perturb(bench, 0.1)]))
    assert batch.shape == (2,) and batch[0] == 1.0 and batch[1] < 1.0


# ---- view divergence D and KDE -----------------------------------------------------------------

def test_divergence_identical_rows_is_zero():
    rng = np.random.default_rng(1)
    row = rng.random(7)
    s = np.tile(row / row.sum(), (7, 1))
    assert metrics.view_divergence(s) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("m", [2, 5, 24])
def test_divergence_one_hot_rows_closed_form(m):
    # ‖e_m − 1/M‖² = (1 − 1/M)² + (M − 1)/M² = (M − 1)/M for every row.
    assert metrics.view_divergence(np.eye(m)) == pytest.approx(np.sqrt((m - 1) / m))


def test_layer_divergence_heads_averaged_first():
    m = 4
    eye = np.eye(m)
    perm = eye[[1, 2, 3, 0]]
    # two heads, one layer; head mean (I + P)/2 keeps rows distinct, D per head = sqrt(3/4)
    attn = torch.tensor(np.stack([eye, perm])[None], dtype=torch.float32)  # (B=1, H=2, M, M)
    uniform = torch.full((1, 2, m, m), 1 / m)
    d = metrics.layer_divergence([attn, uniform])
    assert d.shape == (2, 1)
    row = np.full(m, -1 / m)
    row[:2] += 0.5
    assert d[0, 0] == pytest.approx(np.linalg.norm(row))  # each row of (I+P)/2 minus 1/M
    assert d[1, 0] == pytest.approx(0.0)
    per_head = metrics.layer_divergence([attn], average_heads=False)
    assert per_head.shape == (1, 1, 2) and np.allclose(per_head, np.sqrt(3 / 4))
    assert metrics.layer_divergence_terms([attn]).shape == (1, 1, m)
    with pytest.raises(ValueError, match="attention"):
        metrics.layer_divergence([])


def test_kde_integrates_to_one():
    rng = np.random.default_rng(2)
    v = rng.normal(0.3, 0.05, size=2400)
    grid = np.linspace(-0.5, 1.5, 4001)
    p = metrics.kde(v, grid)
    assert np.trapezoid(p, grid) == pytest.approx(1.0, abs=1e-3)
    assert grid[np.argmax(p)] == pytest.approx(0.3, abs=0.02)
    const = metrics.kde(np.zeros(24), grid)  # uniform attention: D ≡ 0, no Scott bandwidth
    assert np.trapezoid(const, grid) == pytest.approx(1.0, abs=1e-3)
