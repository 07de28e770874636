"""The thread policy: the governor follows the load of other processes; loader workers run niced, not idle."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from volt3d import threads


@pytest.fixture
def restore_threads():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def test_governor_sets_threads_from_other_processes_load(restore_threads, monkeypatch):
    gov = threads.ThreadGovernor(cores=4, interval=0.0)
    clock = {"t": 100.0, "busy": 1000.0, "own": 50.0}
    monkeypatch.setattr(gov, "_reading", lambda: (clock["t"], clock["busy"], clock["own"]))
    gov._last = gov._reading()

    def after(seconds: float, busy: float, own: float) -> int:
        clock["t"] += seconds
        clock["busy"] += busy
        clock["own"] += own
        return gov.update()

    assert after(10, busy=40, own=40) == 4 and torch.get_num_threads() == 4  # only we were busy
    assert after(10, busy=40, own=20) == 2 and torch.get_num_threads() == 2  # others kept 2 cores busy
    assert after(10, busy=35, own=30) == 4  # others 0.5 of a core: not enough to give a thread up
    assert after(10, busy=100, own=5) == 1  # others above the core count: one thread still runs
    gov._last = (clock["t"], None, clock["own"])  # no /proc/stat: the count stays
    assert after(10, busy=0, own=10) == 1


def test_governor_waits_for_its_interval(restore_threads):
    gov = threads.ThreadGovernor(interval=3600.0)
    torch.set_num_threads(1)
    gov.threads = 1
    assert gov.update() == 1 and torch.get_num_threads() == 1


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="scheduling policies are Linux-only")
def test_loader_worker_init_lowers_priority_of_its_process_but_never_to_idle():
    """Niced, but at the normal policy: SCHED_IDLE workers got no CPU beside another busy process."""
    code = ("import os; from volt3d.threads import loader_worker_init; loader_worker_init(0); "
            "print(os.sched_getscheduler(0) == os.SCHED_OTHER, os.nice(0))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", str(threads.LOADER_NICE)] and threads.LOADER_NICE > 0


def test_configure_threads(restore_threads):
    assert threads.configure_threads(1) == 1 and torch.get_num_threads() == 1
    assert threads.configure_threads(None) == threads.available_cores()
    with pytest.raises(ValueError, match="threads must be >= 1"):
        threads.configure_threads(-1)
