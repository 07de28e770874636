"""Issue 12: the shipped EVolT-small, retrained on generator v2 (the default generator since issue 12).

    python experiments/fine_tune_v2.py data     # the v2 objects below (resumable)
    python experiments/fine_tune_v2.py train    # resumable: rerun it after an interruption
    python experiments/fine_tune_v2.py report   # docs/fine-tune-v2.md, results/issue12/fine_tune_v2.json

``data`` writes, with generator v2, some objects of the large set (``--per-category 2858 --seed 0``, the
split the shipped model was trained and chosen on): the first ``--train-per-category`` training objects
of each category (by sorted id, as ``common.subset_split`` takes them), the first 30 val objects and the
first ``--test-per-category`` test objects. They keep the large set's ids, views and split, so a test
object here is a test object of the v1 model's data too: its v1 version was never trained on.

``train`` starts from ``--init-from`` (the shipped v1 model by default: ``TrainConfig.init_from``) and
trains ``--steps`` steps with the one recipe (``docs/recipe.md``) on those v2 objects, validating every
1,000 steps on the 390 v2 val objects (the best of these is ``checkpoints/best``). ``--augment`` names
groups of ``sim_to_real.AUGMENT`` to switch on.

``report`` scores ``checkpoints/best`` (threshold chosen on v2 val) and the model it started from on the v2
test objects, on the same objects of the v1 large set (where they exist: ``--v1-data``), and on the seven
real objects of ``../shared/data/shapenet-r2n2-real`` (scored only, never trained on or chosen with), each
next to the category and global mean shapes of its training objects.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (  # noqa: E402
    BASE,
    DEFAULT_DATA,
    ROOT,
    SWEEP_RECORD,
    load_avg,
    load_record,
    machine,
    save_record,
    split_sizes,
)
from long_run import chosen_recipe  # noqa: E402
from sim_to_real import AUGMENT, GROUPS, REAL  # noqa: E402

LARGE = (2858, 0)  # the large set: objects per category, seed
VAL_PER_CATEGORY = 30


def cmd_data(args) -> int:
    from volt3d.data.procedural.generate import DEFAULT, generate_objects, model_id, split_indices
    from volt3d.data.procedural.shapes import FAMILIES

    n, seed = LARGE
    counts = {"train": args.train_per_category, "val": VAL_PER_CATEGORY, "test": args.test_per_category}
    indices = {
        t: sorted(
            i
            for part, k in counts.items()
            for i in sorted(split_indices(n, seed, t, part), key=lambda i, t=t: model_id(seed, t, i))[:k]
        )
        for t in FAMILIES
    }
    print(
        f"[{time.strftime('%H:%M:%S')}] {sum(map(len, indices.values()))} v2 objects -> {args.data}",
        flush=True,
    )
    generate_objects(args.data, indices, seed, DEFAULT, per_category=n, workers=args.workers, progress=False)
    print(f"[{time.strftime('%H:%M:%S')}] {split_sizes(args.data / 'ShapeNet.json')}", flush=True)
    return 0


def preprocess_of(groups: list[str]) -> dict:
    return {k: AUGMENT[k] for g in groups for k in GROUPS[g]}


def cmd_train(args) -> int:
    from volt3d.config import load_train_config
    from volt3d.engine import train

    recipe = chosen_recipe(args.sweep)
    extra = preprocess_of(args.augment)
    cfg = load_train_config(
        None,
        None,
        {
            **BASE,
            **recipe,
            "preprocess": {**BASE["preprocess"], **extra},
            "model": "evolt",
            "data_root": str(args.data),
            "out_dir": str(args.run),
            "init_from": args.init_from,
            "max_steps": args.steps,
            "epochs": 10_000,
            "val_every": 10_000,
            "val_every_steps": 1000,
            "seed": args.seed,
            "progress": False,
            "log_every": 100,
        },
    )
    path = args.run / "fine_tune.json"
    record = load_record(path)
    record.setdefault("sessions", []).append(
        {"start": time.strftime("%Y-%m-%d %H:%M:%S"), "load": load_avg()}
    )
    record.update(
        recipe=recipe,
        steps=args.steps,
        init_from=args.init_from,
        augment=extra,
        machine=machine(),
        split=split_sizes(args.data / "ShapeNet.json"),
        command=" ".join(sys.argv),
    )
    save_record(path, record)
    train(cfg, resume=True, command="python " + " ".join(sys.argv))
    record["sessions"][-1]["end"] = time.strftime("%Y-%m-%d %H:%M:%S")
    save_record(path, record)
    return 0


def cmd_report(args) -> int:
    raise SystemExit("report: not written yet")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=("data", "train", "report"))
    p.add_argument("--data", type=Path, default=ROOT / "data" / "procedural-13-v2", help="the v2 objects")
    p.add_argument("--v1-data", type=Path, default=DEFAULT_DATA, help="report: the v1 large set")
    p.add_argument("--run", type=Path, default=ROOT / "runs" / "fine-tune-v2" / "evolt-small")
    p.add_argument("--sweep", type=Path, default=SWEEP_RECORD)
    p.add_argument("--init-from", default="evolt-small", help="train: the checkpoint to start from")
    p.add_argument(
        "--augment", nargs="*", default=[], choices=list(GROUPS), help="train: augmentation groups"
    )
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-per-category", type=int, default=1000)
    p.add_argument("--test-per-category", type=int, default=100)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--real", type=Path, default=REAL)
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "fine-tune-v2.md")
    p.add_argument("--record", type=Path, default=ROOT / "results" / "issue12" / "fine_tune_v2.json")
    args = p.parse_args()
    return {"data": cmd_data, "train": cmd_train, "report": cmd_report}[args.command](args)


if __name__ == "__main__":
    raise SystemExit(main())
