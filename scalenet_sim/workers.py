"""Process hygiene shared by every pool of spawned workers (sweeps, data generation)."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading

__all__ = ["exit_with_parent"]


def exit_with_parent() -> None:
    """End this (spawned worker) process as soon as the process that started it ends.

    Call it first thing in a worker (e.g. as a pool's ``initializer``). A thread waits on the pipe
    that ``multiprocessing`` keeps open from the parent (it closes when the parent dies, however
    it dies) and ends the process at once; on Linux the kernel is also asked to send ``SIGKILL``
    at the parent's death (``PR_SET_PDEATHSIG``), which works even while Python is stuck in
    native code. Without it, a ``kill -9`` of the parent leaves its workers running for good.
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the thread below suffices
            pass
    parent = multiprocessing.parent_process()
    if parent is None:  # pragma: no cover - always set in a spawned child
        return

    def watch() -> None:
        parent.join()  # returns when the parent's end of the spawn pipe closes
        os._exit(70)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()
    if parent.pid is not None and os.getppid() != parent.pid:  # the parent died before prctl
        os._exit(70)
