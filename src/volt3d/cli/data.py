"""``volt3d data {generate,check,show}``: argument parsing only."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _generate(args: argparse.Namespace) -> int:
    from volt3d.data.procedural.generate import generate_dataset, per_category_for_train

    per_category = args.per_category
    if args.train_per_category is not None:
        per_category = per_category_for_train(args.train_per_category)
    out = generate_dataset(
        args.out,
        per_category=per_category,
        seed=args.seed,
        workers=args.workers,
        categories=args.categories,
        progress=not args.quiet,
    )
    print(f"wrote {out}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from volt3d.data.check import check_dataset

    problems = check_dataset(args.root, split_file=args.split_file, progress=not args.quiet)
    for problem in problems:
        print(problem)
    if problems:
        print(f"{len(problems)} problem(s) in {args.root}", file=sys.stderr)
        return 1
    print(f"{args.root}: no problems")
    return 0


def _show(args: argparse.Namespace) -> int:
    from volt3d.data.show import contact_sheet

    print(f"wrote {contact_sheet(args.root, args.model_id, args.out)}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``volt3d data`` and its subcommands."""
    data = subparsers.add_parser(
        "data",
        help="generate, check and inspect ShapeNet-R2N2-format datasets",
        description="Datasets in the ShapeNet-R2N2 layout: ShapeNetRendering/<taxonomy>/<model>/rendering/"
        "{00..23}.png + rendering_metadata.txt, ShapeNetVox32/<taxonomy>/<model>/model.binvox, "
        "and a ShapeNet.json-format split file.",
    )
    data.set_defaults(func=lambda _args: data.print_help() or 2)
    sub = data.add_subparsers(dest="data_command", metavar="SUBCOMMAND")

    gen = sub.add_parser(
        "generate",
        help="write a procedural ShapeNet (13 categories) in the exact R2N2 format",
        description="Generate part-based objects of the 13 ShapeNet categories, render 24 views each "
        "(137x137 RGBA, R2N2 camera convention) and voxelise them to 32³ binvox, with a 70/10/20 "
        "ShapeNet.json split. The same arguments give the same bytes; an interrupted run resumes.",
    )
    gen.add_argument("--out", type=Path, required=True, help="output root (created if needed)")
    size = gen.add_mutually_exclusive_group(required=True)
    size.add_argument("--per-category", type=int, metavar="N", help="objects per category")
    size.add_argument("--train-per-category", type=int, metavar="N",
                      help="size the set by its training split: the fewest objects per category with N in "
                           "train (2000 gives 2,857 per category, 37,141 in all: the ShapeNet-R2N2 scale)")
    gen.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default: 0)")
    gen.add_argument("--workers", type=int, default=1, metavar="W", help="worker processes (default: 1)")
    gen.add_argument(
        "--categories",
        nargs="+",
        default=None,
        metavar="CAT",
        help="restrict to these categories (taxonomy ids or names, e.g. chair 04379243); default: all 13",
    )
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    gen.set_defaults(func=_generate)

    chk = sub.add_parser(
        "check",
        help="list every problem of a dataset root; exit 1 if there is any",
        description="Check every object of the split: missing or corrupt PNGs, wrong sizes or modes "
        "(137x137 RGBA expected), bad binvox header or dims (32³ expected), metadata lines missing or "
        "out of range, ids in the split but not on disk. Prints one line per problem and exits 1 if "
        "there is any, 0 otherwise.",
    )
    chk.add_argument("root", type=Path, help="dataset root holding ShapeNetRendering/ and ShapeNetVox32/")
    chk.add_argument(
        "--split-file",
        type=Path,
        default=None,
        metavar="F",
        help="ShapeNet.json-format split (default: ROOT/ShapeNet.json if present, else the packaged "
        "standard split)",
    )
    chk.add_argument("--quiet", action="store_true", help="no progress bar")
    chk.set_defaults(func=_check)

    show = sub.add_parser(
        "show",
        help="draw an object's 24 views beside its voxels (PNG contact sheet)",
        description="Write a contact sheet of one object: its renders, its voxels drawn from the "
        "camera of view 00, and view 00 with the projected voxel outline and silhouette IoU.",
    )
    show.add_argument("root", type=Path, help="dataset root")
    show.add_argument("model_id", metavar="MODEL_ID", help="model id, or TAXONOMY_ID/MODEL_ID if ambiguous")
    show.add_argument("--out", type=Path, required=True, help="output PNG path, e.g. sheet.png")
    show.set_defaults(func=_show)
