"""Issue 11, item 4: put the long run's best checkpoint into the package as ``evolt-small``.

    python experiments/ship.py --run runs/long/evolt-small --data DATA

Copies ``RUN/checkpoints/best`` to ``src/volt3d/pretrained/evolt-small.safetensors`` + ``.json`` (fp32, as
trained) and records in the meta where it came from: the data (the command that makes it and its sha256),
the recipe, the steps and the evaluation figures of ``RUN/long_run.json``. The machine-local paths of the
run's config (data root, split file, run directory) are replaced by what remakes them.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import DEFAULT_DATA, ROOT, load_record  # noqa: E402

DATA_COMMAND = "volt3d data generate --out DATA --per-category 2858 --seed 0 --workers 2"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, default=ROOT / "runs" / "long" / "evolt-small")
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--name", default="evolt-small")
    args = p.parse_args()

    from volt3d.paper.runner import dataset_checksum

    record = load_record(args.run / "long_run.json")
    sha = record.get("data_sha256") or dataset_checksum(args.data)
    best = args.run / "checkpoints" / "best"
    meta = json.loads((best / "meta.json").read_text())
    cfg = meta["config"]
    cfg.update(
        data_root="DATA",
        split_file="DATA/ShapeNet.json, val cut to its first 30 ids per category",
        out_dir=f"runs/long/{args.name}",
    )
    sub = record["evaluations"]["subset"]["per_view"]
    full = record["evaluations"].get("full", {}).get("per_view", {})
    meta["pretrained"] = {
        "name": args.name,
        "data": {"command": DATA_COMMAND, "sha256": sha, "split": record["split"]},
        "recipe": record["recipe"],
        "step": meta["step"],
        "test": {
            "full": {v: {k: full[v][k] for k in ("n", "iou", "iou_class_mean", "fscore")} for v in full},
            "subset": {v: {k: sub[v][k] for k in ("n", "iou", "fscore")} for v in sub},
        },
        "card": "docs/pretrained.md",
    }
    dst = ROOT / "src" / "volt3d" / "pretrained"
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(best / "model.safetensors", dst / f"{args.name}.safetensors")
    (dst / f"{args.name}.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(
        f"shipped {best} (step {meta['step']}) as {dst / args.name}.safetensors "
        f"({(dst / f'{args.name}.safetensors').stat().st_size / 2**20:.1f} MiB)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
