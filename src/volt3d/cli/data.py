"""``volt3d data {generate,check,show,gap}``: argument parsing only."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _generate(args: argparse.Namespace) -> int:
    from volt3d.cli import check_paths
    from volt3d.data.procedural.generate import GeneratorConfig, generate_dataset, per_category_for_train

    check_paths(args, out="output directory")
    per_category = args.per_category
    if args.train_per_category is not None:
        per_category = per_category_for_train(args.train_per_category)
    out = generate_dataset(
        args.out,
        per_category=per_category,
        seed=args.seed,
        workers=args.workers,
        categories=args.categories,
        progress=args.progress,
        config=GeneratorConfig(args.shapes or args.generator, args.materials or args.generator, args.cameras),
        overwrite=args.overwrite,
    )
    print(f"wrote {out}")
    return 0


def _root(args: argparse.Namespace) -> Path:
    # The dataset root, positional or --data, as every other command spells it.
    if args.root is not None and args.data is not None and args.root != args.data:
        raise ValueError(f"two dataset roots: {args.root} and --data {args.data}; give one")
    if args.root is None and args.data is None:
        raise ValueError("no dataset root: pass ROOT (or --data ROOT)")
    from volt3d.fileio import check_path

    return check_path(args.root or args.data, "directory", "dataset root")


def _check(args: argparse.Namespace) -> int:
    from volt3d.cli import check_paths
    from volt3d.data.check import check_dataset

    check_paths(args, split_file="file")
    root = _root(args)
    problems = check_dataset(root, split_file=args.split_file, progress=args.progress)
    for problem in problems:
        print(problem)
    if problems:
        print(f"{len(problems)} problem(s) in {root}", file=sys.stderr)
        return 1
    print(f"{root}: no problems")
    return 0


def _show(args: argparse.Namespace) -> int:
    from volt3d.data.show import contact_sheet
    from volt3d.fileio import check_output_dir

    root = _root(args)
    if args.out.is_dir():
        raise IsADirectoryError(f"--out {args.out}: is a directory, expected a file name such as sheet.png")
    check_output_dir(args.out.parent, f"--out {args.out}: its folder")
    print(f"wrote {contact_sheet(root, args.model_id, args.out)}")
    return 0


def _gap(args: argparse.Namespace) -> int:
    from volt3d.cli import check_paths
    from volt3d.data.gap import gap_report
    from volt3d.fileio import check_path

    check_paths(args, real="directory", out="output directory")
    for root in args.procedural:
        check_path(root, "directory", "--procedural")
    paths = gap_report(args.real, args.procedural, args.out, per_category=args.per_category,
                       categories=args.categories)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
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
    _add_generate(sub)
    _add_check(sub)
    _add_show(sub)
    _add_gap(sub)


def _add_generate(sub: argparse._SubParsersAction) -> None:
    gen = sub.add_parser(
        "generate",
        help="write a procedural ShapeNet (13 categories) in the exact R2N2 format",
        description="Generate part-based objects of the 13 ShapeNet categories, render 24 views each "
        "(137x137 RGBA, R2N2 camera convention) and voxelise them to 32³ binvox, with a 70/10/20 "
        "ShapeNet.json split. The same arguments give the same bytes; an interrupted run resumes, a "
        "finished one is left as it is. A root holding another dataset (another split or generator, or "
        "a ShapeNet.json made by hand) is refused unless --overwrite.",
    )
    gen.add_argument("--out", type=Path, required=True, help="output root (created if needed)")
    size = gen.add_mutually_exclusive_group(required=True)
    size.add_argument("--per-category", type=int, metavar="N", help="objects per category")
    size.add_argument("--train-per-category", type=int, metavar="N",
                      help="size the set by its training split: the fewest objects per category with N in "
                           "train (2000 gives 2,857 per category, 37,141 in all: the ShapeNet-R2N2 scale)")
    gen.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default: 0)")
    gen.add_argument("--overwrite", action="store_true",
                     help="--out holds another dataset: replace it (its split file, and every object but "
                          "those these arguments would write again byte for byte, are deleted first)")
    gen.add_argument("--workers", type=int, default=2, metavar="N", help="worker processes (default: 2)")
    gen.add_argument(
        "--categories",
        nargs="+",
        default=None,
        metavar="CAT",
        help="restrict to these categories (taxonomy ids or names, e.g. chair 04379243); default: all 13",
    )
    gen.add_argument("--generator", choices=("v1", "v2"), default="v2",
                     help="generator version of both shapes and materials (default: v2, closer to real "
                          "ShapeNet; v1: the generator of the 37,154-object large set, byte for byte); see "
                          "docs/generator.md")
    gen.add_argument("--shapes", choices=("v1", "v2"), default=None,
                     help="shape grammars only, overriding --generator (v2: office, club and rocking chairs, "
                          "sectional sofas, more lamps, aeroplanes, cars, boats, benches, tables)")
    gen.add_argument("--materials", choices=("v1", "v2"), default=None,
                     help="materials only, overriding --generator (v2: wood, fabric, leather and metal "
                          "textures, flat coloured parts, per-material highlights)")
    gen.add_argument("--cameras", choices=("r2n2", "photo"), default="r2n2",
                     help="r2n2 (default): R2N2's views (elevation 25-30°, one lens); photo: the procedural "
                          "photo split, views from elevation 0-60° with lenses of 25-65°, framed as "
                          "`reconstruct` frames a photo, and each view also as a 256² JPEG in procedural "
                          "clutter with its mask (photos/); see docs/photos.md")
    gen.set_defaults(func=_generate)


def _add_check(sub: argparse._SubParsersAction) -> None:
    chk = sub.add_parser(
        "check",
        help="list every problem of a dataset root; exit 1 if there is any",
        description="Check every object of the split: missing or corrupt PNGs, wrong sizes or modes "
        "(137x137 RGBA expected), bad binvox header or dims (32³ expected), metadata lines missing or "
        "out of range, ids in the split but not on disk. Prints one line per problem and exits 1 if "
        "there is any, 0 otherwise.",
    )
    chk.add_argument("root", type=Path, nargs="?", help="dataset root holding ShapeNetRendering/ and "
                     "ShapeNetVox32/ (or --data ROOT)")
    chk.add_argument("--data", type=Path, default=None, metavar="ROOT", help="the dataset root, as a flag")
    chk.add_argument(
        "--split-file",
        type=Path,
        default=None,
        metavar="F",
        help="ShapeNet.json-format split (default: ROOT/ShapeNet.json if present, else the packaged "
        "standard split)",
    )
    chk.set_defaults(func=_check)


def _add_show(sub: argparse._SubParsersAction) -> None:
    show = sub.add_parser(
        "show",
        help="draw an object's 24 views beside its voxels (PNG contact sheet)",
        description="Write a contact sheet of one object: its renders, its voxels drawn from the "
        "camera of view 00, and view 00 with the projected voxel outline and silhouette IoU.",
    )
    show.add_argument("root", type=Path, nargs="?", help="dataset root (or --data ROOT)")
    show.add_argument("--data", type=Path, default=None, metavar="ROOT", help="the dataset root, as a flag")
    show.add_argument("model_id", metavar="MODEL_ID", help="model id, or TAXONOMY_ID/MODEL_ID if ambiguous")
    show.add_argument("--out", type=Path, required=True, help="output PNG path, e.g. sheet.png")
    show.set_defaults(func=_show)


def _add_gap(sub: argparse._SubParsersAction) -> None:
    gap = sub.add_parser(
        "gap",
        help="measure the procedural-to-real domain gap (table, JSON, figure)",
        description="Per object and per category: image statistics of the renders (size, coverage, "
        "grey level and spread, coloured fraction, texture, partial alpha), silhouette complexity and "
        "voxel shape statistics, real beside procedural. Writes OUT/gap.json, OUT/gap.md and "
        "OUT/gap.png (real views beside procedural ones).",
    )
    gap.add_argument("--real", type=Path, required=True, metavar="ROOT", help="root of the real objects")
    gap.add_argument("--procedural", type=Path, nargs="+", required=True, metavar="ROOT",
                     help="procedural root(s); the figure uses the first")
    gap.add_argument("--out", type=Path, required=True, help="output directory")
    gap.add_argument("--per-category", type=int, default=20, metavar="N",
                     help="objects read per category of each procedural root, in sorted order (default: 20)")
    gap.add_argument("--categories", nargs="+", default=None, metavar="CAT",
                     help="restrict to these categories (ids or names); default: those of --real")
    gap.set_defaults(func=_gap)
