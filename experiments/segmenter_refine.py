"""The colour refinement of the shipped segmenter (``volt3d.segment.refine``), measured on its validation
composites (docs/segmenter.md).

    python experiments/photos.py data                      # runs/photos/data-photo, runs/photos/data-r2n2
    python experiments/backgrounds.py --src runs/photos/bg-src --out runs/photos/backgrounds-2
    python experiments/segmenter_refine.py                 # results/segmenter/refine.json

Each weight of the colour model is run through the user's path (``volt3d.segment.Segmenter``: the mirror
average, the refinement, the cleaning), thresholded at 0.5 and scored against the composite's coverage.
Sets: ``volt3d.segment_train.validation_sets`` of seed 5 (procedural scenes; the held-out photographs of
``backgrounds-2`` with held-out props; the same recoloured), split in two halves: the weight is chosen on
the first (``choose``: the smallest weight within ``TIE`` of the best mean) and the second (``confirm``)
says whether the gain holds. Validation data only,
never the photo evaluation's photographs.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, load_avg, machine  # noqa: E402

RUNS = ROOT / "runs" / "photos"
OUT = ROOT / "results" / "segmenter" / "refine.json"
WEIGHTS = (0.0, 0.3, 0.5, 0.8, 1.2)


TIE = 0.005  # a weight within this of the best mean on the first halves is as good: the smallest is taken


def chosen(record: dict, sets: list[str]) -> str:
    """The smallest weight whose mean IoU over the first halves of ``sets`` is within ``TIE`` of the best
    (the network's own map is trusted over the colours where they tie)."""
    means = {w: float(np.mean([r[k]["choose"] for k in sets])) for w, r in record["weights"].items()}
    best = max(means.values())
    return min((w for w, m in means.items() if m >= best - TIE), key=float)


def main() -> int:
    from volt3d.segment import Segmenter, load
    from volt3d.segment_train import validation_sets

    net = load().net.eval()
    vals = validation_sets([RUNS / "data-photo", RUNS / "data-r2n2"], 5, 256, RUNS / "backgrounds-2")
    record = {"machine": machine(), "load": load_avg(), "command": "python " + " ".join(sys.argv),
              "sets": {k: len(v[0]) for k, v in vals.items()}, "weights": {}}
    for weight in WEIGHTS:
        seg, row, spent = Segmenter(net, colour=weight), {}, 0.0
        for key, (rgb, cover) in vals.items():
            ious = []
            for image, truth in zip(rgb.numpy(), cover.numpy() > 0.5, strict=True):
                start = time.perf_counter()
                pred = seg(image)[0] > 0.5
                spent += time.perf_counter() - start
                ious.append((pred & truth).sum() / max(int((pred | truth).sum()), 1))
            half = len(ious) // 2
            row[key] = {"choose": round(float(np.mean(ious[:half])), 4),
                        "confirm": round(float(np.mean(ious[half:])), 4)}
        row["ms_per_image"] = round(1000 * spent / sum(len(v[0]) for v in vals.values()), 2)
        record["weights"][str(weight)] = row
        print(weight, json.dumps(row), flush=True)
    record["chosen"] = chosen(record, list(vals))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(record, indent=1) + "\n")
    print("chosen on the first halves:", record["chosen"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
