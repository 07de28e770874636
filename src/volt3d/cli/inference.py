"""``volt3d reconstruct`` (own images -> .glb/.obj/.ply/.binvox/.npy) and ``volt3d app`` (web page)."""

from __future__ import annotations

import argparse
import os
import warnings
from pathlib import Path

from volt3d import DEFAULT_MODEL

# volt3d.inference's FORMATS, MAX_VIEWS, METHODS and volt3d.images' MAX_PIXELS, MAX_FILE_BYTES, repeated so
# that building the parser does not import torch, trimesh or scipy.
FORMATS = (".glb", ".obj", ".ply", ".binvox", ".npy")
MAX_VIEWS = 64
METHODS = ("marching_cubes", "cubes")
MAX_PIXELS = 50_000_000
MAX_FILE_BYTES = 64 * 2**20
MAX_PIXELS_ENV = "VOLT3D_MAX_PIXELS"  # the default of reconstruct --max-pixels; read by max_pixels() only

RECONSTRUCT_HELP = """\
Reconstruct one object from 1 to --max-views images of it (any size; PNG, JPEG, WebP, ...).

Each image is masked (its --mask if one is given, which replaces the image's alpha channel, with a
note; else its alpha channel; else found by the shipped segmenter, trained on procedural clutter,
or on a plain background matted from the border colour; a mask it is unsure of is warned about,
per image: check it, or give --mask), cropped to the object
with a margin and padded square so the object is framed as in the ShapeNet-R2N2 renders, then
preprocessed as the checkpoint's test images were. The output format follows the extension of
--out: .glb .obj .ply (a watertight mesh in the unit cube, +Y up), .binvox (occupancy > T),
.npy (the (32, 32, 32) occupancy probabilities, indexed [x, y, z]).

Images of more than --max-pixels pixels (default 50,000,000, or the environment variable
VOLT3D_MAX_PIXELS) are refused before they are decoded.

examples:
  volt3d reconstruct photo1.jpg photo2.jpg --out chair.glb       (the shipped default model)
  volt3d reconstruct --checkpoint runs/demo/evolt-small photo1.jpg photo2.jpg --out chair.glb
"""

APP_HELP = """\
Serve a web page (Gradio) on which images are uploaded, reconstructed and shown in a 3D viewer,
with the views as the model saw them and downloads (.glb, .obj, .binvox). Runs offline:
no analytics, no share link; files are written only to a temporary directory of its own.

examples:
  volt3d app                                                      (the shipped default model)
  volt3d app --checkpoint runs/demo/evolt-small --data runs/demo/data
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    from volt3d.cli import CHECKPOINT_HELP, DEVICE_HELP, THREADS_HELP, deprecated_alias

    raw = argparse.RawDescriptionHelpFormatter
    p = subparsers.add_parser("reconstruct", help="reconstruct an object from your own images",
                              description=RECONSTRUCT_HELP, formatter_class=raw)
    p.add_argument("images", nargs="+", metavar="IMG", help="images of one object (1 to --max-views)")
    p.add_argument("--checkpoint", default=DEFAULT_MODEL, metavar="CKPT", help=CHECKPOINT_HELP)
    p.add_argument("--out", required=True, metavar="OBJECT", help=f"output file: {' '.join(FORMATS)}")
    p.add_argument("--threshold", type=float, default=None, metavar="T",
                   help="occupancy threshold for meshes and .binvox (default: the checkpoint's, set on val)")
    p.add_argument("--mask", nargs="+", default=None, metavar="MASK",
                   help="one mask per image, in order (white = object; same aspect ratio as its image); "
                        "a given mask replaces the image's own alpha channel")
    p.add_argument("--method", choices=METHODS, default="marching_cubes",
                   help="meshing: smooth iso-surface (default) or the voxels' cubes")
    p.add_argument("--smooth", action="store_true", help="Taubin-smooth the mesh")
    p.add_argument("--framing", choices=("auto", "crop", "keep"), default="auto",
                   help="crop: frame the object as R2N2 renders are; keep: use the image as framed; "
                        "auto (default): keep 137x137 RGBA renders, crop everything else")
    p.add_argument("--save-views", metavar="DIR", default=None,
                   help="also write the framed 137x137 RGBA views to DIR as NN_<image>.png (to check the "
                        "masks); files there are not replaced without --overwrite, inputs never")
    p.add_argument("--overwrite", action="store_true",
                   help="let --save-views replace framed views an earlier run saved there")
    p.add_argument("--device", default="auto", help=DEVICE_HELP)
    p.add_argument("--threads", type=int, default=None, metavar="N", help=THREADS_HELP)
    p.add_argument("--fast", action=argparse.BooleanOptionalAction, default=True,
                   help="bf16 weights and channels-last memory where the device has native bf16 (default); "
                        "--no-fast runs fp32")
    p.add_argument("--max-views", type=int, default=MAX_VIEWS,
                   help=f"most images accepted (default {MAX_VIEWS})")
    p.add_argument("--max-pixels", type=float, default=None, metavar="N",
                   help=f"most pixels per image (default ${MAX_PIXELS_ENV} if set, else {MAX_PIXELS:,})")
    p.set_defaults(func=run_reconstruct)

    a = subparsers.add_parser("app", help="web page: upload images, see the 3D reconstruction",
                              description=APP_HELP, formatter_class=raw)
    a.add_argument("--checkpoint", default=DEFAULT_MODEL, metavar="CKPT", help=CHECKPOINT_HELP)
    a.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only)")
    a.add_argument("--port", type=int, default=7860, help="port (default 7860)")
    a.add_argument("--data", default=None, metavar="ROOT",
                   help="a ShapeNet-R2N2-format root (e.g. the procedural test set) to offer examples from")
    deprecated_alias(a, "--data-root", "--data")
    a.add_argument("--max-images", type=int, default=24, help="most images per reconstruction (default 24)")
    a.add_argument("--max-megapixels", type=float, default=MAX_PIXELS / 1e6,
                   help=f"most pixels per image, in millions (default {MAX_PIXELS / 1e6:.0f})")
    a.add_argument("--max-file-mb", type=float, default=MAX_FILE_BYTES / 2**20,
                   help=f"largest file per image, MiB (default {MAX_FILE_BYTES / 2**20:.0f})")
    a.add_argument("--max-request-megapixels", type=float, default=100.0,
                   help="most pixels of all images of one request together, in millions (default 100)")
    a.add_argument("--max-request-seconds", type=float, default=60.0,
                   help="time budget for preparing one request's images (default 60)")
    a.add_argument("--concurrency", type=int, default=2,
                   help="requests prepared at once; the model runs one at a time (default 2)")
    a.add_argument("--keep-minutes", type=float, default=15.0,
                   help="uploads and the files sent back are removed this long after they were made "
                        "(default 15)")
    a.add_argument("--device", default="auto", help=DEVICE_HELP)
    a.add_argument("--threads", type=int, default=None, metavar="N", help=THREADS_HELP)
    a.add_argument("--fast", action=argparse.BooleanOptionalAction, default=True,
                   help="bf16 weights and channels-last memory (default); --no-fast runs fp32")
    a.add_argument("--compile", action="store_true",
                   help="also compile the model (the first request per view count waits for it)")
    a.set_defaults(func=run_app)


def _threads(args: argparse.Namespace) -> None:
    from volt3d.threads import configure_threads

    configure_threads(args.threads)


def max_pixels(flag: float | None) -> int:
    """The pixel limit per image: ``--max-pixels``, else ``$VOLT3D_MAX_PIXELS``, else MAX_PIXELS (the one
    place the variable is read); ValueError naming the flag or the variable for a value that is no
    positive count."""
    if flag is None and not os.environ.get(MAX_PIXELS_ENV):
        return MAX_PIXELS
    where, text = ("--max-pixels", f"{flag:g}") if flag is not None else \
        (MAX_PIXELS_ENV, os.environ[MAX_PIXELS_ENV])
    try:
        n = float(text.replace("_", "").replace(",", ""))
    except ValueError:
        n = 0.0
    if not 1 <= n < float("inf"):
        raise ValueError(f"{where}: expected a number of pixels >= 1 (e.g. 200000000), found {text!r}")
    return int(n)


def _check_arguments(args: argparse.Namespace) -> Path:
    """Every argument of ``reconstruct`` that can be checked before any work; returns --out."""
    from volt3d.fileio import check_output_dir, check_path
    from volt3d.inference import check_output_path

    out = check_output_path(args.out)  # a typo in --out fails at once
    if args.max_views < 1:
        raise ValueError(f"--max-views must be >= 1, found {args.max_views}")
    if args.mask is not None and len(args.mask) != len(args.images):
        raise ValueError(f"{len(args.mask)} masks for {len(args.images)} images: "
                         "give one --mask per image, in order")
    if args.threshold is not None and not 0 < args.threshold < 1:
        raise ValueError(f"--threshold must be in (0, 1), found {args.threshold}")
    if not out.parent.is_dir():
        check_path(out.parent, "directory", "output directory")  # says what is there instead
    if args.save_views:
        check_output_dir(args.save_views, "--save-views")
        _check_saved_views(args)
    return out


def saved_view_names(images: list[str], folder: str | os.PathLike) -> list[Path]:
    """Where ``--save-views FOLDER`` writes the framed view of each image: ``NN_<image stem>.png``."""
    return [Path(folder) / f"{i:02d}_{Path(image).stem}.png" for i, image in enumerate(images)]


def _check_saved_views(args: argparse.Namespace) -> None:
    """Refuse, before anything is read, a ``--save-views`` that would replace a file: one of the inputs
    (images or masks: never, whatever the flags) or any other file unless ``--overwrite``."""
    inputs = {Path(p).resolve() for p in [*args.images, *(args.mask or [])]}
    there = [p for p in saved_view_names(args.images, args.save_views) if p.exists() or p.is_symlink()]
    for p in there:
        if p.resolve() in inputs:
            raise ValueError(f"--save-views {args.save_views}: the framed view {p.name} would replace the "
                             f"input {p}; save the views to another folder")
    if there and not args.overwrite:
        names = ", ".join(p.name for p in there[:3]) + (", ..." if len(there) > 3 else "")
        raise ValueError(f"--save-views {args.save_views}: {len(there)} of the framed views are there "
                         f"already ({names}); "
                         "replace them with --overwrite, or save the views to another folder")


def _note_replaced_alpha(images: list[str], masks: list[str] | None) -> None:
    """One note per image whose own alpha channel a given --mask replaces (the mask wins over alpha)."""
    from PIL import Image

    from volt3d.cli import logger

    for image, mask in zip(images, masks or [], strict=False):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the size was checked
                with Image.open(image) as im:
                    alpha = im.mode in ("RGBA", "LA", "La", "PA", "RGBa") or "transparency" in im.info
        except (OSError, ValueError):
            continue
        if alpha:
            logger.info(f"{image}: has an alpha channel; the given mask {mask} replaces it")


def run_reconstruct(args: argparse.Namespace) -> int:
    from volt3d.inference import load, prepare_views, save

    out = _check_arguments(args)
    views = prepare_views(args.images, args.mask, max_views=args.max_views, framing=args.framing, warn=False,
                          max_pixels=max_pixels(args.max_pixels))
    from volt3d.cli import logger

    _note_replaced_alpha(args.images, args.mask)
    for v in views:
        if v.warning:
            logger.warning(v.warning)
        elif v.mask_source == "estimated":
            logger.info(f"{v.name}: no alpha channel; mask estimated from the plain background "
                        f"(confidence {v.confidence:.2f})")
        elif v.mask_source == "segmented":
            logger.info(f"{v.name}: no alpha channel; mask from the segmenter "
                        f"(confidence {v.confidence:.2f})")
    if args.save_views:
        from PIL import Image

        Path(args.save_views).mkdir(parents=True, exist_ok=True)
        for v, path in zip(views, saved_view_names(args.images, args.save_views), strict=True):
            Image.fromarray(v.rgba, "RGBA").save(path)
    _threads(args)
    model = load(args.checkpoint, device=args.device, max_views=args.max_views, fast=args.fast)
    threshold = model.threshold if args.threshold is None else args.threshold
    grid = model.predict(model.model_input(views))
    occupied = int((grid > threshold).sum())
    save(grid, out, threshold=threshold, method=args.method, smooth=args.smooth)
    print(f"wrote {out} from {len(views)} view(s): {occupied} of {grid.size} voxels above "
          f"threshold {threshold:g}")
    return 0


def run_app(args: argparse.Namespace) -> int:
    from volt3d.app import AppLimits, serve

    _threads(args)
    from volt3d.domains import ConfigError

    flags = {"max_images": "--max-images", "max_pixels": "--max-megapixels", "max_bytes": "--max-file-mb",
             "max_request_pixels": "--max-request-megapixels", "max_request_seconds": "--max-request-seconds",
             "concurrency": "--concurrency", "keep_seconds": "--keep-minutes"}
    try:
        limits = AppLimits(max_images=args.max_images, max_pixels=int(args.max_megapixels * 1e6),
                           max_bytes=int(args.max_file_mb * 2**20),
                           max_request_pixels=int(args.max_request_megapixels * 1e6),
                           max_request_seconds=args.max_request_seconds, concurrency=args.concurrency,
                           keep_seconds=round(args.keep_minutes * 60))
    except ConfigError as e:
        raise e.where(flags.get(e.key, e.key)) from None
    serve(args.checkpoint, host=args.host, port=args.port, data_root=args.data, limits=limits,
          device=args.device, fast=args.fast, compile=args.compile, debug=args.debug)
    return 0
