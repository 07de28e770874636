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
