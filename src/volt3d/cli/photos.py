"""``volt3d photos``: the photo evaluations of docs/photos.md (make the real-photo set; score a model)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from volt3d import DEFAULT_MODEL

MAKE_HELP = """\
Paste views of the real objects of an R2N2-layout root (its test split) onto random crops of the
photographs bundled with scikit-image, the object about half the frame, and save them as RGB JPEGs
(no alpha) with their true masks and a manifest.json. The photographs are for evaluation only: never
train on them or choose a checkpoint with them.
"""

EVALUATE_HELP = """\
Reconstruct each object from its photos (no mask, no alpha: the shipped segmenter cuts the object
out, as in `volt3d reconstruct`) and from the same views as clean renders, and score both against
its voxels: IoU at the checkpoint's threshold, F-Score@1 %, and the segmentation's mask IoU.
Either --set (made by `volt3d photos make-real`) or --photo-root (a root written by `volt3d data
generate --cameras photo`; its test objects, 24 photos each; with --r2n2-root, the clean views are
the same objects from R2N2 cameras: the same generator and seed without --cameras photo).
"""


def _make(args: argparse.Namespace) -> int:
    from volt3d.photos import make_real_set

    out = make_real_set(args.real, args.out, views=args.views, seed=args.seed)
    print(f"wrote {out}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from volt3d.fileio import atomic_write_json
    from volt3d.inference import load
    from volt3d.photos import photo_split_objects, real_set_objects, score_objects, summary

    if (args.set is None) == (args.photo_root is None):
        raise SystemExit("volt3d photos evaluate: error: give one of --set or --photo-root")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
    objects = real_set_objects(args.set) if args.set is not None else \
        photo_split_objects(args.photo_root, args.r2n2_root, views=args.views, per_category=args.per_category)
    rec = load(args.checkpoint, device=args.device)
    rows = score_objects(rec, objects)
    result = {"checkpoint": str(args.checkpoint), "summary": summary(rows), "objects": rows}
    s = result["summary"]
    print(f"{s['objects']} objects: IoU from photos {s['iou_photo']:.4f}, from clean views "
          f"{s['iou_clean']:.4f} ({s['photo_over_clean']:.3f} of it); F-Score@1% {s['fscore_photo']:.4f} / "
          f"{s['fscore_clean']:.4f}; mask IoU {s['mask_iou']:.4f}; {s['unsure_views']} views flagged unsure")
    if args.out is not None:
        atomic_write_json(args.out, result)
        print(f"wrote {args.out}")
    else:
        print(json.dumps(s, indent=1))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``volt3d photos make-real`` and ``volt3d photos evaluate``."""
    photos = subparsers.add_parser("photos", help="evaluate reconstruction from photos, with ground truth",
                                   description="The photo evaluations of docs/photos.md.")
    photos.set_defaults(func=lambda _args: photos.print_help() or 2)
    sub = photos.add_subparsers(dest="photos_command", metavar="SUBCOMMAND")
    make = sub.add_parser("make-real", help="real objects pasted on real photographs (evaluation only)",
                          description=MAKE_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    make.add_argument("--real", type=Path, default=Path("../shared/data/shapenet-r2n2-real"),
                      help="R2N2-layout root of the real objects (default: %(default)s)")
    make.add_argument("--out", type=Path, required=True, help="folder to write the set into")
    make.add_argument("--views", type=int, default=3, help="photos per object (default 3)")
    make.add_argument("--seed", type=int, default=0)
    make.set_defaults(func=_make)
    ev = sub.add_parser("evaluate", help="score a checkpoint on a photo set", description=EVALUATE_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ev.add_argument("--checkpoint", default=DEFAULT_MODEL,
                    help=f"checkpoint or shipped model (default {DEFAULT_MODEL})")
    ev.add_argument("--set", type=Path, default=None, help="a set made by `volt3d photos make-real`")
    ev.add_argument("--photo-root", type=Path, default=None, help="a root of `data generate --cameras photo`")
    ev.add_argument("--r2n2-root", type=Path, default=None, help="the same objects with R2N2 cameras")
    ev.add_argument("--views", type=int, default=24, help="photos per object of --photo-root (default 24)")
    ev.add_argument("--per-category", type=int, default=None, help="the first N test objects per category")
    ev.add_argument("--device", default="auto")
    ev.add_argument("--out", type=Path, default=None, help="write every figure to this JSON file")
    ev.set_defaults(func=_evaluate)
