"""Whether this machine lets a process use SCHED_FIFO (CAP_SYS_NICE or an RLIMIT_RTPRIO above 0)."""

from __future__ import annotations

import functools
import subprocess
import sys

_TRY = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"


@functools.cache
def sched_fifo_allowed() -> bool:
    """Asked of a child process, so this one keeps its own scheduling."""
    return subprocess.run([sys.executable, "-c", _TRY], capture_output=True, timeout=30).returncode == 0
