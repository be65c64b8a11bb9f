"""Ending the processes a demo or soak started: SIGTERM by PID, SIGKILL after a grace period."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Sequence


def end_all(procs: Sequence[subprocess.Popen[bytes]], grace_s: float = 10.0) -> None:
    """SIGTERM every process still running (in the order given), then wait; SIGKILL the slow."""
    for proc in procs:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(5)
