"""Episode workers that may exit, crash or hang: every such end becomes a failed row.

:func:`run_local` runs tasks on spawned worker processes, one task at a time per worker, and
watches each worker's pipe *and* its process sentinel together. So, whatever a task does:

* returns an outcome (``ok``, or ``failed`` with a traceback, or a ``sys.exit()`` caught by
  :func:`~scalenet_sim.evaluation.episode.run_episode`) — the outcome is handled;
* kills its worker (``os._exit``, a segmentation fault, the OOM killer's ``SIGKILL``) — the task
  gets a failed outcome naming the exit status or the signal, and a new worker takes the next
  task;
* runs past its ``timeout_s`` (a blocked agent or env) — its worker is killed and the task gets a
  failed outcome saying so.

The parent never waits on one worker alone, so a death cannot block the sweep. Workers watch the
parent in turn: each runs a thread that waits on the pipe that ``multiprocessing`` keeps open from
the parent (it closes when the parent dies, however it dies) and ends the worker at once; on Linux
the kernel is asked to send ``SIGKILL`` too (``PR_SET_PDEATHSIG``). A ``kill -9`` of the sweep
therefore leaves no worker behind for more than about a second.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import signal
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from scalenet_sim.evaluation.config import EpisodeTask
from scalenet_sim.evaluation.episode import EpisodeOutcome, failed_outcome, run_episode
from scalenet_sim.workers import exit_with_parent

__all__ = ["describe_exit", "run_local"]

_STOP_GRACE_S = 2.0  # [s] a worker asked to stop gets this long before it is killed
#: [s] a new worker (spawned, importing torch and highway-env) must take its task within this
STARTUP_TIMEOUT_S = 300.0


def describe_exit(exitcode: int | None) -> str:
    """What a worker's exit status means, in words (``Process.exitcode``: −N is signal N)."""
    if exitcode is None:
        return "is still running"
    if exitcode >= 0:
        return f"exited with status {exitcode} (os._exit, or a crash inside native code)"
    try:
        name = signal.Signals(-exitcode).name
    except ValueError:
        name = f"signal {-exitcode}"
    cause = {
        "SIGKILL": " (the out-of-memory killer, or kill -9)",
        "SIGSEGV": " (a segmentation fault)",
        "SIGABRT": " (an abort: a failed assertion in native code, or a fatal error such as a "
        "segmentation fault that a fault handler reported before aborting)",
        "SIGBUS": " (a bus error)",
    }.get(name, "")
    return f"was killed by {name}{cause}"


# ---------------------------------------------------------------------- the worker side


def _worker_main(conn: Connection, initializer: Callable[[], None] | None) -> None:
    """A worker's life: take a task, send its outcome, until told to stop or orphaned."""
    exit_with_parent()
    if initializer is not None:
        initializer()
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if task is None:
            return
        function, argument = task
        conn.send(("started", None))  # the task's clock starts now, not at the worker's start
        conn.send(("done", function(argument)))


# ---------------------------------------------------------------------- the parent side


@dataclass
class _Worker:
    process: Any
    conn: Connection
    task: EpisodeTask | None = None
    running: bool = False
    """The worker said it started ``task`` (until then ``deadline`` is the start-up limit)."""
    started: float = 0.0
    deadline: float = math.inf


def _start(context: Any, initializer: Callable[[], None] | None) -> _Worker:
    parent_end, child_end = context.Pipe(duplex=True)
    process = context.Process(
        target=_worker_main, args=(child_end, initializer), name="scalenet-sim-episode"
    )
    process.daemon = True
    process.start()
    child_end.close()  # only the child holds it now: its death closes the pipe
    return _Worker(process=process, conn=parent_end)


def _stop(worker: _Worker, kill: bool = False) -> None:
    """Ask a worker to stop (or kill it), wait for it, release its pipe."""
    process = worker.process
    if not kill:
        try:
            worker.conn.send(None)
        except (OSError, ValueError):
            kill = True
    if not kill:
        process.join(_STOP_GRACE_S)
    if process.is_alive():
        process.kill()
        process.join(_STOP_GRACE_S)
    worker.conn.close()


def run_local(
    tasks: Sequence[EpisodeTask],
    workers: int,
    handle: Callable[[EpisodeOutcome], None],
    initializer: Callable[[], None] | None = None,
    function: Callable[[EpisodeTask], EpisodeOutcome] = run_episode,
) -> None:
    """Run every task on ``workers`` spawned processes; ``handle`` gets each outcome in turn.

    Args:
        tasks: the episodes; each one's ``timeout_s`` bounds its wall time (None: no bound).
        workers: processes at a time.
        handle: called in this process with every outcome, as it arrives (exactly once per task).
        initializer: run once in each new worker (a picklable top-level function).
        function: what a worker runs per task (a picklable top-level function).
    """
    context = multiprocessing.get_context("spawn")
    queue = deque(tasks)
    pool: list[_Worker] = []
    try:
        while queue or any(w.task is not None for w in pool):
            _assign(queue, pool, max(1, min(workers, len(tasks))), context, initializer, function)
            busy = [w for w in pool if w.task is not None]
            soonest = min(w.deadline for w in busy)
            timeout = None if soonest == math.inf else max(0.0, soonest - time.monotonic())
            ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout))
            for worker in busy:
                outcome = _collect(worker, ready)
                if outcome is None:
                    continue
                worker.task = None
                if worker.conn.closed:  # died or killed: replace it on the next round
                    pool.remove(worker)
                handle(outcome)
    finally:
        for worker in pool:
            _stop(worker, kill=worker.task is not None)


def _assign(
    queue: deque[EpisodeTask],
    pool: list[_Worker],
    size: int,
    context: Any,
    initializer: Callable[[], None] | None,
    function: Callable[[EpisodeTask], EpisodeOutcome],
) -> None:
    """Give queued tasks to idle workers, starting workers up to ``size``."""
    while queue:
        idle = next((w for w in pool if w.task is None), None)
        if idle is None:
            if len(pool) >= size:
                return
            idle = _start(context, initializer)
            pool.append(idle)
        task = queue.popleft()
        idle.task, idle.running, idle.started = task, False, time.monotonic()
        idle.deadline = idle.started + STARTUP_TIMEOUT_S  # until it says it started the task
        # a worker that died before it got the task is found by its sentinel
        with contextlib.suppress(OSError, ValueError):
            idle.conn.send((function, task))


def _collect(worker: _Worker, ready: set) -> EpisodeOutcome | None:
    """The outcome of a busy worker if it has one now: returned, died, or timed out."""
    task = worker.task
    assert task is not None
    elapsed = time.monotonic() - worker.started
    if worker.conn in ready:
        try:
            kind, payload = worker.conn.recv()
        except (EOFError, OSError):  # the pipe closed without an outcome: it died
            pass
        else:
            if kind == "done":
                return payload
            worker.running, worker.started = True, time.monotonic()  # the task's own clock
            limit = task.timeout_s
            worker.deadline = worker.started + limit if limit else math.inf
            return None
    elif worker.process.sentinel not in ready:
        if time.monotonic() < worker.deadline:
            return None
        _stop(worker, kill=True)
        if worker.running:
            what = f"it ran {elapsed:.0f} s, over its timeout_s of {task.timeout_s:g} s"
        else:
            what = f"its worker did not start it within {STARTUP_TIMEOUT_S:g} s"
        return failed_outcome(
            task,
            f"the episode timed out: {what} (a blocked agent or env?); its worker was killed",
            wall_s=elapsed,
        )
    worker.process.join(_STOP_GRACE_S)
    exitcode = worker.process.exitcode
    _stop(worker, kill=True)
    return failed_outcome(
        task,
        f"the worker process running this episode {describe_exit(exitcode)} after {elapsed:.1f} s;"
        " no outcome came back",
        wall_s=elapsed,
    )
