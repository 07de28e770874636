"""The CPU thread policy of volt3d, decided once and applied here.

Measured on the 2-core development machine (``benchmarks/README.md``, thread-policy tables):

- **Intra-op threads follow the load.** torch's CPU build runs its intra-op threads on GNU OpenMP;
  each parallel region ends at a barrier. On an idle machine two threads are fastest. Beside another
  CPU-bound process a thread is often descheduled and its partner waits at the barrier: two threads
  kept 18 % of their idle training speed (``OMP_WAIT_POLICY=PASSIVE``, which stops the spinning, kept
  47 % but cost 35 % when idle); one thread kept 96 % of its own, lower, idle speed. So
  :class:`ThreadGovernor` measures, every few seconds, how much CPU *other* processes use and sets
  threads = cores − (cores others keep busy), at least one: 51 % of the idle speed under that load
  for a training step, 61-64 % end to end. ``--threads N`` fixes N instead.
- **DataLoader workers run niced, at normal policy** (nice 10; :func:`loader_worker_init`), one torch
  thread each (PyTorch's own setting in workers). From the pre-decoded store a worker's batch is a gather
  and a few scalar draws (``volt3d.data.batching``): a few per cent of a core, so it needs a share of the
  CPU, not the cycles the training threads leave. ``SCHED_IDLE``, which suited the PNG-decoding workers
  beside two training threads, starved them beside any other CPU-bound process: training then waited on
  the loader (``benchmarks/README.md``, end-to-end table, idle and loaded). At nice 10 a worker gets about
  a tenth of a core against a normal-priority process and the rest only when it is free; its CPU time is
  still counted as "nice" by the kernel, so the governor does not mistake it for competing load.
"""

from __future__ import annotations

import os
import resource
import signal
import time

CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, which containers and ``taskset`` narrow)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def configure_threads(threads: int | None = None) -> int:
    """torch intra-op threads: ``threads``, else :func:`available_cores`; returns the number set."""
    import torch

    n = threads or available_cores()
    if n < 1:
        raise ValueError(f"threads must be >= 1, found {n}")
    torch.set_num_threads(n)
    return n


LOADER_NICE = 10


def loader_worker_init(worker_id: int) -> None:
    """``worker_init_fn`` of every volt3d DataLoader: nice :data:`LOADER_NICE` (see the module docstring);
    silently left as it is where the OS refuses. Workers ignore Ctrl-C (SIGINT reaches the whole process
    group): the main process decides what an interrupt means and stops them itself."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(LOADER_NICE)
    except (AttributeError, OSError):
        pass


def _busy_seconds() -> float | None:
    """CPU seconds all processes spent busy at normal priority since boot (``/proc/stat``: user,
    system, irq, softirq and steal; not nice, not idle), or None where there is no /proc/stat."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    user, _nice, system, _idle, _iowait, irq, softirq, steal = (int(v) for v in fields[1:9])
    return (user + system + irq + softirq + steal) / CLOCK_TICKS


def _own_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class ThreadGovernor:
    """Sets torch's intra-op threads from the load other processes put on the machine.

    ``update()`` is cheap and may be called every training step: at most every ``interval`` seconds
    it reads the CPU time used since the last reading by everything at normal priority, subtracts
    this process's own, and sets threads = cores − (other processes' cores, each counted from 0.75
    of it), clamped to [1, cores]. Without /proc/stat (not Linux) it keeps the thread count it started with.
    """

    def __init__(self, *, cores: int | None = None, interval: float = 5.0):
        import torch

        self.cores = cores or available_cores()
        self.interval = interval
        self.threads = torch.get_num_threads()
        self._last = self._reading()

    def _reading(self) -> tuple[float, float | None, float]:
        return time.monotonic(), _busy_seconds(), _own_seconds()

    def others(self, now: tuple[float, float | None, float]) -> float | None:
        """Cores kept busy by other processes between the last reading and ``now``."""
        (t0, busy0, own0), (t1, busy1, own1) = self._last, now
        if busy0 is None or busy1 is None or t1 <= t0:
            return None
        return max(0.0, (busy1 - busy0) - (own1 - own0)) / (t1 - t0)

    def update(self) -> int:
        """The thread count now in effect (changed when the load changed)."""
        now = self._reading()
        if now[0] - self._last[0] < self.interval:
            return self.threads
        others = self.others(now)
        self._last = now
        if others is not None:  # a core counts as taken from 0.75 of it on: short bursts do not
            threads = min(self.cores, max(1, self.cores - int(others + 0.25)))
            if threads != self.threads:
                import torch

                torch.set_num_threads(threads)
                self.threads = threads
        return self.threads
