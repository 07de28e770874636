"""The ``volt3d`` command line: argument parsing only; each command calls into the library.

Subcommands live in one small module each (``cli/data.py``, ``cli/engine.py``, ...), which
exposes ``register(subparsers)``; every parser sets ``func`` to a callable taking the parsed args
and returning an exit status.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that add subcommands; each has register(subparsers).
_COMMAND_MODULES = ("data", "engine", "inference", "paper")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="volt3d",
        description="Multi-view 3D reconstruction with Transformers (VolT, VolT+, EVolT) and baselines.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(f"volt3d.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"volt3d.cli.{name}":
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, ValueError, KeyError, RuntimeError) as e:
        if getattr(args, "debug", False):
            raise
        print(f"volt3d {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
