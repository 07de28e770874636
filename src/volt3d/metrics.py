"""Evaluation metrics of the paper (Sec. 4.2 and the supplement), as pure functions.

Inputs may be numpy arrays or torch tensors (any device); results are numpy arrays or Python floats.
Grids are (32, 32, 32) indexed [x, y, z]; batched grids are (B, 32, 32, 32). Attention scores are
row-stochastic (M, M) matrices, batched as (B, H, M, M) per encoder layer, L layers.

Protocol, in one place:

- **IoU** (Sec. 4.2.1): occupied = p ≥ t; IoU = |pred ∧ gt| / |pred ∨ gt| per sample, at each
  threshold t in (0.2, 0.3, 0.4, 0.5). Two empty grids agree exactly and score 1. The threshold is
  chosen on val (:func:`choose_threshold`) and applied to test; the max over thresholds on test is
  only for comparison with published numbers and must be labelled as such.
- **Aggregation**: per-category means; overall as the sample-weighted mean (what the Pix2Vox family
  reports) and as the class mean (:func:`summarize`).
- **F-Score@1%** (Sec. 4.2.2, Tatarchenko et al. as Pix2Vox++ applies it): see :func:`fscore`.
- **View divergence D** (Eq. "Dis", Sec. 4.2.3) and its KDE (supplement Eq. "D"): see
  :func:`view_divergence`, :func:`layer_divergence` and :func:`kde`.
"""

from __future__ import annotations

from collections.abc import Sequence

import mcubes
import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.stats import gaussian_kde

THRESHOLDS = (0.2, 0.3, 0.4, 0.5)


def _numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    return np.asarray(x)


def iou_batch(probs, gt, thresholds: Sequence[float] = THRESHOLDS) -> np.ndarray:
    """IoU of each sample at each threshold: probs, gt (B, 32, 32, 32) -> (B, T) float64.

    occupied = probs ≥ t (probabilities, i.e. after the sigmoid); gt is occupied where > 0.5.
    A sample whose prediction and ground truth are both empty has IoU 1 at that threshold.
    Torch inputs are computed on their own device; only the (B, T) result is moved.
    """
    if tuple(probs.shape) != tuple(gt.shape) or len(probs.shape) < 2:
        raise ValueError(f"iou_batch: probs {tuple(probs.shape)} and gt {tuple(gt.shape)} must be the "
                         "same (B, 32, 32, 32) shape")
    t = list(thresholds)
    if hasattr(probs, "detach"):
        import torch

        gt_b = (torch.as_tensor(gt, device=probs.device) > 0.5).flatten(1)[:, None]  # (B, 1, V)
        th = torch.tensor(t, device=probs.device, dtype=torch.float32)  # bf16 would move 0.3 to 0.3008
        pred = probs.detach().float().flatten(1)[:, None] >= th[None, :, None]  # (B, T, V)
        inter = (pred & gt_b).sum(-1)
        union = (pred | gt_b).sum(-1)
        inter, union = _numpy(inter).astype(np.float64), _numpy(union).astype(np.float64)
    else:
        p = _numpy(probs).astype(np.float32).reshape(len(probs), 1, -1)
        g = (_numpy(gt) > 0.5).reshape(len(gt), 1, -1)
        pred = p >= np.asarray(t, dtype=p.dtype)[None, :, None]
        inter = (pred & g).sum(-1).astype(np.float64)
        union = (pred | g).sum(-1).astype(np.float64)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def iou(probs, gt, thresholds: Sequence[float] = THRESHOLDS) -> np.ndarray:
    """IoU of one sample at each threshold: probs, gt (32, 32, 32) -> (T,). See :func:`iou_batch`."""
    return iou_batch(probs[None], gt[None], thresholds)[0]


def choose_threshold(val_ious, thresholds: Sequence[float] = THRESHOLDS) -> float:
    """The threshold with the highest sample-weighted mean val IoU; val_ious (N, T). Ties -> first."""
    v = _numpy(val_ious)
    if v.ndim != 2 or v.shape[1] != len(thresholds) or v.shape[0] == 0:
        raise ValueError(f"choose_threshold: val_ious has shape {v.shape}, expected (N>0, {len(thresholds)})")
    return float(thresholds[int(np.argmax(v.mean(0)))])


def summarize(values, taxonomy_ids: Sequence[str]) -> dict:
    """Per-category and overall means of a per-sample metric: values (N,) or (N, T).

    Returns ``{"n", "overall" (sample-weighted mean), "class_mean" (mean of category means),
    "per_category": {taxonomy_id: {"n", "mean"}}}``; means are floats for (N,) input and lists for
    (N, T) input.
    """
    v = _numpy(values).astype(np.float64)
    ids = np.asarray(list(taxonomy_ids))
    if len(v) != len(ids) or len(v) == 0:
        raise ValueError(f"summarize: {len(v)} values but {len(ids)} taxonomy ids (expected equal, > 0)")

    def out(x):
        return x.tolist() if np.ndim(x) else float(x)

    per_cat = {str(c): {"n": int((ids == c).sum()), "mean": v[ids == c].mean(0)} for c in np.unique(ids)}
    class_mean = np.mean([c["mean"] for c in per_cat.values()], axis=0)
    return {"n": len(v), "overall": out(v.mean(0)), "class_mean": out(class_mean),
            "per_category": {k: {"n": c["n"], "mean": out(c["mean"])} for k, c in per_cat.items()}}


def _binary(x, name: str) -> np.ndarray:
    a = _numpy(x)
    if a.dtype != bool:
        if not np.isin(a, (0, 1)).all():
            raise ValueError(f"fscore: {name} must be binary (bool or 0/1); found values in "
                             f"[{a.min():.3g}, {a.max():.3g}]; binarise at the chosen threshold first")
        a = a.astype(bool)
    if a.ndim != 3:
        raise ValueError(f"fscore: {name} has shape {a.shape}, expected (32, 32, 32)")
    return a


def surface_points(grid, n_points: int = 8192, seed: int = 0) -> np.ndarray:
    """Points sampled uniformly by area on the protocol's surface of a binary grid -> (n_points, 3).

    Pad by one empty voxel on each side (34³), marching cubes at isovalue 0 with PyMCubes semantics
    (on 0/1 data the vertices sit at the centres of the empty voxels next to occupied ones), divide
    vertices by 33 (the padded grid's extent) so coordinates lie in [0, 1].
    """
    g = np.pad(_binary(grid, "grid").astype(np.float64), 1)
    verts, faces = mcubes.marching_cubes(g, 0)
    mesh = trimesh.Trimesh(verts / (g.shape[0] - 1), faces, process=False)
    points, _ = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    return np.asarray(points)


def fscore(pred_binary, gt_binary, threshold: float = 0.01, n_points: int = 8192, seed: int = 0) -> float:
    """F-Score@1% of the paper (Sec. 4.2.2) for one binary grid pair (32, 32, 32).

    Recipe (Tatarchenko et al.'s what3d, as Pix2Vox++ applies it to voxels): extract both surfaces
    with :func:`surface_points` (8,192 points each, seeded by ``seed`` for both clouds); distances
    each way by KD-tree (scipy cKDTree); P = fraction of predicted points with e_{r→G} < threshold,
    R = fraction of ground-truth points with e_{g→R} < threshold; F = 2PR / (P + R), and F = 0 when
    P + R = 0. With 1/33 as the voxel pitch, threshold 0.01 is a third of a voxel.

    Empty grids: F = 0 when exactly one grid is empty; F = 1 when both are (they agree exactly, as
    in :func:`iou_batch`).

    Both clouds are drawn with the same ``seed``, so identical grids give F = 1 exactly and repeat
    runs agree bit for bit. 8,192 points over a typical surface leave about 9 points per voxel face,
    so even coplanar surfaces lose a few per cent of matches to sampling gaps: this is the protocol.

    Seed spread (seeds 0..9; reproduced by ``tests/test_metrics.py::test_fscore_seed_spread``): std
    of F 0.0036 (R2N2 chair vs 10 % of its boundary voxels flipped, F ≈ 0.56), 0.0060 (bench, same,
    F ≈ 0.57), 0.0051 (sphere r = 10 vs r = 10.6, F ≈ 0.20), 0.0093 (12³ box vs the box shifted by
    one voxel, F ≈ 0.55; flat faces make the worst case). Per object, F is good to about ±0.01; a
    test-set mean over N objects to about 0.01 / sqrt(N).
    """
    pred, gt = _binary(pred_binary, "pred_binary"), _binary(gt_binary, "gt_binary")
    if pred.shape != gt.shape:
        raise ValueError(f"fscore: pred {pred.shape} and gt {gt.shape} differ")
    empty_p, empty_g = not pred.any(), not gt.any()
    if empty_p or empty_g:
        return 1.0 if (empty_p and empty_g) else 0.0
    r = surface_points(pred, n_points, seed)
    g = surface_points(gt, n_points, seed)
    d_rg, _ = cKDTree(g).query(r, k=1)
    d_gr, _ = cKDTree(r).query(g, k=1)
    p = float((d_rg < threshold).mean())
    rc = float((d_gr < threshold).mean())
    return 0.0 if p + rc == 0 else 2 * p * rc / (p + rc)


def fscore_batch(pred_binary, gt_binary, threshold: float = 0.01, n_points: int = 8192,
                 seed: int = 0) -> np.ndarray:
    """:func:`fscore` of each pair: (B, 32, 32, 32) twice -> (B,) float64. Loops over samples
    (meshing does not vectorise); every sample uses the same ``seed``."""
    pred, gt = _numpy(pred_binary), _numpy(gt_binary)
    if pred.shape != gt.shape or pred.ndim != 4:
        raise ValueError(f"fscore_batch: pred {pred.shape} and gt {gt.shape}, expected (B, 32, 32, 32) each")
    return np.array([fscore(p, g, threshold, n_points, seed) for p, g in zip(pred, gt, strict=True)],
                    dtype=np.float64)


def divergence_terms(scores) -> np.ndarray:
    """Per-row terms D_m = ‖s_m − s̄‖₂ with s̄ = (1/M) Σ_m s_m (supplement Eq. "D"):
    scores (..., M, M) -> (..., M) float64. Row m is view m's attention over all M views."""
    s = _numpy(scores).astype(np.float64)
    if s.ndim < 2 or s.shape[-1] != s.shape[-2]:
        raise ValueError(f"divergence: scores have shape {s.shape}, expected (..., M, M)")
    return np.linalg.norm(s - s.mean(-2, keepdims=True), axis=-1)


def view_divergence(scores) -> float:
    """D = (1/M) Σ_m ‖s_m − s̄‖₂ of the paper's Eq. "Dis" for one score matrix (M, M) -> float.

    D = 0 when all views attend alike (identical rows); D = sqrt((M − 1) / M) for one-hot rows that
    each attend only to themselves (S = I). Small D: the multi-view representations have converged.
    """
    s = _numpy(scores)
    if s.ndim != 2:
        raise ValueError(f"view_divergence: scores have shape {s.shape}, expected (M, M)")
    return float(divergence_terms(s).mean())


def layer_divergence_terms(encoder_attn: Sequence, average_heads: bool = True) -> np.ndarray:
    """Per-row terms D_m per encoder layer: list of L tensors (B, H, M, M) -> (L, B, M), or
    (L, B, H, M) with ``average_heads=False``.

    Heads are averaged *before* D: S = (1/H) Σ_h S^h is itself row-stochastic and is the matrix the
    paper visualises per layer (Fig. 4, one matrix per layer); D of the mean matrix is not the mean
    of per-head D values (rows can differ per head and agree on average).
    """
    if len(encoder_attn) == 0:
        raise ValueError("layer_divergence: no encoder attention (the model returned none; "
                         "is it VolT/VolT+/EVolT, called with return_attention=True?)")
    out = []
    for i, a in enumerate(encoder_attn):
        a = _numpy(a)
        if a.ndim != 4 or a.shape[-1] != a.shape[-2]:
            raise ValueError(f"layer_divergence: encoder layer {i} attention has shape {a.shape}, "
                             "expected (B, H, M, M)")
        out.append(divergence_terms(a.mean(1) if average_heads else a))
    return np.stack(out)


def layer_divergence(encoder_attn: Sequence, average_heads: bool = True) -> np.ndarray:
    """D per encoder layer per object (Fig. 5): list of L tensors (B, H, M, M) -> (L, B), or
    (L, B, H) with ``average_heads=False``. See :func:`layer_divergence_terms` for the head average."""
    return layer_divergence_terms(encoder_attn, average_heads).mean(-1)


def kde(values, grid) -> np.ndarray:
    """Gaussian kernel density of ``values`` evaluated on ``grid``, bandwidth by Scott's rule
    (scipy ``gaussian_kde``), as in the supplement's Eq. "D": values (K,), grid (G,) -> (G,).

    Degenerate samples (all values equal, e.g. D ≡ 0 under uniform attention) have no Scott
    bandwidth; they get a Gaussian of width equal to the grid spacing, so the unit mass still shows.
    """
    v = _numpy(values).astype(np.float64).ravel()
    x = _numpy(grid).astype(np.float64).ravel()
    if v.size < 2 or not np.isfinite(v).all():
        raise ValueError(f"kde: need at least 2 finite values, got {v.size} (finite: {np.isfinite(v).sum()})")
    if np.ptp(v) > 1e-12 * max(1.0, np.abs(v).max()):
        return gaussian_kde(v, bw_method="scott")(x)
    h = float(np.diff(x).mean()) if x.size > 1 else 1e-3
    return np.exp(-0.5 * ((x - v.mean()) / h) ** 2) / (h * np.sqrt(2 * np.pi))
