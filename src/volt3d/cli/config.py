"""``volt3d config keys``: every training configuration key with its type, default and meaning."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Every key that `volt3d train KEY=VALUE` (or a --config YAML file) accepts: the TrainConfig keys, the
preprocess.* keys (the data's PreprocessConfig) and the model_overrides.* keys of --model. Defaults are
those of --preset; a value given as text takes the key's type (volt3d.config). The meanings are the
comments and docstrings of the dataclasses, so this list cannot drift from the code.
"""


def config_keys(preset: str = "small", model: str = "evolt") -> list[tuple[str, str, str, str]]:
    """``(key, type, default, meaning)`` of every key of a training run of ``model`` at ``preset``."""
    from volt3d.config import apply_overrides, describe
    from volt3d.data.transforms import PreprocessConfig
    from volt3d.models import model_config
    from volt3d.recipe import train_config

    cfg = train_config(preset)
    pre = apply_overrides(PreprocessConfig(), cfg.preprocess)
    return [*describe(cfg), *describe(pre, "preprocess."), *describe(model_config(model, preset),
                                                                       "model_overrides.")]


def cmd_keys(args: argparse.Namespace) -> int:
    rows = config_keys(args.preset, args.model)
    if args.markdown:
        print("| key | type | default | meaning |\n|---|---|---|---|")
        for row in rows:
            print("| " + " | ".join(f"`{c}`" if i < 3 and c else c.replace("|", "\\|")
                                    for i, c in enumerate(row)) + " |")
        return 0
    header = ("key", "type", "default", "meaning")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(3)]
    for row in [header, *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(row[:3], widths, strict=True)) + "  " + row[3])
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``volt3d config keys``."""
    cfg = subparsers.add_parser("config", help="list the configuration keys (type, default, meaning)",
                                description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    cfg.set_defaults(func=lambda _args: cfg.print_help() or 2)
    sub = cfg.add_subparsers(dest="config_command", metavar="SUBCOMMAND")
    keys = sub.add_parser("keys", help="every key with its type, default and meaning",
                          description=DESCRIPTION,
                          formatter_class=argparse.RawDescriptionHelpFormatter)
    keys.add_argument("--preset", default="small", choices=("small", "paper"),
                      help="defaults of this preset (default small)")
    keys.add_argument("--model", default="evolt", help="the model whose model_overrides.* keys to list "
                      "(default evolt)")
    keys.add_argument("--markdown", action="store_true", help="a Markdown table")
    keys.set_defaults(func=cmd_keys)
