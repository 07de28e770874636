"""Segmenters on real furniture and vehicle meshes that no segmenter trained or was chosen on: the test
objects of ``experiments/sweethome.py`` (Sweet Home 3D's models, one in ten by the hash of its id), over
the held-out photographs and props of ``backgrounds-2`` and in procedural scenes.

    python experiments/sweethome.py --src runs/photos/bg-src --out runs/sweethome
    python experiments/segmenter_meshes.py --weights stage5=runs/photos/segmenter-5.safetensors \\
        stage6=runs/photos/segmenter-6.safetensors          # results/segmenter/meshes.json
    python experiments/segmenter_meshes.py --weights stage6=... stage7=runs/photos/segmenter-7.safetensors \\
        --backgrounds runs/photos/backgrounds-salient --out results/segmenter/meshes-salient.json
    python experiments/segmenter_meshes.py --weights ... --close --out results/segmenter/meshes-9.json
    python experiments/segmenter_meshes.py --decide results/segmenter/decide-*.json --shipped stage8

Each record keeps every composite's IoU (``ious``), so ``--decide RECORDS`` judges every other row of
the records against ``--shipped`` by the paired rule of ``volt3d.compare`` (the sets of all the records
together; Bonferroni's z for the number of candidates), without scoring anything.

Each segmenter is run through the user's path (``volt3d.segment.Segmenter``: the mirror average, then the
colour refinement at ``volt3d.segment.COLOUR`` or, for the ``, no colour`` rows, none; the cleaning) on
the same composites (``volt3d.segment_train.sample``, seed ``--seed``), thresholded at 0.5.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, load_avg, machine  # noqa: E402

RUNS = ROOT / "runs"
OUT = ROOT / "results" / "segmenter" / "meshes.json"


def grey_sample(files: list[Path], rng: np.random.Generator, photos: list[np.ndarray],
                props: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """A composite as ``segment_train.sample`` makes over a photograph, but the object grey (the white and
    grey of untextured models) and the photograph grey too: the hardest pairing of the two."""
    from volt3d.data.procedural import clutter
    from volt3d.data.r2n2 import read_png_rgba
    from volt3d.segment import SIDE
    from volt3d.segment_train import grey

    obj, *others = (read_png_rgba(files[int(i)]) for i in rng.choice(len(files), 3, replace=False))
    obj = clutter.recolour(obj, rng, kind="grey")
    photo = grey(photos[int(rng.integers(len(photos)))])
    extra = [props[int(i)] for i in rng.integers(len(props), size=rng.integers(4))]
    rgb, cover = clutter.compose(obj, rng, SIDE, others, background=photo, props=extra, close=0.5)
    return clutter.jpeg(np.ascontiguousarray(rgb), 90), cover


def decide(records: list[Path], shipped: str) -> dict:
    """Every row but ``shipped`` judged against it over the sets of all ``records`` (a set's name is
    prefixed by its record's backgrounds: give each record its own --seed, so that no set is counted
    twice), Bonferroni's z for their number."""
    from volt3d.compare import verdict, z_for

    scores: dict[str, dict[str, list[float]]] = {}
    for path in records:
        rec = json.loads(path.read_text())
        if "ious" not in rec:
            raise ValueError(f"{path}: no per-composite IoUs ('ious'); score it again with this script")
        tag = rec.get("backgrounds", "backgrounds-2")
        for row, sets in rec["ious"].items():
            for key, values in sets.items():
                scores.setdefault(row, {})[f"{tag}: {key}"] = values
    if shipped not in scores:
        raise ValueError(f"--shipped {shipped!r} is not a row of {', '.join(map(str, records))}")
    rivals = [r for r in scores if r != shipped and not r.endswith(", no colour")]
    z = z_for(max(len(rivals), 1))
    return {"shipped": shipped, "records": [str(r) for r in records], "z": z,
            "verdicts": {r: verdict(scores[shipped], scores[r], z=z) for r in rivals}}


def main(argv: list[str] | None = None) -> int:
    from volt3d.segment import COLOUR, Segmenter, load
    from volt3d.segment_train import read_backgrounds, read_props, sample, view_files

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--weights", nargs="+", metavar="NAME=FILE",
                   help="the segmenters to score (not with --decide)")
    p.add_argument("--meshes", type=Path, default=RUNS / "sweethome")
    p.add_argument("--backgrounds", type=Path, default=RUNS / "photos" / "backgrounds-2")
    p.add_argument("--samples", type=int, default=256)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--out", type=Path, default=OUT, help="the record to write")
    p.add_argument("--grey", action="store_true",
                   help="also a set of grey objects (clutter.recolour grey) over grey held-out photographs, "
                        "drawn after the others")
    p.add_argument("--colour-only", action="store_true",
                   help="only the shipped path (the colour refinement on), not the ', no colour' rows")
    p.add_argument("--decide", nargs="+", type=Path, metavar="RECORD",
                   help="judge the rows of these records against --shipped (volt3d.compare) and print it")
    p.add_argument("--shipped", default="stage8", metavar="NAME", help="the row --decide judges against")
    p.add_argument("--close", action="store_true",
                   help="also a set over close-ups of the held-out photographs (clutter.photo_crop), drawn "
                        "after the others, which stay the same")
    a = p.parse_args(argv)
    if a.decide:
        print(json.dumps(decide(a.decide, a.shipped), indent=1))
        return 0
    if not a.weights:
        p.error("--weights NAME=FILE ... is required (or --decide RECORD ...)")
    files = view_files([a.meshes / "data-photo", a.meshes / "data-r2n2"], "test")
    photos, props = read_backgrounds(a.backgrounds / "val"), read_props(a.backgrounds / "props" / "val")
    rng = np.random.default_rng(a.seed)
    sets = {"over held-out photographs": [sample(files, rng, photos=photos, photo_share=1.0, props=props)
                                          for _ in range(a.samples)],
            "procedural scenes": [sample(files, rng) for _ in range(a.samples)]}
    if a.close:
        sets["over close-ups of held-out photographs"] = [
            sample(files, rng, photos=photos, photo_share=1.0, props=props, close=1.0)
            for _ in range(a.samples)]
    if a.grey:
        sets["grey objects over grey held-out photographs"] = [grey_sample(files, rng, photos, props)
                                                              for _ in range(a.samples)]
    record = {"machine": machine(), "load": load_avg(), "command": "python " + " ".join(sys.argv),
              "test objects": len({f.parent.parent.name for f in files}), "samples": a.samples,
              "backgrounds": a.backgrounds.name, "rows": {}, "ious": {}}
    for spec in a.weights:
        name, path = spec.split("=", 1)
        net = load(path).net
        for colour, label in ((COLOUR, name),) + (() if a.colour_only else ((0.0, f"{name}, no colour"),)):
            seg, row = Segmenter(net, colour=colour), {}
            for key, pairs in sets.items():
                ious = []
                for rgb, cover in pairs:
                    pred, truth = seg(rgb)[0] > 0.5, cover > 0.5
                    ious.append((pred & truth).sum() / max(int((pred | truth).sum()), 1))
                row[key] = round(float(np.mean(ious)), 4)
                record["ious"].setdefault(label, {})[key] = [round(float(v), 4) for v in ious]
            record["rows"][label] = row
            print(label, json.dumps(row), flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
