"""The analysis figures, drawn with matplotlib's object API (``Figure``, no pyplot: no backend is selected
and no display is needed): view divergence (Fig. 5) and its KDE, attention maps (Fig. 4), IoU against
views, and voxel reconstructions rendered by a small z-buffer (:func:`render_voxels`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from volt3d import metrics


def render_voxels(grid, size: int = 160, azim: float = 45.0, elev: float = 25.0,
                  color=(0.45, 0.62, 0.85)) -> np.ndarray:
    """Shaded orthographic render of a binary grid (32, 32, 32) [x, y, z], +Y up -> RGB (size, size, 3).

    Hand-written z-buffer (matplotlib's ``voxels`` takes seconds per grid): every exposed face that
    looks at the camera is sampled densely, projected, and the nearest sample per pixel is kept,
    shaded by its face normal (Lambert) with darkened face borders. Framing is the whole grid, so
    renders of one object are comparable.
    """
    g = np.asarray(grid) > 0.5
    n = g.shape[0]
    img = np.ones((size, size, 3))
    if not g.any():
        return img
    a, e = np.radians(azim), np.radians(elev)
    view = np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])  # towards the camera
    right = np.cross([0.0, 1.0, 0.0], view)
    right /= np.linalg.norm(right)
    up = np.cross(view, right)
    light = view + 0.6 * up - 0.4 * right
    light /= np.linalg.norm(light)
    scale = 0.96 * size / (n * np.sqrt(3))
    k = int(np.ceil(scale * 1.6)) + 1
    s = (np.arange(k) + 0.5) / k - 0.5
    su, sv = [x.ravel() for x in np.meshgrid(s, s)]
    border = (np.abs(su) > 0.5 - 0.7 / k) | (np.abs(sv) > 0.5 - 0.7 / k)
    padded = np.pad(g, 1)
    pts, shade = [], []
    for axis in range(3):
        for sign in (-1, 1):
            normal = np.zeros(3)
            normal[axis] = sign
            if normal @ view <= 0:
                continue
            exposed = g & ~np.roll(padded, -sign, axis)[1:-1, 1:-1, 1:-1]
            centres = np.argwhere(exposed) - (n - 1) / 2 + normal / 2  # (F, 3)
            t1, t2 = np.eye(3)[[i for i in range(3) if i != axis]]
            p = centres[:, None] + su[None, :, None] * t1 + sv[None, :, None] * t2  # (F, k², 3)
            pts.append(p.reshape(-1, 3))
            lam = 0.35 + 0.65 * max(normal @ light, 0.0)
            shade.append(np.tile(np.where(border, 0.75 * lam, lam), len(centres)))
    p, shade = np.concatenate(pts), np.concatenate(shade)
    u = np.clip(((p @ right) * scale + size / 2).astype(int), 0, size - 1)
    v = np.clip((size / 2 - (p @ up) * scale).astype(int), 0, size - 1)
    pix = v * size + u
    order = np.lexsort((-(p @ view), pix))  # per pixel, nearest first
    first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
    img.reshape(-1, 3)[pix[first]] = shade[first, None] * np.asarray(color)
    return img


def _colors(labels):
    return {lab: matplotlib.colormaps["tab10"](i % 10) for i, lab in enumerate(labels)}


def plot_divergence(d: dict[str, np.ndarray], path: Path) -> None:
    """Fig. 5: per-object D per layer (left) and mean ± std per layer (right); d: label -> (L, K)."""
    fig = Figure(figsize=(10, 3.8))
    ax0, ax1 = fig.subplots(1, 2)
    colors = _colors(d)
    rng = np.random.default_rng(0)
    for i, (lab, D) in enumerate(d.items()):
        layers = np.arange(1, len(D) + 1)
        off = (i - (len(d) - 1) / 2) * 0.15
        for li, row in zip(layers, D, strict=True):
            ax0.scatter(li + off + rng.uniform(-0.05, 0.05, len(row)), row, s=6, alpha=0.5, color=colors[lab],
                        label=lab if li == 1 else None)
        ax1.errorbar(layers, D.mean(1), yerr=D.std(1), marker="o", capsize=3, color=colors[lab], label=lab)
    k = next(iter(d.values())).shape[1]
    for ax, title in ((ax0, f"D per object ({k} objects)"), (ax1, "mean ± std")):
        ax.set_xlabel("encoder layer")
        ax.set_xticks(np.arange(1, max(len(D) for D in d.values()) + 1))
        ax.set_ylabel("D")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_kde(terms: dict[str, np.ndarray], path: Path) -> None:
    """Supplement figure: KDE of the per-row terms D_m^i per layer; terms: label -> (L, K, M)."""
    n_layers = max(len(t) for t in terms.values())
    cols = min(3, n_layers)
    rows = -(-n_layers // cols)
    fig = Figure(figsize=(3.6 * cols, 2.8 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    hi = max(float(t.max()) for t in terms.values())
    grid = np.linspace(0, hi * 1.15 if hi > 0 else 1e-3, 400)
    colors = _colors(terms)
    for li in range(rows * cols):
        ax = axes.flat[li]
        if li >= n_layers:
            ax.axis("off")
            continue
        for lab, t in terms.items():
            if li < len(t):
                ax.plot(grid, metrics.kde(t[li].ravel(), grid), color=colors[lab], label=lab)
        ax.set_title(f"Layer {li + 1}")
        ax.set_xlabel("D")
        ax.grid(alpha=0.3)
    axes.flat[0].set_ylabel("density")
    axes.flat[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_attention(examples: dict[str, np.ndarray], path: Path, title: str = "") -> None:
    """Fig. 4: head-averaged (M, M) scores of each encoder layer, one row per model."""
    n_layers = max(len(x) for x in examples.values())
    fig = Figure(figsize=(2.6 * n_layers, 2.6 * len(examples)))
    axes = fig.subplots(len(examples), n_layers, squeeze=False)
    for r, (lab, mats) in enumerate(examples.items()):
        for li in range(n_layers):
            ax = axes[r, li]
            ax.set_xticks([])
            ax.set_yticks([])
            if li < len(mats):
                im = ax.imshow(mats[li], cmap="viridis", vmin=0, vmax=float(mats.max()))
            if r == 0:
                ax.set_title(f"Layer {li + 1}")
            if li == 0:
                ax.set_ylabel(lab)
        fig.colorbar(im, ax=list(axes[r]), fraction=0.02)
    fig.suptitle(title)
    fig.savefig(path, dpi=120)


def plot_views(curves: dict[str, dict], path: Path, iou_references: dict[str, float] | None = None) -> None:
    """Overall IoU and F-Score@1% against the number of views, one line per model; ``iou_references``
    {label: IoU} draws dashed horizontal lines on the IoU panel (e.g. shape priors that ignore the images)."""
    fig = Figure(figsize=(10, 3.6))
    axes = fig.subplots(1, 2)
    colors = _colors(curves)
    for ax, key, name in ((axes[0], "iou", "IoU"), (axes[1], "fscore", "F-Score@1%")):
        for lab, c in curves.items():
            ax.plot(c["views"], c[key], marker="o", color=colors[lab], label=lab)
        for k, (lab, y) in enumerate((iou_references or {}).items() if key == "iou" else ()):
            ax.axhline(y, color="0.35", linestyle=("--", ":", "-.")[k % 3], linewidth=1.2, label=lab)
        ax.set_xlabel("number of views")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_qualitative(rows: list[dict], path: Path, views: Sequence[int]) -> None:
    """One row per object: input view, ground truth, then each model's prediction at each view count.

    rows: ``{"name", "input" (H, W, 3), "gt" (32³), "pred": {label: {v: binary (32³)}}}``.
    """
    labels = list(rows[0]["pred"])
    cols = 2 + len(labels) * len(views)
    fig = Figure(figsize=(1.9 * cols, 2.0 * len(rows)))
    axes = fig.subplots(len(rows), cols, squeeze=False)
    for r, row in enumerate(rows):
        panels = [("input view", row["input"]), ("ground truth", render_voxels(row["gt"]))]
        panels += [(f"{lab}\n{v} view{'s' * (v != 1)}", render_voxels(row["pred"][lab][v]))
               for lab in labels for v in views]
        for c, (title, im) in enumerate(panels):
            ax = axes[r, c]
            ax.imshow(im)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(title, fontsize=8)
        axes[r, 0].set_ylabel(row["name"], fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
