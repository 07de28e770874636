"""Test-time augmentation of the shipped segmenter, measured on its validation composites (docs/segmenter.md).

    python experiments/photos.py data                      # runs/photos/data-photo, runs/photos/data-r2n2
    python experiments/backgrounds.py --src runs/photos/bg-src --out runs/photos/backgrounds-2
    python experiments/segmenter_tta.py                    # results/segmenter/test-time-augmentation.json

Each variant averages the segmenter's probabilities over input sizes (the composites are 192²; other sizes
are resized there and back) and, where marked, over the mirror image (``volt3d.segment.predict(flip=True)``),
then thresholds at 0.5. Sets: ``volt3d.segment_train.validation_sets`` of seed 3 (procedural scenes; the
held-out photographs of ``backgrounds-2`` with held-out props; the same recoloured): validation data,
never the photo evaluation's photographs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, load_avg, machine  # noqa: E402

RUNS = ROOT / "runs" / "photos"
OUT = ROOT / "results" / "segmenter" / "test-time-augmentation.json"
# name -> [(input side, with the mirror image)], averaged
VARIANTS = {"plain": [(192, False)], "flip": [(192, True)], "256": [(256, False)], "160": [(160, False)],
            "flip+256": [(192, True), (256, True)], "flip+160": [(192, True), (160, True)],
            "three": [(160, True), (192, True), (256, True)]}


@torch.inference_mode()
def probabilities(net, x: torch.Tensor, parts: list[tuple[int, bool]]) -> torch.Tensor:
    from volt3d.segment import predict

    h, w = x.shape[-2:]
    out = 0
    for side, flip in parts:
        y = x if side == h else F.interpolate(x, size=(side, side), mode="bilinear", align_corners=False)
        p = predict(net, y, flip)
        out = out + (p if side == h else F.interpolate(p, size=(h, w), mode="bilinear", align_corners=False))
    return out / len(parts)


def main() -> int:
    from volt3d.segment import load, normalise
    from volt3d.segment_train import validation_sets

    net = load().net.eval()
    vals = validation_sets([RUNS / "data-photo", RUNS / "data-r2n2"], 3, 256, RUNS / "backgrounds-2")
    record = {"machine": machine(), "load": load_avg(), "command": "python " + " ".join(sys.argv)}
    for name, parts in VARIANTS.items():
        record[name] = {}
        for key, (rgb, cover) in vals.items():
            ious = []
            for i in range(0, len(rgb), 32):
                pred = probabilities(net, normalise(rgb[i:i + 32]), parts)[:, 0] > 0.5
                truth = cover[i:i + 32] > 0.5
                ious.append(((pred & truth).sum((1, 2)) / (pred | truth).sum((1, 2)).clamp(min=1)).numpy())
            record[name][key] = round(float(np.concatenate(ious).mean()), 4)
        print(name, record[name], flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
