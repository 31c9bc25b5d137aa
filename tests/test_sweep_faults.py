"""Real faults in sweeps: agents that exit, kill or hang their worker; a killed sweep; bad rows.

The misbehaving agents live in this module; spawned workers import them as
``test_sweep_faults:<Name>`` (pytest puts ``tests/`` on the path that the workers inherit).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.simple import ConstantAgent
from scalenet_sim.cli import main
from scalenet_sim.evaluation import SweepConfig, run_sweep, write_report
from scalenet_sim.evaluation.pool import describe_exit
from scalenet_sim.evaluation.report import read_summary
from scalenet_sim.evaluation.store import read_episodes

ROOT = Path(__file__).resolve().parents[1]
ENV = {"highway-v0": {"vehicles_count": 5, "duration": 3}}


class _Misbehaving(ConstantAgent):
    """Acts normally for two steps, then does ``misbehave()`` (unless ``SWEEP_FAULTS_OFF``)."""

    def reset(self, seed: int | None = None) -> None:
        self.steps = 0

    def act(self, observation, info):
        self.steps += 1
        if self.steps == 2 and not os.environ.get("SWEEP_FAULTS_OFF"):
            self.misbehave()
        return 1

    def misbehave(self) -> None:
        raise NotImplementedError


class ExitAgent(_Misbehaving):
    def misbehave(self) -> None:
        sys.exit(3)


class OsExitAgent(_Misbehaving):
    def misbehave(self) -> None:
        os._exit(7)


class SegfaultAgent(_Misbehaving):
    def misbehave(self) -> None:
        ctypes.string_at(0)  # reads address 0: SIGSEGV


class SigkillAgent(_Misbehaving):
    def misbehave(self) -> None:
        os.kill(os.getpid(), signal.SIGKILL)  # what the OOM killer does


class HangAgent(_Misbehaving):
    def misbehave(self) -> None:
        time.sleep(3600)


def _failed_by_agent(out: Path) -> dict[str, str]:
    return {
        r["agent"]: r["error"] for r in read_episodes(out / "episodes.csv") if r["status"] != "ok"
    }


def test_describe_exit_names_signals_and_statuses() -> None:
    assert "SIGKILL" in describe_exit(-9) and "out-of-memory" in describe_exit(-9)
    assert "SIGSEGV" in describe_exit(-11) and "segmentation" in describe_exit(-11)
    assert "status 7" in describe_exit(7)


@pytest.mark.slow
def test_workers_that_exit_die_or_hang_become_failed_rows_and_the_sweep_finishes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    faulty = ["ExitAgent", "OsExitAgent", "SegfaultAgent", "SigkillAgent", "HangAgent"]
    config = tmp_path / "faults.toml"
    agents = ", ".join(['"idle"', *(f'"test_sweep_faults:{a}"' for a in faulty)])
    config.write_text(
        f"agents = [{agents}]\nepisodes = 1\nepisode_timeout = 15\n"
        '[envs."highway-v0"]\nvehicles_count = 5\nduration = 3\n'
    )
    out = tmp_path / "out"
    started = time.monotonic()
    code = main(["sweep", str(config), "--out", str(out), "--no-progress", "--workers", "2"])
    elapsed = time.monotonic() - started
    assert code == 1  # failed episodes: exit status 1, not 0
    rows = read_episodes(out / "episodes.csv")
    assert len(rows) == 6  # every episode has exactly one row
    assert [r["status"] for r in rows if r["agent"] == "idle"] == ["ok"]
    errors = _failed_by_agent(out)
    assert "sys.exit(3)" in errors["test_sweep_faults:ExitAgent"]
    assert "exited with status 7" in errors["test_sweep_faults:OsExitAgent"]
    # a segfault shows as SIGSEGV, or as SIGABRT where a fault handler (Python's faulthandler,
    # torch's) reports it and then aborts
    assert any(
        f"killed by {s}" in errors["test_sweep_faults:SegfaultAgent"]
        for s in ("SIGSEGV", "SIGABRT")
    )
    assert "SIGKILL" in errors["test_sweep_faults:SigkillAgent"]
    assert "timed out" in errors["test_sweep_faults:HangAgent"]
    assert "timeout_s of 15 s" in errors["test_sweep_faults:HangAgent"]
    assert (out / "report.md").is_file() and (out / "summary.csv").is_file()
    assert "5 episode(s) failed" in capsys.readouterr().err
    assert elapsed < 600  # sanity bound only: the hang was cut at 15 s, not 3600 s

    # The faults were transient: --retry-failed runs exactly the failed episodes again.
    monkeypatch.setenv("SWEEP_FAULTS_OFF", "1")
    code = main(
        [
            "sweep",
            str(config),
            "--out",
            str(out),
            "--no-progress",
            "--workers",
            "2",
            "--retry-failed",
        ]
    )
    assert code == 0
    rows = read_episodes(out / "episodes.csv")
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                stat = (entry / "stat").read_text()
                ppid = int(stat.rsplit(")", 1)[1].split()[1])
                if ppid == pid:
                    found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
def test_workers_exit_within_seconds_of_a_kill_9_of_the_sweep(tmp_path: Path) -> None:
    """Linux: the workers are found in /proc (this project's machines and CI are Linux)."""
    config = tmp_path / "orphans.toml"
    config.write_text(
        'agents = ["test_sweep_faults:HangAgent"]\nepisodes = 2\n'
        '[envs."highway-v0"]\nvehicles_count = 5\nduration = 3\n'
    )
    command = [sys.executable, "-m", "scalenet_sim.cli", "sweep", str(config)]
    command += ["--out", str(tmp_path / "out"), "--no-progress", "--workers", "2"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)])}
    process = subprocess.Popen(
        command, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while time.monotonic() < deadline and len(workers) < 2:
            # the resource tracker is a child too; the workers are the spawned episode runners
            workers = [
                p
                for p in _children(process.pid)
                if "spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace")
            ]
            time.sleep(0.2)
        assert len(workers) == 2, "the sweep did not start its two workers within 120 s"
        time.sleep(3)  # both are now inside their (hanging) episodes
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
        gone_by = time.monotonic() + 10
        while time.monotonic() < gone_by and any(_alive(p) for p in workers):
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers), "workers outlived the sweep by 10 s"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)


def test_a_local_ray_starts_its_workers_at_the_sweep_priority(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import scalenet_sim.evaluation.runner as runner

    monkeypatch.delenv(runner.RAY_NICENESS_ENV, raising=False)
    with runner._workers_at_our_priority():
        assert os.environ[runner.RAY_NICENESS_ENV] == str(os.nice(0))
    assert runner.RAY_NICENESS_ENV not in os.environ
    monkeypatch.setenv(runner.RAY_NICENESS_ENV, "10")  # the user's choice is kept
    with runner._workers_at_our_priority():
        assert os.environ[runner.RAY_NICENESS_ENV] == "10"
    assert os.environ[runner.RAY_NICENESS_ENV] == "10"


@pytest.mark.slow
def test_ray_tasks_that_die_or_hang_become_failed_rows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Ray's workers find this module through the environment of the Ray instance started here
    path = [str(ROOT / "tests"), str(ROOT), os.environ.get("PYTHONPATH", "")]
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in path if p))
    import scalenet_sim.evaluation.runner as runner

    # A task's timeout runs from its start, which it marks on the driver's clock actor: a loaded
    # machine that is slow to start Ray workers (a sweep, two trainers beside the test suite) once
    # timed out every task, the healthy one too, when the clock ran from submission.
    assert runner.RAY_STARTUP_S == 300.0
    config = SweepConfig(
        envs=ENV,
        agents=("idle", "test_sweep_faults:OsExitAgent", "test_sweep_faults:HangAgent"),
        episodes=1,
        episode_timeout=15,
    )
    results = run_sweep(config, out=tmp_path / "ray", workers=2, backend="ray", progress=False)
    errors = _failed_by_agent(tmp_path / "ray")
    assert len(results.episodes) == 3 and results.failed == 2
    assert "Ray task failed" in errors["test_sweep_faults:OsExitAgent"]
    assert "s after it started, over its timeout_s of 15 s" in errors["test_sweep_faults:HangAgent"]
    # --retry-failed on Ray: the two failed episodes run again (the faults are off now)
    monkeypatch.setenv("SWEEP_FAULTS_OFF", "1")
    again = run_sweep(
        config, out=tmp_path / "ray", workers=2, backend="ray", progress=False, retry_failed=True
    )
    assert again.ran == 2 and again.failed == 0 and len(again.episodes) == 3
    # a task no worker starts within RAY_STARTUP_S of its submission fails, and says so
    monkeypatch.setattr(runner, "RAY_STARTUP_S", 0.2)
    late = run_sweep(config, out=tmp_path / "late", workers=2, backend="ray", progress=False)
    assert late.failed == 3
    assert {e for e in _failed_by_agent(tmp_path / "late").values()} == {
        "no Ray worker started the episode within 0.2 s of its submission; its Ray task was "
        "cancelled"
    }


# ---------------------------------------------------------------------- damaged rows


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rows") / "sweep"
    config = SweepConfig(envs=ENV, agents=("idle",), densities=(1.0,), episodes=3)
    results = run_sweep(config, out=out, workers=1, progress=False)
    assert results.failed == 0 and len(results.episodes) == 3
    return out


def _copy(folder: Path, target: Path) -> Path:
    target.mkdir()
    for name in ("config.json", "episodes.csv"):
        (target / name).write_bytes((folder / name).read_bytes())
    return target


def _finished_count(out: Path) -> int:
    summary = read_summary(out / "summary.csv")
    return {int(r["finished"]) for r in summary if r["metric"] == "collided"}.pop()


@pytest.mark.slow
def test_a_duplicated_row_is_never_counted_and_its_episode_is_rerun(
    finished: Path, tmp_path: Path
) -> None:
    out = _copy(finished, tmp_path / "dup")
    lines = (out / "episodes.csv").read_text().splitlines(keepends=True)
    (out / "episodes.csv").write_text("".join([*lines, lines[2]]))  # episode 1 twice
    with pytest.warns(RuntimeWarning, match=r"2 damaged or duplicated row.*has 2 rows"):
        write_report(out)
    # the report counts neither copy (which one is right cannot be told) ...
    assert _finished_count(out) == 2
    # ... and the sweep moves both aside and runs the episode again
    config = SweepConfig.from_dict(json.loads((out / "config.json").read_text())["config"])
    with pytest.warns(RuntimeWarning, match=r"moved to episodes.rejected.csv"):
        results = run_sweep(config, out=out, progress=False)
    assert results.ran == 1 and len(results.episodes) == 3
    assert len(read_episodes(out / "episodes.csv")) == 3
    assert _finished_count(out) == 3
    rejected = (out / "episodes.rejected.csv").read_text()
    assert rejected.count("has 2 rows") == 2  # both copies kept there, with the reason


@pytest.mark.slow
def test_a_row_cut_mid_line_then_ended_by_a_newline_is_rerun(
    finished: Path, tmp_path: Path
) -> None:
    out = _copy(finished, tmp_path / "cut")
    lines = (out / "episodes.csv").read_text().splitlines(keepends=True)
    lines[3] = lines[3][: len(lines[3]) // 2] + "\n"  # episode 2 cut in the middle
    (out / "episodes.csv").write_text("".join(lines))
    with pytest.warns(RuntimeWarning, match=r"line 4: too few fields"):
        write_report(out)
    assert _finished_count(out) == 2
    config = SweepConfig.from_dict(json.loads((out / "config.json").read_text())["config"])
    with pytest.warns(RuntimeWarning):
        results = run_sweep(config, out=out, progress=False)
    assert results.ran == 1 and _finished_count(out) == 3
    assert sorted(int(r["episode"]) for r in read_episodes(out / "episodes.csv")) == [0, 1, 2]
