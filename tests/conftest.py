"""Shared fixtures. The real R2N2 sample lives in ../shared beside the checkout (as in CI)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SAMPLE_ROOT = REPO.parent / "shared" / "data" / "shapenet-r2n2-sample"


@pytest.fixture(scope="session")
def sample_root() -> Path:
    """Root of the two real ShapeNet-R2N2 objects (bench, chair)."""
    if not (SAMPLE_ROOT / "ShapeNet.json").is_file():
        pytest.fail(f"real R2N2 sample not found at {SAMPLE_ROOT}; CI keeps ../shared beside the checkout")
    return SAMPLE_ROOT


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op torch thread for a module's tests: the 2-core test machine is shared, and two
    threads that wait for each other there are many times slower than one."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# ---- the reliability suite (tests/test_reliability_*.py -> docs/reliability.md) ----------------------------

RELIABILITY_AREAS = ("training", "data", "reconstruct", "API", "app")
_RECORDS = pytest.StashKey[list]()


def pytest_addoption(parser):
    parser.addoption("--reliability-table", metavar="PATH", default=None,
                     help="write the table of the fault cases that ran (tests taking the `fault` fixture) to "
                          "PATH, e.g. docs/reliability.md; only when every one of them passed")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.when == "call":
        item.stash.setdefault(_RECORDS, []).append(report.passed)


@pytest.fixture
def fault(request, tmp_path_factory):
    """Registers the fault cases a test tries: ``c = fault("training", "lr=inf")``, then ``c.saw(text)`` (what
    the user sees, measured: the error line, the log line, the result) and ``c.kept(text)`` (what is intact
    afterwards, or what does not apply). Recorded for docs/reliability.md when the test passes."""
    from reliability import Cases

    cases = Cases(request.node.nodeid, tmp_path_factory.getbasetemp(), REPO)
    yield cases
    passed = request.node.stash.get(_RECORDS, [])
    if passed and all(passed):
        cases.check_complete()
        request.config.stash.setdefault(_RECORDS, []).extend(cases.records())
    elif passed and not all(passed):
        request.config.stash.setdefault(_RECORDS, []).append({"failed": request.node.nodeid})


@pytest.fixture(scope="module")
def tiny_yaml(tmp_path_factory) -> Path:
    """A training config file holding ``reliability.TINY_RUN``: what the reliability suite passes as
    ``--config``."""
    import yaml
    from reliability import TINY_RUN

    path = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY_RUN))
    return path


def pytest_sessionfinish(session, exitstatus):
    path = session.config.getoption("--reliability-table", None)
    records = session.config.stash.get(_RECORDS, [])
    if not path:
        return
    failed = [r["failed"] for r in records if "failed" in r]
    if failed or exitstatus != 0:
        print(f"\nreliability table not written: {len(failed)} fault case test(s) failed", flush=True)
        return
    from reliability import write_table

    write_table(Path(path), records)
    print(f"\nwrote {path}: {len(records)} cases", flush=True)
