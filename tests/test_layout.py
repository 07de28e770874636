"""The size limits of STYLE.md: every module of ``src/volt3d`` holds at most 400 lines, and every function
or method at most 80, except in the procedural shape grammars (``data/procedural/shapes*.py``), whose
builders read as one grammar each."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "volt3d"
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80


def _modules() -> list[Path]:
    return sorted(SRC.rglob("*.py"))


def _grammar(path: Path) -> bool:
    return path.parent == SRC / "data" / "procedural" and path.name.startswith("shapes")


def _where(path: Path, line: int) -> str:
    return f"{path.relative_to(SRC.parents[1])}:{line}"


def test_every_module_is_at_most_400_lines():
    long = [f"{_where(p, 1)} ({n} lines)" for p in _modules()
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES]
    assert not long, (f"modules over {MAX_MODULE_LINES} lines (split them by what they make):\n"
                      + "\n".join(long))


def test_every_function_is_at_most_80_lines():
    long = []
    for p in _modules():
        if _grammar(p):
            continue
        for node in ast.walk(ast.parse(p.read_text(), filename=str(p))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{_where(p, node.lineno)} {node.name} ({n} lines)")
    assert not long, (f"functions over {MAX_FUNCTION_LINES} lines outside data/procedural/shapes*.py:\n"
                      + "\n".join(long))
