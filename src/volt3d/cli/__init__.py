"""The ``volt3d`` command line: argument parsing only; each command calls into the library.

Subcommands live in one small module each (``cli/data.py``, ``cli/engine.py``, ...), which
exposes ``register(subparsers)``; every parser sets ``func`` to a callable taking the parsed args
and returning an exit status.

One convention for every subcommand (the table is ``docs/cli.md``): ``--checkpoint`` for the model a
command reads (a checkpoint, run directory or shipped name; default ``volt3d.DEFAULT_MODEL``), ``--data`` for
the dataset root it reads, ``--out`` for what it writes, ``--workers`` for its processes, ``--device``
(default ``auto``), ``--threads``. Every command also takes ``-v``/``--verbose`` (debug log lines),
``-q``/``--quiet`` (warnings and errors only, no progress bars) and ``--debug`` (tracebacks); they are
added here, once, to each parser that lacks them. Library code logs through ``logging``: this module
alone attaches a handler, for the duration of :func:`main`, and shows the library's ``warnings.warn``
through it too (``volt3d CMD: warning: ...``, no source line). Positional arguments may follow flags
(:func:`parse`). Progress bars are on when stderr is a
terminal and ``-q`` is not given (``args.progress``). Old flag spellings documented in the previous
release still work for one release, with a deprecation warning (:func:`deprecated_alias`).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import warnings

from volt3d import DEFAULT_MODEL

# Modules that add subcommands; each has register(subparsers).
_COMMAND_MODULES = ("data", "engine", "inference", "photos", "paper", "config")

# Optional modules -> the extra of volt3d that installs them (pyproject.toml).
EXTRAS = {"gradio": "app", "selenium": "dev", "pytest": "dev"}

logger = logging.getLogger("volt3d.cli")

# The help of the flags every command spells the same way (docs/cli.md).
CHECKPOINT_HELP = ("checkpoint directory (model.safetensors + meta.json), run directory (its "
                   "checkpoints/best), .safetensors file, or a shipped model's name (default "
                   f"{DEFAULT_MODEL}, see docs/pretrained.md)")
DATA_HELP = "dataset root in the ShapeNet-R2N2 layout (ShapeNetRendering/, ShapeNetVox32/, ShapeNet.json)"
DEVICE_HELP = ("auto (default: the GPU of this process's LOCAL_RANK under torchrun, cuda:0 where there is a "
               "GPU, else the CPU), cpu, cuda or cuda:K")
WORKERS_HELP = "worker processes loading the data (default 2)"
THREADS_HELP = ("intra-op CPU threads of this process (default: one per free core; training follows the "
                "machine's load as it changes, see volt3d.threads)")


class _Deprecated(argparse.Action):
    """An old spelling of an option: stores like the new one and notes a deprecation warning."""

    def __init__(self, option_strings, dest, *, replacement: str, **kwargs):
        self.replacement = replacement
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        note_deprecated(namespace, option_string, self.replacement)


def note_deprecated(args: argparse.Namespace, old: str, new: str) -> None:
    """Record that ``old`` was used for ``new``; :func:`main` warns once logging is set up."""
    notes = getattr(args, "_deprecated", None) or []
    notes.append(f"{old} is deprecated and will be removed in the next release: use {new}")
    args._deprecated = notes


def deprecated_alias(parser: argparse.ArgumentParser, old: str, new: str, **kwargs) -> None:
    """Accept option ``old`` as a hidden, warning spelling of option ``new`` (same dest and type)."""
    dest = new.lstrip("-").replace("-", "_")
    parser.add_argument(old, dest=dest, action=_Deprecated, replacement=new, help=argparse.SUPPRESS,
                        **kwargs)


def check_paths(args: argparse.Namespace, **kinds: str) -> None:
    """Each path flag given (``data="directory"``, ``split_file="file"``, ``out="output directory"``) is what
    it must be, before any work: ``--data ROOT does not exist``, ``--split-file F: is a directory, expected
    a file``, ``--out D: is a file, expected a directory`` (:func:`volt3d.fileio.check_path`)."""
    from volt3d.fileio import check_output_dir, check_path

    for dest, kind in kinds.items():
        value, flag = getattr(args, dest, None), "--" + dest.replace("_", "-")
        if value is None:
            continue
        if kind == "output directory":
            check_output_dir(value, flag)
        else:
            check_path(value, kind, flag)


def check_counts(args: argparse.Namespace, *dests: str) -> None:
    """Each count flag given (``objects``, ``batch_size``, ...) is at least 1; ValueError naming the flag."""
    for dest in dests:
        value = getattr(args, dest, None)
        if value is not None and value < 1:
            raise ValueError(f"--{dest.replace('_', '-')} must be >= 1, found {value}")


def _subparsers(parser: argparse.ArgumentParser):
    # argparse keeps a parser's subcommands in its _SubParsersAction; the walk below needs them all.
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.values()


def _add_common(parser: argparse.ArgumentParser) -> None:
    """-v, -q and --debug on ``parser`` and all its subcommands, where a module did not add them."""
    have = parser._option_string_actions
    if "-v" not in have and "--verbose" not in have:
        parser.add_argument("-v", "--verbose", action="count", default=0,
                            help="more log output (debug lines of the library)")
    quiet = [s for s in ("-q", "--quiet") if s not in have]
    if quiet:
        parser.add_argument(*quiet, dest="quiet", action="store_true",
                            help="warnings and errors only; no progress bars")
    if "--debug" not in have:
        parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    for sub in _subparsers(parser):
        _add_common(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="volt3d",
        description="Multi-view 3D reconstruction with Transformers (VolT, VolT+, EVolT) and baselines. "
                    "Flags follow one convention for every command: see docs/cli.md.",
    )
    from volt3d import __version__

    parser.add_argument("--version", action="version", version=f"volt3d {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(f"volt3d.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"volt3d.cli.{name}":
                continue
            raise
        module.register(sub)
    for p in _subparsers(parser):
        _add_common(p)
    return parser


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class _Formatter(logging.Formatter):
    """``message`` for information, ``volt3d CMD: warning: message`` for warnings and errors, the logger's
    name on debug lines."""

    def __init__(self, command: str):
        super().__init__()
        self.command = command

    def format(self, record: logging.LogRecord) -> str:
        message = record.getMessage()
        if record.exc_info:
            message += "\n" + self.formatException(record.exc_info)
        if record.levelno >= logging.WARNING:
            return f"volt3d {self.command}: {record.levelname.lower()}: {message}"
        if record.levelno < logging.INFO:
            return f"[{record.name}] {message}"
        return message


class _Handler(logging.Handler):
    """Writes through ``tqdm.write`` so that log lines do not break a progress bar; to the stream that was
    stderr when :func:`main` started (a test's captured stderr, too)."""

    def __init__(self, stream):
        super().__init__()
        self.stream = stream

    def emit(self, record: logging.LogRecord) -> None:
        try:
            from tqdm import tqdm

            tqdm.write(self.format(record), file=self.stream)
        except Exception:  # noqa: BLE001  (logging must never raise)
            self.handleError(record)


def _missing_module(e: ModuleNotFoundError, command: str) -> str:
    name = (e.name or "").split(".")[0]
    if name in EXTRAS:
        extra = EXTRAS[name]
        return (f"volt3d {command}: error: {name} is not installed; it comes with the [{extra}] extra: "
                f"pip install 'volt3d[{extra}]'")
    return f"volt3d {command}: error: {e} (a dependency of volt3d is missing: reinstall it)"


def _leaf(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The parser of the (sub)subcommand ``args`` was parsed for (``data check``: two levels down)."""
    for name in (getattr(args, d, None) for d in ("command", "data_command", "config_command")):
        sub = next((a.choices.get(name) for a in parser._actions if isinstance(a, argparse._SubParsersAction)
                    and name in a.choices), None)
        if sub is None:
            break
        parser = sub
    return parser


def parse(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """``parser.parse_args(argv)``, except that a command's list of positional arguments (the KEY=VALUE
    overrides of ``train``, the images of ``reconstruct``, the runs of ``report``) may continue after a
    flag: argparse fills it from its first stretch only and calls the later ones unrecognised
    (``train --max-steps 3 lr=1e-3``); they join it, in order. Anything else unrecognised is still the
    usage error of the subcommand."""
    args, extra = parser.parse_known_args(argv)
    leaf = _leaf(parser, args)
    lists = [a for a in leaf._actions if not a.option_strings and a.nargs in ("*", "+")]
    if extra and len(lists) == 1 and not any(x.startswith("-") for x in extra):
        setattr(args, lists[0].dest, [*(getattr(args, lists[0].dest) or []), *extra])
        extra = []
    if extra:
        leaf.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def _log_warning(message, category, filename, lineno, file=None, line=None) -> None:
    # warnings.showwarning while main runs: a warning of the library is one log line, as every other one.
    logger.warning(str(message))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse(parser, argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    command = " ".join(x for x in (args.command, getattr(args, "data_command", None),
                                   getattr(args, "config_command", None)) if x)
    args.quiet = bool(getattr(args, "quiet", False))
    args.progress = not args.quiet and _isatty(sys.stderr)
    level = logging.WARNING if args.quiet else logging.DEBUG if getattr(args, "verbose", 0) else logging.INFO
    root = logging.getLogger("volt3d")
    handler, old_level = _Handler(sys.stderr), root.level
    handler.setFormatter(_Formatter(command))
    root.addHandler(handler)
    root.setLevel(level)
    show_warning, warnings.showwarning = warnings.showwarning, _log_warning
    try:
        for note in getattr(args, "_deprecated", None) or []:
            logger.warning(note)
        return int(args.func(args) or 0)
    except KeyboardInterrupt as e:  # Ctrl-C; `volt3d train` saved a checkpoint first and says where
        if args.debug:
            raise
        print(f"volt3d {command}: {one_line(e) or 'interrupted'}", file=sys.stderr)
        return 130
    except ModuleNotFoundError as e:
        if args.debug:
            raise
        print(_missing_module(e, command), file=sys.stderr)
        return 1
    except (OSError, ValueError, KeyError, RuntimeError) as e:  # expected failures: input, I/O, device
        if args.debug:
            raise
        print(f"volt3d {command}: error: {one_line(e)}", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001  (a bug: still one line, the traceback with --debug)
        if args.debug:
            raise
        print(f"volt3d {command}: error: unexpected {type(e).__name__}: {one_line(e)} (a bug in volt3d? "
              "--debug shows the traceback to report)", file=sys.stderr)
        return 1
    finally:
        warnings.showwarning = show_warning
        root.removeHandler(handler)
        root.setLevel(old_level)


def one_line(e: BaseException) -> str:
    """The message of ``e`` on one line: an OSError as ``FILE: reason``; a DataLoader worker's re-raised
    error (whose message carries the worker's traceback) as its last line; whitespace runs collapsed."""
    if isinstance(e, KeyError) and e.args:
        text = str(e.args[0])
    elif isinstance(e, OSError) and e.strerror:
        named = not e.filename or str(e.filename) in e.strerror
        text = e.strerror if named else f"{e.filename}: {e.strerror}"
    else:
        text = str(e)
    if "Original Traceback" in text:
        lines = [line for line in text.splitlines() if line.strip()]
        last = lines[-1] if lines else text
        head, sep, rest = last.partition(": ")
        text = rest if sep and head.isidentifier() else last
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
