"""``run_sweep``: every episode of a sweep on a local process pool or a Ray cluster, resumably.

The parent process makes the tasks, skips those already in ``OUT/episodes.csv``, sends the rest to
workers (spawned processes of :func:`~scalenet_sim.evaluation.pool.run_local`, or Ray tasks; a
worker that exits, crashes or hangs costs only its own episode, as a failed row), computes each
episode's metrics from the trace that comes back, and appends the row the moment it arrives.
Nothing a worker does depends on which worker it is or what it ran before
(:mod:`scalenet_sim.evaluation.episode`), so the rows are the same for any worker count and
either backend; only the wall-clock columns differ.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import re
import sys
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scalenet_sim.evaluation.config import EpisodeTask, SweepConfig, density_key
from scalenet_sim.evaluation.episode import EpisodeOutcome, failed_outcome, run_episode
from scalenet_sim.evaluation.metrics import compute_metrics
from scalenet_sim.evaluation.pool import run_local
from scalenet_sim.evaluation.store import (
    FIELD_COLUMNS,
    EpisodeStore,
    FolderLock,
    episode_columns,
    parse_row,
    row_key,
)

__all__ = [
    "BACKENDS",
    "FIELD_COLUMNS",
    "SweepResults",
    "episode_columns",
    "load_config",
    "parse_row",
    "run_sweep",
]

BACKENDS = ("local", "ray")


def load_config(config: SweepConfig | str | os.PathLike[str] | dict[str, Any]) -> SweepConfig:
    """A :class:`SweepConfig` from itself, a TOML path or a dict."""
    if isinstance(config, SweepConfig):
        return config
    if isinstance(config, dict):
        return SweepConfig.from_dict(config)
    return SweepConfig.from_toml(config)


@dataclass
class SweepResults:
    """What :func:`run_sweep` returns.

    Attributes:
        config: the sweep.
        episodes: one row per episode of the sweep (this run's and earlier runs'), in task order,
            numbers parsed (:func:`parse_row`).
        ran: episodes run by this call (the others were in ``episodes.csv`` already).
        out: the output folder, or None.
        wall_s: wall time of this call.
    """

    config: SweepConfig
    episodes: list[dict[str, Any]]
    ran: int = 0
    out: Path | None = None
    wall_s: float = 0.0
    _summary: list[dict[str, Any]] | None = field(default=None, repr=False)

    @property
    def failed(self) -> int:
        """Episodes whose row says ``failed``."""
        return sum(1 for r in self.episodes if r.get("status") != "ok")

    @property
    def summary(self) -> list[dict[str, Any]]:
        """:func:`~scalenet_sim.evaluation.summarize` of the episodes (computed once)."""
        if self._summary is None:
            from scalenet_sim.evaluation.stats import summarize

            self._summary = summarize(self.episodes, seed=self.config.seed)
        return self._summary


# ---------------------------------------------------------------------- checks


def check_agents(names: Iterable[str]) -> None:
    """Every agent is registered or a ``module:attr`` whose module can be found.

    And every agent given keyword arguments (``NAME?KEY=VALUE``) can be built with them.

    Raises:
        ValueError: naming the unknown agents and listing the registered ones, or naming the
            agent and the parameter its factory refuses.
    """
    import agents
    from scalenet_sim.evaluation.config import parse_agent_spec
    from scalenet_sim.evaluation.episode import load_agent

    registered = agents.agent_names()
    unknown = []
    with_kwargs = []
    for spec in names:
        name, kwargs = parse_agent_spec(spec)
        if ":" in name:
            module = name.partition(":")[0]
            try:
                found = importlib.util.find_spec(module) is not None
            except (ImportError, ValueError):
                found = False
            if not found:
                unknown.append(name)
                continue
        elif name not in registered:
            unknown.append(name)
            continue
        if kwargs:
            with_kwargs.append(spec)
    if unknown:
        raise ValueError(
            f"no agent named {', '.join(map(repr, unknown))}; registered agents: "
            f"{', '.join(registered)} (or give a module:attr factory)"
        )
    for spec in with_kwargs:  # built once here, so that a misspelt parameter fails no episode
        load_agent(spec)


def _refuse_foreign(out: Path) -> None:
    """Refuse a folder that holds files but no sweep (checked before anything is written)."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file; the sweep's output (--out) must be a folder")
    if (out / "config.json").exists() or not out.exists():
        return
    leftovers = [p.name for p in out.iterdir() if p.name != ".sweep.lock"]
    if leftovers:
        raise FileExistsError(
            f"{out} is not empty ({', '.join(sorted(leftovers)[:5])}) and holds no sweep "
            "config.json; choose a new or empty output folder"
        )


def _prepare_out(out: Path, config: SweepConfig) -> None:
    """Check that ``out`` is new, empty, or holds this very sweep; write its ``config.json``."""
    path = out / "config.json"
    if path.exists():
        try:
            saved = json.loads(path.read_text())
            saved_hash, saved_config = saved["config_hash"], saved["config"]
        except (ValueError, KeyError, TypeError):
            raise ValueError(
                f"{path} is not a sweep's config.json; use another output folder"
            ) from None
        if saved_hash != config.config_hash:
            diffs = config.differences(saved_config, str(path)) or [
                f"config hash {saved_hash} there, {config.config_hash} now"
            ]
            raise FileExistsError(
                f"{out} holds the results of a different sweep ({'; '.join(diffs)}); rerun with "
                "the same config to resume it, or choose another output folder"
            )
        return
    _refuse_foreign(out)
    from scalenet_sim.evaluation.episode import versions

    out.mkdir(parents=True, exist_ok=True)
    payload = {
        "config_hash": config.config_hash,
        "config": config.to_dict(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": " ".join(sys.argv),
        **versions(),
    }
    temporary = path.with_name("config.json.tmp")
    temporary.write_text(json.dumps(payload, indent=2) + "\n")
    os.replace(temporary, path)


# ---------------------------------------------------------------------- rows


def git_commit(path: str | os.PathLike[str] | None = None) -> str:
    """The commit of the git checkout that holds this package, ``-dirty`` if changed; or ``""``.

    ``git rev-parse HEAD`` in the package's folder, with ``-dirty`` appended when tracked files
    differ from it (``git status --porcelain --untracked-files=no``). ``""`` when the package
    is not a tracked file of a git checkout (an installed wheel, even one inside another
    repository's virtual environment), when git is missing, or when it fails: never raises.

    Args:
        path: the folder to ask (default: the ``scalenet_sim`` package's).
    """
    import subprocess

    folder = Path(path) if path is not None else Path(__file__).resolve().parents[1]

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(folder), *args],
                capture_output=True,
                text=True,
                timeout=10,
                check=False,
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    if path is None and git("ls-files", "--error-unmatch", "__init__.py") is None:
        return ""  # not a tracked package: the repository around it is not its source
    commit = git("rev-parse", "HEAD")
    if not commit:
        return ""
    status = git("status", "--porcelain", "--untracked-files=no")
    return commit + ("-dirty" if status else "")


def outcome_row(outcome: EpisodeOutcome, config: SweepConfig, commit: str = "") -> dict[str, Any]:
    """The ``episodes.csv`` row of one outcome; metrics computed here (a failure fails the row).

    Args:
        outcome: what the worker returned.
        config: the sweep (its metric thresholds).
        commit: the ``git_commit`` column (:func:`git_commit` at the sweep's start).
    """
    task = outcome.task
    row: dict[str, Any] = {
        "env": task.env,
        "agent": task.agent,
        "density": density_key(task.density),
        "episode": task.episode,
        **outcome.fields,
        "git_commit": commit,
        "status": outcome.status,
        "wall_s": outcome.wall_s,
        "error": outcome.error,
    }
    if outcome.status == "ok" and outcome.trace is not None:
        try:
            row.update(compute_metrics(outcome.trace, config.metric_params))
        except Exception:
            row["status"] = "failed"
            row["error"] = "computing the metrics failed:\n" + traceback.format_exc()
    return row


def _belongs(config: SweepConfig, tasks: list[EpisodeTask]) -> Callable[[dict], str | None]:
    """A check that a row is an episode of this sweep, with its seed and config hash."""
    by_key = {t.key: t for t in tasks}

    def belongs(row: dict[str, Any]) -> str | None:
        task = by_key.get(row_key(row))
        if task is None:
            return f"episode {row_key(row)} is not part of this sweep"
        if int(float(row["seed"])) != task.seed:
            return f"seed {row['seed']} is not this episode's seed {task.seed}"
        if row["config_hash"] != config.config_hash:
            return f"config_hash {row['config_hash']!r} is not this sweep's {config.config_hash!r}"
        return None

    return belongs


def _video_name(task: EpisodeTask) -> str:
    density = density_key(task.density) or "own"
    text = f"{task.env}_{task.agent}_{density}_{task.episode}"
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text) + ".gif"


# ---------------------------------------------------------------------- backends


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)
    import agents  # noqa: F401  (registers the agents)
    import scalenet_sim  # noqa: F401  (registers the envs)


#: [s] how long a Ray task may wait for a worker to start it (spawning the worker, importing
#: torch and highway-env, unpickling the task) before it becomes a failed row. Its ``timeout_s``
#: runs from the moment it started, so a loaded machine that is slow to start workers does not
#: turn healthy episodes into timeouts.
RAY_STARTUP_S = 300.0
#: [s] how often the driver asks which of its Ray tasks have started.
RAY_POLL_S = 0.5


#: Ray's setting of its workers' niceness (Ray starts them at 15, below every other process).
RAY_NICENESS_ENV = "RAY_worker_niceness"


@contextlib.contextmanager
def _workers_at_our_priority() -> Any:
    """While a local Ray instance starts: its workers get this process's niceness.

    Ray runs its workers at niceness 15 so that they yield to its own services. A sweep's
    workers *are* the job: at 15, beside two ordinary processes on a 2-core machine, they barely
    ran, and healthy episodes timed out. The local pool runs at this process's priority, and
    now so does Ray. A value the user set is kept.
    """
    if RAY_NICENESS_ENV in os.environ:
        yield
        return
    os.environ[RAY_NICENESS_ENV] = str(os.nice(0))
    try:
        yield
    finally:
        os.environ.pop(RAY_NICENESS_ENV, None)


class _StartClock:
    """Which Ray tasks have begun: each marks itself, first thing on its worker (a Ray actor)."""

    def __init__(self) -> None:
        self._started: set[int] = set()

    def mark(self, key: int) -> None:
        self._started.add(key)

    def started(self) -> list[int]:
        return sorted(self._started)


def _ray_episode(task: EpisodeTask, clock: Any, key: int) -> EpisodeOutcome:
    """:func:`run_episode` as a Ray task: the worker's imports, then tell ``clock`` it started.

    The imports (torch, highway-env, the agents: most of a fresh worker's start-up) come before
    the mark, as in the local pool's initializer, so they count against :data:`RAY_STARTUP_S`,
    not against the episode's ``timeout_s``.
    """
    _init_worker()
    clock.mark.remote(key)
    return run_episode(task)


@dataclass
class _RayTask:
    task: EpisodeTask
    key: int
    submitted: float  # [s] time.monotonic() on the driver
    started: float | None = None  # when the driver first saw its start mark

    def deadline(self) -> float:
        if self.started is None:
            return self.submitted + RAY_STARTUP_S
        return self.started + float(self.task.timeout_s or 0.0)


def _run_ray(
    tasks: list[EpisodeTask],
    workers: int,
    address: str | None,
    handle: Callable[[EpisodeOutcome], None],
) -> None:
    """Every task as a Ray task, at most ``workers`` in flight.

    A task that fails, dies or runs past its limit (then cancelled with ``force=True``, which
    kills its worker) becomes a failed outcome. Ray does not say when a task starts running, so
    each task marks itself on a small actor (:class:`_StartClock`) as it starts, and the driver
    polls it every :data:`RAY_POLL_S`: a task's ``timeout_s`` runs from the moment the driver
    sees its mark (a little after it started: never shorter than ``timeout_s``). A task with a
    ``timeout_s`` that no worker has started :data:`RAY_STARTUP_S` after its submission fails
    too. Tasks without a ``timeout_s`` run as long as they take.
    """
    try:
        import ray
    except ImportError:
        raise ValueError("the ray backend needs Ray: pip install 'scalenet-sim[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address:
            options["address"] = address
        else:
            options["num_cpus"] = workers
        if address:
            ray.init(**options)  # a cluster's workers run as that cluster was started
        else:
            with _workers_at_our_priority():
                ray.init(**options)
    clock = ray.remote(num_cpus=0)(_StartClock).remote()
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_episode)
    queue = list(reversed(tasks))
    running: dict[Any, _RayTask] = {}
    asked: Any = None  # the clock's answer in flight
    try:
        while queue or running:
            while queue and len(running) < workers:
                task = queue.pop()
                key = len(tasks) - len(queue) - 1
                running[remote.remote(task, clock, key)] = _RayTask(task, key, time.monotonic())
            timed = [r for r in running.values() if r.task.timeout_s]
            waiting = [r for r in timed if r.started is None]
            if waiting:
                if asked is None:
                    asked = clock.started.remote()
                ready, _ = ray.wait([asked], timeout=0)
                if ready:
                    try:
                        seen = set(ray.get(asked))
                    except ray.exceptions.RayError:  # the clock died: the startup limit holds
                        seen = set()
                    now = time.monotonic()
                    for r in waiting:
                        if r.key in seen:
                            r.started = now
                    asked = None
            wait_s = None
            if timed:
                wait_s = max(0.0, min(r.deadline() for r in timed) - time.monotonic())
                if any(r.started is None for r in timed):
                    wait_s = min(wait_s, RAY_POLL_S)
            done, _ = ray.wait(list(running), num_returns=1, timeout=wait_s)
            for ref in done:
                entry = running.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as error:
                    outcome = failed_outcome(
                        entry.task,
                        f"the Ray task failed: {error}",
                        time.monotonic() - entry.submitted,
                    )
                handle(outcome)
            now = time.monotonic()
            for ref, entry in list(running.items()):
                if not entry.task.timeout_s or now < entry.deadline():
                    continue
                ray.cancel(ref, force=True)
                del running[ref]
                if entry.started is None:
                    why = (
                        f"no Ray worker started the episode within {RAY_STARTUP_S:g} s of its "
                        "submission"
                    )
                else:
                    why = (
                        f"the episode timed out: {now - entry.started:.0f} s after it started, "
                        f"over its timeout_s of {entry.task.timeout_s:g} s"
                    )
                handle(
                    failed_outcome(
                        entry.task, f"{why}; its Ray task was cancelled", now - entry.submitted
                    )
                )
    finally:
        for ref in running:
            ray.cancel(ref, force=True)
        with contextlib.suppress(Exception):  # on a cluster the actor would outlive the sweep
            ray.kill(clock)
        if started_here:
            ray.shutdown()


# ---------------------------------------------------------------------- the sweep


def run_sweep(
    config: SweepConfig | str | os.PathLike[str] | dict[str, Any],
    out: str | os.PathLike[str] | None = None,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
    retry_failed: bool = False,
    report: bool = True,
) -> SweepResults:
    """Run every episode of a sweep that ``out`` does not hold yet.

    Args:
        config: a :class:`SweepConfig`, a TOML file, or a dict of its fields.
        out: output folder (``episodes.csv``, ``config.json``, the report); None keeps the rows in
            memory only. A folder holding a different sweep is refused, never overwritten.
        workers: parallel episodes (processes of the local pool; CPUs of a local Ray instance).
        backend: ``local`` (a spawn-safe process pool) or ``ray``.
        address: Ray cluster address (``ray://host:10001`` or ``auto``); None starts a local Ray.
        progress: show a progress bar with an ETA (stderr).
        retry_failed: run the failed episodes in ``out`` again (their rows are replaced).
        report: write ``summary.csv``, ``report.md`` and the plots into ``out`` at the end.

    Returns:
        :class:`SweepResults`. Failed episodes are rows with ``status="failed"`` and their
        cause in ``error`` (a traceback, a ``sys.exit()``, the exit status or signal of a worker
        that died, or a timeout); the sweep goes on past them, and ``retry_failed=True`` runs
        them again.

    Raises:
        ValueError: a bad argument, config or agent name.
        FileExistsError: ``out`` holds something else, or another sweep is writing it.
    """
    started = time.perf_counter()
    config = load_config(config)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer; got {workers!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    check_agents(config.agents)
    tasks = config.tasks()
    columns = episode_columns()
    rows: dict[tuple[str, str, str, int], dict[str, Any]] = {}
    out_path = Path(out) if out is not None else None
    store: EpisodeStore | None = None
    with contextlib.ExitStack() as closing:  # the store, then the folder's lock, on any exit
        if out_path is not None:
            store, rows = _open_out(closing, out_path, config, tasks, columns, retry_failed)
        todo = [t for t in tasks if t.key not in rows]
        bar = _progress(len(tasks), len(tasks) - len(todo), config.name, progress)
        handle = _recorder(config, rows, store, out_path, bar, git_commit())
        try:
            if todo:
                if backend == "ray":
                    _run_ray(todo, workers, address, handle)
                else:
                    run_local(todo, workers, handle, initializer=_init_worker)
        finally:
            if bar is not None:
                bar.close()
    ordered = [
        parse_row({c: rows[t.key].get(c, "") for c in columns}) for t in tasks if t.key in rows
    ]
    results = SweepResults(
        config=config,
        episodes=ordered,
        ran=len(todo),
        out=out_path,
        wall_s=time.perf_counter() - started,
    )
    if out_path is not None and report:
        from scalenet_sim.evaluation.report import write_report

        write_report(out_path)
    return results


def _open_out(
    closing: contextlib.ExitStack,
    out: Path,
    config: SweepConfig,
    tasks: list[EpisodeTask],
    columns: list[str],
    retry_failed: bool,
) -> tuple[EpisodeStore, dict[tuple[str, str, str, int], dict[str, Any]]]:
    """Lock ``out``, check or write its ``config.json``, open its ``episodes.csv``.

    The lock and the store are closed by ``closing``, the moment each is made (so a refusal
    part-way leaves nothing open).

    Returns:
        ``(the store, the rows it holds by key)``; with ``retry_failed``, the failed rows are
        dropped from both.
    """
    _refuse_foreign(out)
    closing.callback(FolderLock(out).close)
    _prepare_out(out, config)
    store = EpisodeStore(out / "episodes.csv", columns)
    closing.callback(store.close)
    rows = {k: parse_row(v) for k, v in store.open(_belongs(config, tasks)).items()}
    if retry_failed:
        failed = {k for k, r in rows.items() if r.get("status") != "ok"}
        if failed:
            store.drop(failed)
            rows = {k: r for k, r in rows.items() if k not in failed}
    return store, rows


def _recorder(
    config: SweepConfig,
    rows: dict[tuple[str, str, str, int], dict[str, Any]],
    store: EpisodeStore | None,
    out: Path | None,
    bar: Any,
    commit: str = "",
) -> Callable[[EpisodeOutcome], None]:
    """What is done with each outcome as it arrives: its row appended and kept, its video saved."""

    def handle(outcome: EpisodeOutcome) -> None:
        row = outcome_row(outcome, config, commit)
        if store is not None:
            store.append(row)
            if outcome.video is not None and out is not None:
                folder = out / "videos"
                folder.mkdir(exist_ok=True)
                target = folder / _video_name(outcome.task)
                if not target.exists():
                    target.write_bytes(outcome.video)
        rows[row_key(row)] = row
        if bar is not None:
            bar.update(1)
            failed = sum(1 for r in rows.values() if r.get("status") != "ok")
            if failed:
                bar.set_postfix(failed=failed)

    return handle


def _progress(total: int, done: int, name: str, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=done,
        desc=f"sweep {name}",
        unit="episode",
        file=sys.stderr,
        dynamic_ncols=True,
    )
