"""Where a plan's numbers were measured: the commit (and whether the working tree differs from it), the
machine, the software, the load and the command."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def changed_outside(porcelain: Sequence[str], top: str | Path, own: Sequence[str | Path | None]) -> bool:
    """Whether any of ``git status --porcelain`` lines (``XY path`` or ``XY old -> new``, paths from the
    repository root ``top``) names a file outside ``own`` (files or folders)."""
    mine = [Path(p).resolve() for p in own if p]
    for line in porcelain:
        if not line.strip():
            continue
        f = (Path(top) / line[3:].split(" -> ")[-1].strip('"')).resolve()
        if not any(f == m or m in f.parents for m in mine):
            return True
    return False


def environment(command: str, own: Sequence[str | Path | None] = ()) -> dict[str, Any]:
    """Commit (and whether the tracked files differ from it, not counting ``own``: the files the plan
    writes itself, which a resumed run finds changed by its earlier stages), machine, software, load, the
    command."""
    import torch

    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True,
                                  timeout=10).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    top = git("rev-parse", "--show-toplevel").strip()

    info = Path("/proc/cpuinfo")
    lines = info.read_text().splitlines() if info.is_file() else []
    cpu = next((x.split(":", 1)[1].strip() for x in lines if x.startswith("model name")),
               platform.processor())
    changed = git("status", "--porcelain", "--untracked-files=no").splitlines() if top else []
    return {"commit": git("rev-parse", "HEAD").strip() or "unknown",
            "tree_modified": changed_outside(changed, top, own),
            "machine": f"{cpu or platform.machine()}, {os.cpu_count()} CPUs", "torch": torch.__version__,
            "python": platform.python_version(), "load_average": os.getloadavg() if hasattr(os, "getloadavg")
            else None, "command": command, "date": time.strftime("%Y-%m-%d %H:%M %Z")}
