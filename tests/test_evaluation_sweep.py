"""Sweeps end to end on the real highway-env: local pool, Ray, resume, kill -9, failures, CLI."""

from __future__ import annotations

import contextlib
import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.simple import ConstantAgent
from scalenet_sim.cli import main
from scalenet_sim.evaluation import METRICS, SweepConfig, run_sweep
from scalenet_sim.evaluation.store import KEY_COLUMNS, read_episodes

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SMALL = SweepConfig(
    name="small",
    envs={"highway-v0": {"vehicles_count": 8, "duration": 4}},
    agents=("idle", "random"),
    densities=(1.0, 2.0),
    episodes=2,
)
#: Columns that must agree between runs: all but wall-clock measurements and the host.
STABLE = [*KEY_COLUMNS, "seed", "status", "predictor", "vehicles_count"] + [
    name for name, metric in METRICS.items() if metric.deterministic
]


class FailingAgent(ConstantAgent):
    """Raises at its third step; workers build it from ``test_evaluation_sweep:FailingAgent``."""

    name = "failing"

    def reset(self, seed: int | None = None) -> None:
        self.steps = 0

    def act(self, observation, info):
        self.steps += 1
        if self.steps == 3:
            raise RuntimeError("a deliberate failure inside the agent")
        return 1


def stable(rows: list[dict]) -> dict:
    return {
        (r["env"], r["agent"], r["density"], int(r["episode"])): {c: r[c] for c in STABLE}
        for r in rows
    }


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "two"
    results = run_sweep(SMALL, out=out, workers=2, progress=False)
    assert results.ran == 8 and results.failed == 0
    return out


def test_small_sweep_writes_every_output(two_workers: Path) -> None:
    for name in (
        "episodes.csv",
        "summary.csv",
        "paired.csv",
        "report.md",
        "config.json",
        "collision_rate.png",
        "speed.png",
        "prediction_rmse.png",
        "ttc.png",
    ):
        assert (two_workers / name).is_file(), name
    rows = read_episodes(two_workers / "episodes.csv")
    assert len(rows) == 8 and {r["status"] for r in rows} == {"ok"}
    assert {r["config_hash"] for r in rows} == {SMALL.config_hash}
    assert all(r["highway_env_version"] and r["scalenet_sim_version"] for r in rows)
    assert {r["vehicles_count"] for r in rows} == {"8", "16"}  # scaled with the density
    assert all(float(r["measured_density"]) > 0 and float(r["steps"]) >= 1 for r in rows)
    assert all(r["predictor"] == "cv" for r in rows)  # the agents declare none
    # Paired: both agents met the same seed in each cell.
    seeds = {(r["density"], r["episode"], r["agent"]): r["seed"] for r in rows}
    assert all(seeds[d, e, "idle"] == seeds[d, e, "random"] for d, e, _ in seeds)
    report = (two_workers / "report.md").read_text()
    assert "**0 failed**" in report and "| highway-v0 | idle | 1.0 |" in report


def test_one_and_two_workers_give_identical_episodes(two_workers: Path, tmp_path) -> None:
    run_sweep(SMALL, out=tmp_path / "one", workers=1, progress=False)
    one = stable(read_episodes(tmp_path / "one" / "episodes.csv"))
    two = stable(read_episodes(two_workers / "episodes.csv"))
    assert one == two


def test_rerun_resumes_and_other_configs_are_refused(two_workers: Path) -> None:
    before = (two_workers / "episodes.csv").read_text()
    results = run_sweep(SMALL, out=two_workers, workers=2, progress=False)
    assert results.ran == 0 and len(results.episodes) == 8
    assert (two_workers / "episodes.csv").read_text() == before
    with pytest.raises(FileExistsError, match=r"different sweep \(episodes: 2 in .*, 3 now"):
        run_sweep(SMALL.replace(episodes=3), out=two_workers, progress=False)


def test_a_folder_that_is_not_a_sweep_is_not_touched(tmp_path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not empty"):
        run_sweep(SMALL, out=tmp_path, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_report_is_rebuilt_from_episodes_csv(two_workers: Path, capsys) -> None:
    (two_workers / "report.md").unlink()
    (two_workers / "summary.csv").unlink()
    assert main(["report", str(two_workers)]) == 0
    assert (two_workers / "report.md").is_file() and (two_workers / "summary.csv").is_file()
    assert "| highway-v0 | random | 2.0 |" in capsys.readouterr().out


def test_failing_agent_gives_failed_rows_and_the_rest_finish(tmp_path, capsys) -> None:
    config = tmp_path / "failing.toml"
    config.write_text(
        'agents = ["idle", "test_evaluation_sweep:FailingAgent"]\nepisodes = 2\n'
        '[envs."highway-v0"]\nvehicles_count = 8\nduration = 4\n'
    )
    out = tmp_path / "out"
    assert main(["sweep", str(config), "--out", str(out), "--no-progress"]) == 1
    rows = read_episodes(out / "episodes.csv")
    status = {(r["agent"], r["episode"]): r["status"] for r in rows}
    assert status == {
        ("idle", "0"): "ok",
        ("idle", "1"): "ok",
        ("test_evaluation_sweep:FailingAgent", "0"): "failed",
        ("test_evaluation_sweep:FailingAgent", "1"): "failed",
    }
    failed = [r for r in rows if r["status"] == "failed"]
    assert all("RuntimeError: a deliberate failure" in r["error"] for r in failed)
    assert all("Traceback (most recent call last)" in r["error"] for r in failed)
    assert "**2 failed**" in (out / "report.md").read_text()
    assert "2 episode(s) failed" in capsys.readouterr().err


def test_ray_backend_gives_the_local_rows(two_workers: Path, tmp_path) -> None:
    pytest.importorskip("ray")
    results = run_sweep(SMALL, out=tmp_path / "ray", workers=2, backend="ray", progress=False)
    assert results.ran == 8 and results.failed == 0
    assert stable(read_episodes(tmp_path / "ray" / "episodes.csv")) == stable(
        read_episodes(two_workers / "episodes.csv")
    )


def test_kill_9_then_rerun_leaves_every_episode_exactly_once(tmp_path) -> None:
    config = tmp_path / "kill.toml"
    config.write_text(
        'agents = ["idle"]\nepisodes = 8\n[envs."highway-v0"]\nvehicles_count = 8\nduration = 4\n'
    )
    out = tmp_path / "out"
    command = [sys.executable, "-m", "scalenet_sim.cli", "sweep", str(config), "--out", str(out)]
    command += ["--no-progress", "--workers", "1"]
    process = subprocess.Popen(
        command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )  # fmt: skip
    episodes = out / "episodes.csv"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            if episodes.exists() and len(episodes.read_text().splitlines()) >= 3:  # 2 rows
                break
            if process.poll() is not None:
                pytest.fail(f"the sweep ended before it could be killed (rc {process.returncode})")
            time.sleep(0.05)
        else:
            pytest.fail("the sweep wrote no rows within 120 s")
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        # The pool's worker is in the same session: take it down too.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    written = len(read_episodes(episodes))
    assert 2 <= written < 8
    results = run_sweep(SweepConfig.from_toml(config), out=out, progress=False)
    assert results.ran == 8 - written
    with episodes.open(newline="") as handle:
        keys = [(r["env"], r["agent"], r["density"], r["episode"]) for r in csv.DictReader(handle)]
    assert sorted(keys) == sorted(set(keys)) and len(keys) == 8


_AFTER_INTERSECTION = """
import sys
from scalenet_sim.evaluation import SweepConfig, compute_metrics
from scalenet_sim.evaluation import episode
if sys.argv[1] == "off":
    episode.restore_vehicle_constants = lambda: None
highway = SweepConfig(envs={"highway-v0": {"vehicles_count": 10, "duration": 6}}, agents=("idm",))
intersection = SweepConfig(envs={"intersection-v0": {"duration": 2}}, agents=("idle",))
first = episode.run_episode(highway.tasks()[0])
assert episode.run_episode(intersection.tasks()[0]).status == "ok"
again = episode.run_episode(highway.tasks()[0])
a, b = compute_metrics(first.trace), compute_metrics(again.trace)
print(a["pred_rmse_4s"] == b["pred_rmse_4s"] and a["distance"] == b["distance"])
"""


@pytest.mark.parametrize("restore", ["on", "off"])
def test_an_intersection_episode_does_not_change_the_next_episode(restore: str) -> None:
    # highway-env's intersection env rewrites IDMVehicle's class constants for the whole process;
    # a worker restores them before every episode ("off" shows that the check can fail).
    result = subprocess.run(
        [sys.executable, "-c", _AFTER_INTERSECTION, restore],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == ("True" if restore == "on" else "False")
