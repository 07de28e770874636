"""One convention for every subcommand (docs/cli.md): flag names and defaults, the deprecated spellings,
logging levels and progress bars, missing extras, devices under torchrun and the split of work across
ranks. Fast: no training, no model on a dataset."""

from __future__ import annotations

import argparse
import io
import logging
import re
import sys
from pathlib import Path

import pytest

from volt3d import DEFAULT_MODEL
from volt3d.cli import build_parser, main
from volt3d.distributed import pick_device, shard

REPO = Path(__file__).resolve().parents[1]


def _parsers(parser: argparse.ArgumentParser, prefix: str = ""):
    """(command, parser) for every leaf subcommand."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                children = list(_parsers(sub, f"{prefix}{name} "))
                yield from children or [(f"{prefix}{name}", sub)]


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {s: a for a in parser._actions for s in a.option_strings if a.help != argparse.SUPPRESS}


COMMANDS = dict(_parsers(build_parser()))


def test_every_command_has_the_common_options():
    assert {"train", "evaluate", "analyze", "report", "demo", "reconstruct", "app", "paper", "data generate",
            "data check", "data show", "config keys"} <= set(COMMANDS)
    for name, parser in COMMANDS.items():
        options = _options(parser)
        for flag in ("-v", "--verbose", "-q", "--quiet", "--debug"):
            assert flag in options, (name, flag)


def test_the_same_thing_has_the_same_flag_and_default():
    """--checkpoint defaults to the shipped model, --device to auto, --workers to 2, wherever they exist;
    the spellings of the previous release are hidden (they only warn)."""
    for name, parser in COMMANDS.items():
        options = _options(parser)
        for old in ("--num-workers", "--data-root", "--root", "--ckpt"):
            assert old not in options, (name, old)
        if "--checkpoint" in options:
            default = options["--checkpoint"].default
            assert default in (DEFAULT_MODEL, None), (name, default)  # analyze: None means the default
        if "--device" in options:
            # train: None means the config's default, which is auto (checked below)
            assert options["--device"].default in ("auto", None), name
        if "--workers" in options:
            assert options["--workers"].default in (2, None), name
    for name in ("evaluate", "analyze", "reconstruct", "app"):
        assert "--checkpoint" in _options(COMMANDS[name]), name
    for name in ("train", "evaluate", "analyze", "app", "data check", "data show"):
        assert "--data" in _options(COMMANDS[name]), name
    for name in ("train", "evaluate", "analyze", "demo", "reconstruct", "app"):
        assert _options(COMMANDS[name])["--device"].help == _options(COMMANDS["evaluate"])["--device"].help


def test_docs_cli_lists_every_deprecated_spelling_and_the_readme_links_it():
    doc = (REPO / "docs" / "cli.md").read_text()
    for old in ("--num-workers", "--data-root", "volt3d analyze CKPT"):
        assert old in doc
    assert "docs/cli.md" in (REPO / "README.md").read_text()


def test_deprecated_spellings_still_work_and_warn(tmp_path, capsys, monkeypatch):
    args = build_parser().parse_args(["evaluate", "--data", "d", "--num-workers", "0"])
    assert args.workers == 0 and "use --workers" in args._deprecated[0]
    args = build_parser().parse_args(["app", "--data-root", "d"])
    assert args.data == "d" and "use --data" in args._deprecated[0]
    args = build_parser().parse_args(["analyze", "ckpt", "--data", "d"])
    assert args.legacy_checkpoints == ["ckpt"] and args.checkpoint is None

    missing = tmp_path / "nope"
    assert main(["analyze", str(missing), "--data", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "deprecated" in err and "--checkpoint" in err and "no checkpoint at" in err


def test_a_missing_extra_is_one_line_naming_it(tmp_path, capsys, monkeypatch):
    import volt3d.app

    monkeypatch.setitem(sys.modules, "gradio", None)  # as if the [app] extra were not installed
    monkeypatch.setattr(volt3d.app.signal, "signal", lambda *a: None)  # keep pytest's SIGTERM handler
    assert main(["app", "--data-root", str(tmp_path)]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2, lines
    assert "--data-root is deprecated" in lines[0]
    assert lines[1] == ("volt3d app: error: gradio is not installed; it comes with the [app] extra: "
                        "pip install 'volt3d[app]'")


def test_log_level_follows_v_and_q(monkeypatch, capsys):
    """The library logs; main attaches the handler: info by default, debug with -v, warnings with -q."""
    from volt3d.cli import engine as cli_engine

    def fake_report(args):
        log = logging.getLogger("volt3d.report")
        log.debug("a debug line")
        log.info("an info line")
        log.warning("a warning line")
        return 0

    monkeypatch.setattr(cli_engine, "cmd_report", fake_report)
    outputs = {}
    for flags in ([], ["-v"], ["-q"]):
        assert main(["report", "run", *flags]) == 0
        outputs[" ".join(flags)] = capsys.readouterr().err
    assert "an info line" in outputs[""] and "a debug line" not in outputs[""]
    assert "volt3d report: warning: a warning line" in outputs[""]
    assert "a debug line" in outputs["-v"] and "an info line" in outputs["-v"]
    assert "an info line" not in outputs["-q"] and "a warning line" in outputs["-q"]
    assert not logging.getLogger("volt3d").handlers  # removed again: a library caller's logging is theirs


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bars_only_on_a_terminal_and_not_with_q(monkeypatch, capsys):
    def progress(*flags, terminal: bool) -> bool:
        if terminal:
            monkeypatch.setattr(sys, "stderr", _Terminal())
        assert main(["train", "--print-config", *flags]) == 0
        monkeypatch.undo()
        text = capsys.readouterr().out
        return re.search(r"^progress: (\w+)$", text, re.M).group(1) == "true"

    assert progress(terminal=True)
    assert not progress(terminal=False)  # captured stderr: not a terminal
    assert not progress("-q", terminal=True)


def test_print_config_shows_the_resolved_config(capsys):
    assert main(["train", "--preset", "paper", "--print-config", "--workers", "3", "out_dir=0123",
                 "data_root=yes", "model_overrides.d=64", "grad_clip=none"]) == 0
    import yaml

    cfg = yaml.safe_load(capsys.readouterr().out)
    assert cfg["preset"] == "paper" and cfg["batch_size"] == 64  # the paper preset
    assert cfg["out_dir"] == "0123" and cfg["data_root"] == "yes"  # text stays text
    assert cfg["num_workers"] == 3 and cfg["model_overrides"] == {"d": 64} and cfg["grad_clip"] is None
    assert cfg["device"] == "auto"


def test_config_keys_lists_every_key_with_type_default_and_meaning(capsys):
    from volt3d.cli.config import config_keys
    from volt3d.models import list_models, model_config
    from volt3d.recipe import TrainConfig

    assert main(["config", "keys"]) == 0
    out = capsys.readouterr().out
    for key in TrainConfig.__dataclass_fields__:
        assert re.search(rf"^{key}\s", out, re.M), key
    assert re.search(r"^batch_size\s+int\s+16\s+objects per optimiser step", out, re.M)  # the small preset
    assert re.search(r"^preprocess\.crop_size\s+int\s+128\s", out, re.M)
    assert re.search(r"^model_overrides\.enc_layers\s+int\s+4\s+L of the 2D-view encoder", out, re.M)
    assert main(["config", "keys", "--preset", "paper", "--markdown"]) == 0
    assert "| `batch_size` | `int` | `64` |" in capsys.readouterr().out
    for name in list_models():  # every registered model has its keys, and every key says what it means
        assert model_config(name, "small") is not None
        assert any(k.startswith("model_overrides.") for k, *_ in config_keys("small", name))
        assert [k for k, _t, _v, meaning in config_keys("small", name) if not meaning.strip()] == [], name


@pytest.mark.parametrize("device, local_rank, gpus, want", [
    ("auto", None, 0, "cpu"), ("auto", 1, 0, "cpu"), ("auto", None, 2, "cuda:0"), ("auto", 1, 2, "cuda:1"),
    ("cuda", 3, 4, "cuda:3"), ("cuda:2", 0, 4, "cuda:2"), ("cpu", 1, 4, "cpu"), ("AUTO", 0, 1, "cuda:0")])
def test_device_follows_local_rank(device, local_rank, gpus, want):
    assert pick_device(device, local_rank=local_rank, cuda_count=gpus) == want


def test_device_errors_say_what_is_missing():
    with pytest.raises(RuntimeError, match="no CUDA device"):
        pick_device("cuda", local_rank=None, cuda_count=0)
    with pytest.raises(RuntimeError, match="LOCAL_RANK 2 has no GPU"):
        pick_device("auto", local_rank=2, cuda_count=2)


def test_shard_splits_the_objects_once_in_order_and_evenly():
    for n in range(0, 23):
        for world in range(1, 6):
            blocks = [shard(n, r, world) for r in range(world)]
            assert [i for b in blocks for i in b] == list(range(n))  # each object once, in rank order
            assert max(map(len, blocks)) - min(map(len, blocks)) <= 1
    with pytest.raises(ValueError, match="rank 2 of 2"):
        shard(5, 2, 2)
