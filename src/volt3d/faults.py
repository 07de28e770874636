"""What stops a training run, and how: its errors, Ctrl-C, and the last checkpoint it can be resumed from.

``docs/reliability.md`` lists the faults tried on these: weights are checked finite before every checkpoint
write (:class:`NonFiniteWeightsError`, nothing written); non-finite steps are skipped, then abort
(:class:`NonFiniteLossError`); unreadable samples are replaced and counted (:class:`BadDataError` past
``max_bad_samples``); Ctrl-C stops after the current step, saves ``checkpoints/last`` and raises
:class:`TrainingInterrupted`. Every message names the last good checkpoint.
"""

from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path

from volt3d.checkpoint import healthy_step
from volt3d.data.batching import BadDataError

logger = logging.getLogger(__name__)

__all__ = ["BadDataError", "CtrlC", "NonFiniteLossError", "NonFiniteWeightsError", "TrainingInterrupted",
           "last_good_checkpoint"]


class NonFiniteLossError(RuntimeError):
    """Training stopped: the loss, gradient or weights stayed non-finite."""


class NonFiniteWeightsError(NonFiniteLossError):
    """The model's weights hold NaN or inf at a checkpoint: nothing was written."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C: training stopped after a step and saved ``checkpoints/last``; the message says where."""


def last_good_checkpoint(run: Path) -> str:
    """``RUN/checkpoints/last (step 12)``: the newest checkpoint of ``run`` that exists, matches its checksums
    and holds finite weights; or says that there is none."""
    found = [(step, d) for d in (run / "checkpoints" / n for n in ("last", "last.old", "best"))
             if (step := healthy_step(d)) is not None]
    if not found:
        return "none (no finite checkpoint has been written to this run)"
    step, d = max(found, key=lambda x: x[0])
    return f"{d} (step {step})"


class CtrlC:
    """While training, the first SIGINT (Ctrl-C) asks the loop to stop after the current step (``hit``);
    a second one raises KeyboardInterrupt at once. Installed only in the main thread."""

    def __init__(self):
        self.hit, self.installed, self.old = False, False, None

    def __enter__(self) -> CtrlC:
        if threading.current_thread() is threading.main_thread():
            self.old, self.installed = signal.signal(signal.SIGINT, self._handle), True
        return self

    def _handle(self, signum, frame) -> None:
        if self.hit:
            raise KeyboardInterrupt
        self.hit = True
        logger.warning("interrupted: stopping after this step to save checkpoints/last "
                       "(Ctrl-C again to stop at once, without saving)")

    def __exit__(self, *exc) -> None:
        if self.installed:
            signal.signal(signal.SIGINT, self.old if self.old is not None else signal.SIG_DFL)
