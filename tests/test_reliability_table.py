"""docs/reliability.md is the suite's own record (tests/reliability.py): it lists every case test of
tests/test_reliability_*.py, at least 60 cases over the five areas, and each row says what the user sees
and what is kept. Regenerate it with
``python -m pytest tests/test_reliability_*.py --reliability-table docs/reliability.md``."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

import pytest
from reliability import AREAS, table_tests

REPO = Path(__file__).resolve().parents[1]
TABLE = REPO / "docs" / "reliability.md"
MODULES = sorted(p.stem for p in Path(__file__).parent.glob("test_reliability_*.py")
                 if p.stem != Path(__file__).stem)


def _case_tests() -> set[str]:
    names = set()
    for name in MODULES:
        module = importlib.import_module(name)
        names |= {n for n, f in vars(module).items()
                  if n.startswith("test_") and callable(f) and "fault" in inspect.signature(f).parameters}
    return names


@pytest.fixture(autouse=True)
def _not_while_writing_it(request):
    if request.config.getoption("--reliability-table"):
        pytest.skip("the table is being written by this session")


def test_the_table_lists_every_case_and_only_those():
    listed = table_tests(TABLE)
    assert set(listed) == _case_tests(), "docs/reliability.md is stale: regenerate it (see its header)"


def test_the_table_has_at_least_60_cases_across_the_areas():
    rows = [line.split(" | ") for line in TABLE.read_text().splitlines() if line.startswith("| ") and
            line.split(" | ")[0][2:].isdigit()]
    assert len(rows) >= 60
    assert {r[1] for r in rows} == set(AREAS)
    for r in rows:
        seen, kept = r[3].strip(), r[4].strip()
        assert seen and kept, r
