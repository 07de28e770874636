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

DATA_COMMAND = "volt3d data generate --out DATA --per-category 2858 --seed 0 --workers 2 --generator v1"


def card_header(name: str, weights: Path) -> list[str]:
    """The first lines of the model card: how to load the model, its file, what it is."""
    return [
        f"# The shipped model: `{name}`",
        "",
        f'`volt3d.load("{name}")`, or `--checkpoint {name}` for `evaluate`, `analyze`,',
        "`reconstruct` and `app`; `volt3d reconstruct` and `volt3d app` use it when no `--checkpoint`",
        "is given.",
        f"File: `src/volt3d/pretrained/{weights.name}` ({weights.stat().st_size / 2**20:.1f} MiB, fp32",
        "safetensors) and its `.json` meta (the training config, the val threshold, the figures below).",
        "",
        "## What it is",
        "",
        "EVolT at the small preset: the paper's architecture at reduced size (128² input, small CNN with a",
        "patchify stem, d = 128, 4 encoder blocks with MH-DEAtt/DiView, 2 decoder blocks, N = 64 queries of",
        "8³; 1.97M parameters; `docs/models.md`).",
        "",
    ]


def write_card(meta: dict, record: dict, path: Path, weights: Path) -> None:
    """docs/pretrained.md: where the model comes from and what it scores, from the long run's record."""
    from common import md_table

    pre = meta["pretrained"]
    ev, pri = record["evaluations"], record["priors"]
    sub, full = ev["subset"]["per_view"], ev.get("full", {}).get("per_view", {})
    names = {c: d["name"] for c, d in sub["24"]["per_category"].items()}
    rec = ", ".join(f"{k}={v}" for k, v in pre["recipe"].items() if k != "model")
    views = sorted(sub, key=int)
    text = [
        *card_header(pre["name"], weights),
        "## Data",
        "",
        f"The large procedural set, `{pre['data']['command']}`: 37,154 objects,",
        f"{pre['data']['split']['train']:,} train / 3,718 val / 7,436 test (2,000 / 286 / 572 per category,",
        "13 categories). sha256 of its files (sorted relative paths and bytes,",
        f"`volt3d.paper.runner.dataset_checksum`): `{pre['data']['sha256']}`. 5.0 GB; 21 min to",
        "generate on the 2-core machine. The objects are procedural, written in the ShapeNet-R2N2 layout and",
        "camera convention; no ShapeNet shape, texture or render is in the data or the weights.",
        "",
        "## Recipe",
        "",
        f"{rec}; batch 16, a view count drawn from [2, 8] each step, BCE + Dice, AdamW (wd 0.05), bf16",
        f"autocast, linear warm-up then cosine decay over {record['steps']:,} steps. The learning rate was",
        "chosen on val (`docs/recipe.md`). The checkpoint is the best of the validations every 1,000 steps",
        f"(val IoU at 8 views, 390 val objects): step {pre['step']:,}. Learning curve: `docs/long-run.md`.",
        "",
        "## Figures (procedural test split; threshold chosen on val)",
        "",
    ]
    if full:
        text += [
            md_table(
                ["", "objects", "IoU", "F-Score@1%"],
                [
                    ["EVolT-small, 24 views", full["24"]["n"], full["24"]["iou"], full["24"]["fscore"]],
                    ["EVolT-small, 1 view", full["1"]["n"], full["1"]["iou"], full["1"]["fscore"]],
                    [
                        "category mean shape (category given)",
                        full["24"]["n"],
                        pri["full"]["category"]["iou"],
                        "-",
                    ],
                    ["global mean shape", full["24"]["n"], pri["full"]["global"]["iou"], "-"],
                ],
            ),
            "",
        ]
    text += [
        f"Per view count, on a balanced test subset ({sub['24']['n']} objects, 100 per category):",
        "",
        md_table(
            ["views", *views],
            [["IoU", *[sub[v]["iou"] for v in views]], ["F-Score@1%", *[sub[v]["fscore"] for v in views]]],
        ),
        "",
        "Per category (same subset), next to the category mean shape scored on the same objects:",
        "",
        md_table(
            ["category", "IoU 24 views", "IoU 1 view", "category prior", "F-Score 24 views"],
            [
                [
                    names[c],
                    d["iou"],
                    sub["1"]["per_category"][c]["iou"],
                    pri["subset"]["category"]["per_category"][c],
                    d["fscore"],
                ]
                for c, d in sub["24"]["per_category"].items()
            ],
        ),
        "",
        record.get("card_notes", ""),
        "## Licence",
        "",
        "The weights are released under the package's licence (MIT). The training data is generated by",
        "volt3d's own code and contains no third-party shapes, textures or renders.",
        "",
    ]
    path.write_text("\n".join(text) + "\n")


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
    write_card(meta, record, ROOT / "docs" / "pretrained.md", dst / f"{args.name}.safetensors")
    print(
        f"shipped {best} (step {meta['step']}) as {dst / args.name}.safetensors "
        f"({(dst / f'{args.name}.safetensors').stat().st_size / 2**20:.1f} MiB)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
