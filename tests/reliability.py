"""The record of the reliability suite: each fast case (a test taking the ``fault`` fixture of conftest.py)
registers the fault or bad input it tries, what the user sees (measured while the test runs: the error
line, the log line, the result) and what is intact afterwards; the tests assert both. ``docs/reliability.md``
is written from these records by the suite itself:

    python -m pytest tests/test_reliability_*.py --reliability-table docs/reliability.md

(only when every case passes). ``test_reliability_table.py`` checks that the table names every case test.
"""

from __future__ import annotations

import re
import socket
from dataclasses import dataclass, field
from pathlib import Path

from test_engine import TINY

from volt3d.cli import main

AREAS = ("training", "data", "reconstruct", "API", "app")
HEADER = """# Reliability: faults and bad input, what the user sees, what is kept

Every row is a case of the reliability suite (`tests/test_reliability_*.py`) that passed when this page
was written, by the suite itself:

    python -m pytest tests/test_reliability_*.py --reliability-table docs/reliability.md

"What the user sees" is what the case measured (the error line of the command, the log line, the
result), with temporary paths shown as `TMP/`. "Nothing lost?" says what the case checked to be intact
afterwards. The load cases, too slow for the test suite, are in `benchmarks/` (`bench_kill_resume.py`:
SIGKILL at seeded random points of training, then resume, compared bit for bit with an uninterrupted
run; `bench_app_load.py`: the web app under 20 concurrent clients); their figures are in
`benchmarks/README.md`. The rules behind the rows: `docs/cli.md` (errors, exit codes, Ctrl-C),
`volt3d.checkpoint` (checksums), `volt3d.rundir` (the lock), `volt3d.engine` (non-finite weights, bad
samples), `volt3d.app` (budgets, concurrency, clean-up).
"""


@dataclass
class Case:
    area: str
    fault: str
    test: str
    seen: str | None = None
    intact: str | None = None
    _clean: object = field(default=None, repr=False)

    def saw(self, text: str) -> str:
        """What the user sees (normalised for the table); returns ``text`` unchanged for asserting on."""
        self.seen = self._clean(text)
        return text

    def kept(self, text: str) -> None:
        """What the case checked to be intact ("yes: ..."), or why nothing could be lost ("n/a: ...")."""
        self.intact = text


class Cases:
    """The cases of one test."""

    def __init__(self, nodeid: str, basetemp: Path, repo: Path):
        self.nodeid, self.cases = nodeid, []
        self.temps = sorted({str(basetemp), str(Path(basetemp).resolve())}, key=len, reverse=True)
        self.repo = str(repo)

    def __call__(self, area: str, fault: str) -> Case:
        if area not in AREAS:
            raise ValueError(f"area {area!r}: expected one of {AREAS}")
        case = Case(area, fault, self.nodeid.split("::")[-1], _clean=self.clean)
        self.cases.append(case)
        return case

    def clean(self, text: str) -> str:
        """One line; pytest's temporary directories as ``TMP``, the checkout's as relative paths, pids, hosts,
        times and hash prefixes as placeholders (so that the table does not change from run to run)."""
        text = " ".join(str(text).split())
        for temp in self.temps:
            text = re.sub(re.escape(temp) + r"/[^/\s'\"]+", "TMP", text)
        text = text.replace(self.repo + "/", "")
        text = re.sub(r"pid \d+ on \S+ since [\d-]+ [\d:]+", "pid N on HOST since TIME", text)
        text = re.sub(r"\b[0-9a-f]{12}…", "…", text)
        text = text.replace(socket.gethostname(), "HOST")
        return text[:400] + (" …" if len(text) > 400 else "")

    def check_complete(self) -> None:
        if not self.cases:
            raise AssertionError(f"{self.nodeid}: takes `fault` but registers no case")
        for c in self.cases:
            if c.seen is None or c.intact is None:
                raise AssertionError(f"{self.nodeid}: case {c.fault!r} lacks what is seen or what is kept")

    def records(self) -> list[dict]:
        return [{"area": c.area, "fault": c.fault, "seen": c.seen, "kept": c.intact, "test": c.test}
                for c in self.cases]


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def write_table(path: Path, records: list[dict]) -> None:
    rows = sorted(records, key=lambda r: (AREAS.index(r["area"]), r["test"]))
    counts = {a: sum(r["area"] == a for r in rows) for a in AREAS}
    lines = [HEADER, f"{len(rows)} cases: " + ", ".join(f"{a} {n}" for a, n in counts.items()) + ".", "",
             "| # | area | fault or bad input | what the user sees | nothing lost? | test |",
             "|---|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        lines.append(f"| {i} | {r['area']} | {_cell(r['fault'])} | {_cell(r['seen'])} | {_cell(r['kept'])} | "
                     f"`{r['test'].split('[')[0]}` |")
    path.write_text("\n".join(lines) + "\n")


def table_tests(path: Path) -> list[str]:
    """The test names the table at ``path`` lists, one per row."""
    return [m.group(1) for m in re.finditer(r"\| `(test_\w+)` \|$", path.read_text(), flags=re.M)]


# ---- what the cases share ------------------------------------------------------------------------------

# What the command-line cases train: the tiny EVolT of test_engine, one thread, no bf16 emulation.
# The tiny EVolT of the reconstruct, checkpoint and app cases (test_engine's TINY keeps the small preset's
# 2x2 pooling here).
TINY_MODEL = {"input_size": 32, "small_channels": [8, 16], "d": 32, "heads": 2, "d_ff": 64, "enc_layers": 1,
              "dec_layers": 1}


def tiny_checkpoint(path: Path) -> Path:
    """A seeded tiny EVolT saved to ``path``, threshold 0.3 (occupancy prior 0.3: some voxels are on)."""
    import torch

    from volt3d.checkpoint import save_checkpoint
    from volt3d.models import create_model

    torch.manual_seed(0)
    model = create_model("evolt", "small", occupancy_prior=0.3, **TINY_MODEL)
    return save_checkpoint(path, model, {"threshold": 0.3})


TINY_RUN = dict(model="evolt", preset="small", model_overrides=TINY, batch_size=2, n_views=3,
                n_views_range=None, val_views=2, lr=3e-3, warmup_steps=2, num_workers=0, threads=1,
                bf16=False, tensorboard=False, log_every=1, epochs=100, preprocess={"horizontal_flip": False})


def cli(capsys, *argv) -> tuple[int, str]:
    """Exit status and stderr of ``volt3d ARGV``, run in this process."""
    capsys.readouterr()
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err.strip()


def one_error_line(err: str, command: str = "train") -> str:
    """The last line of stderr, checked to be the command's one error line (no traceback)."""
    assert "Traceback" not in err, err
    line = err.splitlines()[-1]
    assert line.startswith(f"volt3d {command}: error: "), err
    return line


def flip_bit(path: Path, mask: int, at: int | None = None) -> None:
    """XOR byte ``at`` (default: the middle byte) of the file with ``mask``: one damaged bit or a few."""
    data = bytearray(path.read_bytes())
    data[len(data) // 2 if at is None else at] ^= mask
    path.write_bytes(bytes(data))


def files(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def full_disk_for(monkeypatch, name: str) -> None:
    """Make the atomic write of every file called ``name`` hit a full disk: its temporary (where
    ``volt3d.fileio`` puts the bytes first) becomes a link to /dev/full, which answers ENOSPC."""
    from volt3d import fileio

    temporary_path = fileio.temporary_path

    def full(path):
        tmp = temporary_path(path)
        if path.name == name:
            tmp.symlink_to("/dev/full")
        return tmp

    monkeypatch.setattr(fileio, "temporary_path", full)
