"""What framing a view as a photo costs a model, part by part, on procedural R2N2-camera objects.

    python experiments/framing.py --root runs/photos/data-r2n2 --checkpoint evolt-small \
        --out results/photos/framing.json

``volt3d reconstruct`` frames each photo (``volt3d.data.framing.frame_object``): the object's box moved to
the centre and scaled to a longest side of 93/137. This scores the first 3 R2N2 views of each val object
(procedural: no reserved object) given as rendered, framed, and with each half of the framing alone (the
box centred at its own scale; scaled about the image centre at its own place), at the model's threshold.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import load_avg, machine  # noqa: E402

from volt3d import metrics  # noqa: E402
from volt3d.data.binvox import read_binvox  # noqa: E402
from volt3d.data.framing import OBJECT_FILL, frame_object  # noqa: E402
from volt3d.data.r2n2 import load_split, read_png_rgba  # noqa: E402
from volt3d.inference import load  # noqa: E402


def _box(rgba: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(rgba[..., 3] > 127)
    return xs.min(), xs.max() + 1, ys.min(), ys.max() + 1


def _affine(rgba: np.ndarray, scale: float, dx: float, dy: float) -> np.ndarray:
    """Scale about the image centre by ``scale``, then shift by (dx, dy) px."""
    c, a = rgba.shape[0] / 2, 1 / scale
    coeffs = (a, 0, c - a * (c + dx), 0, a, c - a * (c + dy))
    return np.asarray(Image.fromarray(rgba, "RGBA").transform(rgba.shape[1::-1], Image.AFFINE, coeffs,
                                                              Image.BILINEAR))


def centred(rgba: np.ndarray) -> np.ndarray:
    x0, x1, y0, y1 = _box(rgba)
    return _affine(rgba, 1.0, rgba.shape[1] / 2 - (x0 + x1) / 2, rgba.shape[0] / 2 - (y0 + y1) / 2)


def scaled(rgba: np.ndarray) -> np.ndarray:
    x0, x1, y0, y1 = _box(rgba)
    return _affine(rgba, OBJECT_FILL * rgba.shape[0] / max(x1 - x0, y1 - y0), 0.0, 0.0)


MODES = {"as rendered": lambda r: r, "framed (reconstruct)": frame_object, "centred only": centred,
         "scaled only": scaled}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--checkpoint", default="evolt-small")
    p.add_argument("--split", default="val")
    p.add_argument("--views", type=int, default=3)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    rec = load(args.checkpoint)
    scores: dict[str, list[float]] = {m: [] for m in MODES}
    fills = []
    for entry in load_split(args.root / "ShapeNet.json"):
        for mid in entry[args.split]:
            obj = args.root / "ShapeNetRendering" / entry["taxonomy_id"] / mid / "rendering"
            views = [read_png_rgba(f) for f in sorted(obj.glob("*.png"))[:args.views]]
            fills += [max(b[1] - b[0], b[3] - b[2]) / v.shape[0] for v in views for b in [_box(v)]]
            vox = args.root / "ShapeNetVox32" / entry["taxonomy_id"] / mid / "model.binvox"
            gt = read_binvox(vox).occupancy
            for mode, f in MODES.items():
                x = rec.model_input(rec.prepare([f(v) for v in views], framing="keep", warn=False))
                iou = metrics.iou_batch(rec.predict(x)[None], gt[None], [rec.threshold])
                scores[mode].append(float(iou[0, 0]))
    out = {"command": "python " + " ".join(sys.argv), "machine": machine(), "load": load_avg(),
           "checkpoint": args.checkpoint, "objects": len(scores["as rendered"]), "views": args.views,
           "object_fill": {"mean": float(np.mean(fills)), "std": float(np.std(fills))},
           "iou": {m: round(float(np.mean(v)), 4) for m, v in scores.items()}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["iou"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
