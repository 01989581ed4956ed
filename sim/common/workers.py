"""Worker processes that never outlive their parent, and the one-line error they send back.

`die_with_parent(parent_pid)` is a process-pool initializer: the worker is killed when the main
process dies, so no orphan keeps writing after a kill -9 of the command (Linux: PR_SET_PDEATHSIG
through ctypes; elsewhere a daemon thread that polls os.getppid()). `JobError` is an exception
that always pickles (a message and an exit status), for errors raised in a worker. The job
runner (`sim.common.jobs`) applies these guards to every worker it starts, process or Ray task.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

from sim.common.errors import one_line

__all__ = ["ONE_THREAD_ENV", "JobError", "die_with_parent"]

_PR_SET_PDEATHSIG = 1

# One BLAS thread per worker: multi-threaded reductions change the last bits of the UKF between
# runs, and the same seed must give the same bytes (the process pool and Ray workers alike).
ONE_THREAD_ENV = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                    "MKL_NUM_THREADS")}


class JobError(RuntimeError):
    """A job failed; str() is one line. `code` is the exit status a CLI returns (2: the user's
    input or what is on disk is the cause, 1: the work itself failed)."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message, code)

    def __str__(self) -> str:
        return one_line(self.args[0])

    @property
    def code(self) -> int:
        return int(self.args[1])


def die_with_parent(parent_pid: int) -> None:
    """Make this process die when `parent_pid` (its parent) dies. Call first thing in a worker."""
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    else:  # pragma: no cover - no prctl
        def watch():
            while os.getppid() == parent_pid:
                time.sleep(0.5)
            os._exit(1)
        threading.Thread(target=watch, daemon=True, name="parent-watchdog").start()
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)
