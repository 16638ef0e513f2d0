"""SIGTERM (a cluster's preemption notice) as a flag that training and evaluation poll between steps, so
that they save what they have and stop with ``Preempted``; rerunning the command resumes."""

from __future__ import annotations

import signal
import threading
from pathlib import Path


class Preempted(RuntimeError):
    """Training stopped on SIGTERM after saving a checkpoint; rerun the same command to resume."""

    def __init__(self, step: int, path: Path):
        self.step, self.path = step, path
        super().__init__(f"preempted (SIGTERM) at step {step}; checkpoint {path}; rerun to resume")


class SigtermFlag:
    """Set on SIGTERM while installed; restores the previous handler on exit."""

    def __init__(self):
        self.set, self._old = False, None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGTERM, self._handle)
        return self

    def _handle(self, signum, frame):
        self.set = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)
