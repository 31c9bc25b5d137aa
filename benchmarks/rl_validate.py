"""Model selection on validation episodes: which snapshot of an RL run to ship (issue 16).

A run trained with ``train-agent --snapshots`` keeps the model of every evaluation in
``<run>/snapshots/<steps>/``. Its learning curve (``curve.csv``) scores each on 5 episodes, too
few to choose by: at 2·10⁴ steps the best of those favoured speed bought with risk. This script
plays the snapshots at ``--steps`` of every run given on validation episodes — the study's env,
traffic and densities, but the episodes of another sweep seed (the study's is 0, so none of its
episodes is a validation episode) — with the evaluator itself (``scalenet_sim.evaluation``, the
agent given as ``agents.rl:SB3Agent?path=…``), and chooses per run, by a rule fixed before
any study episode was played:

    the highest mean episode return (highway-env's reward, what the agent was trained on)
    over the validation episodes of all densities; a tie goes to fewer collisions, then to
    the later snapshot.

It writes the validation sweep (``episodes.csv``, its report) into ``--out``, ``selection.json``
there (every snapshot's validation numbers and the choice of each run), and copies the chosen
snapshot's agent files into ``<run>/validated/`` (``ship.sh`` with ``CHECKPOINT=validated``
ships them). Re-running resumes the sweep; nothing in ``validated/`` is replaced by a
different choice without ``--replace``.

    python benchmarks/rl_validate.py runs/rl50k-st/dqn-pred-s0 runs/rl50k-st/dqn-graph-s0
        --workers 2 --out benchmarks/results/rl/validation-50k-st   (one command line)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from agents.rl import CONFIG_FILE, POLICY_FILE, snapshot_dir

#: The snapshots played by default: every 8 000 steps from 10 000 to the 5·10⁴-step end.
DEFAULT_STEPS = (10_000, 18_000, 26_000, 34_000, 42_000, 50_000)
VALIDATED_DIR = "validated"
AGENT_FACTORY = "agents.rl:SB3Agent"


def _shown(path: Path) -> str:
    """``path`` relative to the working directory where it lies below it, else absolute."""
    relative = os.path.relpath(path)
    return str(path) if relative.startswith("..") else relative


def agent_spec(run: Path, steps: int) -> str:
    """The evaluator's spec of one snapshot (its path relative to the working directory)."""
    path = snapshot_dir(run, steps)
    if not (path / CONFIG_FILE).is_file():
        raise FileNotFoundError(
            f"{path} holds no agent: train the run with `train-agent --snapshots` (or pick "
            f"--steps among {sorted(p.name for p in (run / 'snapshots').glob('*'))})"
        )
    text = _shown(path)
    if any(c in text for c in "?&="):
        raise ValueError(f"the snapshot path {text!r} may not contain '?', '&' or '='")
    return f"{AGENT_FACTORY}?path={text}"


def sweep_config(
    runs: list[Path],
    steps: list[int],
    *,
    episodes: int,
    densities: list[float],
    seed: int,
    env: str,
    vehicles_count: int,
    duration: float,
) -> dict[str, Any]:
    """The validation sweep: every (run, snapshot) on the same validation episodes."""
    return {
        "name": "rl-validation",
        "agents": [agent_spec(run, s) for run in runs for s in steps],
        "densities": densities,
        "episodes": episodes,
        "seed": seed,
        "envs": {env: {"vehicles_count": vehicles_count, "duration": duration}},
    }


def summarise(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per agent spec: episodes, mean return, collision rate, near misses per km, mean speed.

    Only the episodes that every agent of ``rows`` completed count (a failed episode — a worker
    that died, a timeout — leaves that episode out for all, so every snapshot is ranked on the
    same episodes); ``failed`` says how many of the agent's own failed.
    """
    by_agent: dict[str, list[dict[str, Any]]] = defaultdict(list)
    failed: dict[str, int] = defaultdict(int)
    completed: dict[tuple, set[str]] = defaultdict(set)
    for row in rows:
        episode = (row.get("env"), row.get("density"), row.get("episode"))
        if row.get("status") == "ok":
            completed[episode].add(row["agent"])
        else:
            failed[row["agent"]] += 1
    agents = {row["agent"] for row in rows}
    shared = {episode for episode, done in completed.items() if done == agents}
    for row in rows:
        episode = (row.get("env"), row.get("density"), row.get("episode"))
        if row.get("status") == "ok" and episode in shared:
            by_agent[row["agent"]].append(row)
    return {
        agent: {
            "episodes": len(group),
            "failed": failed[agent],
            "mean_return": float(np.mean([float(r["episode_return"]) for r in group])),
            "collision_rate": float(np.mean([float(r["collided"]) for r in group])),
            "near_misses_per_km": float(
                np.nanmean([float(r["near_misses_per_km"]) for r in group])
            ),
            "mean_speed": float(np.mean([float(r["mean_speed"]) for r in group])),
        }
        for agent, group in by_agent.items()
    }


def choose(candidates: dict[int, dict[str, float]]) -> int:
    """The rule: highest mean return, then fewer collisions, then the later snapshot."""
    if not candidates:
        raise ValueError("no validated snapshot to choose from (did every episode fail?)")
    return max(
        candidates,
        key=lambda s: (candidates[s]["mean_return"], -candidates[s]["collision_rate"], s),
    )


def copy_validated(run: Path, steps: int, replace: bool = False) -> Path:
    """Copy snapshot ``steps`` of ``run`` to ``<run>/validated/`` (refusing to replace another)."""
    source, target = snapshot_dir(run, steps), run / VALIDATED_DIR
    if (target / CONFIG_FILE).is_file():
        recorded = json.loads((target / CONFIG_FILE).read_text()).get("timesteps")
        if recorded == steps:
            return target
        if not replace:
            raise FileExistsError(
                f"{target} holds the snapshot of {recorded} steps, not {steps}: pass --replace "
                "to replace it"
            )
    target.mkdir(parents=True, exist_ok=True)
    for name in (CONFIG_FILE, POLICY_FILE):
        shutil.copy2(source / name, target / name)
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders trained with --snapshots")
    parser.add_argument("--out", type=Path, required=True, help="the validation sweep's folder")
    parser.add_argument(
        "--steps",
        default=",".join(map(str, DEFAULT_STEPS)),
        help="the snapshots to play, comma-separated (default: %(default)s)",
    )
    parser.add_argument("--episodes", type=int, default=10, help="per density (default 10)")
    parser.add_argument("--densities", default="2.0,2.5", help="default: the study's 2.0,2.5")
    parser.add_argument(
        "--seed", type=int, default=1, help="validation sweep seed (the study's is 0; default 1)"
    )
    parser.add_argument("--env", default="highway-interactive-v0")
    parser.add_argument("--vehicles-count", type=int, default=20)
    parser.add_argument("--duration", type=float, default=30)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--replace", action="store_true", help="replace a different validated/")
    args = parser.parse_args()
    if args.seed == 0:
        parser.error("--seed 0 is the study's sweep seed: validation episodes must be others")
    steps = [int(s) for s in args.steps.split(",") if s.strip()]
    densities = [float(d) for d in args.densities.split(",") if d.strip()]
    runs = [run.resolve() for run in args.runs]
    from scalenet_sim.evaluation.runner import run_sweep

    config = sweep_config(
        runs,
        steps,
        episodes=args.episodes,
        densities=densities,
        seed=args.seed,
        env=args.env,
        vehicles_count=args.vehicles_count,
        duration=args.duration,
    )
    results = run_sweep(config, args.out, workers=args.workers)
    numbers = summarise(results.episodes)
    selection: dict[str, Any] = {
        "rule": "highest mean episode return over all validation episodes; ties: fewer "
        "collisions, then the later snapshot",
        "sweep": {k: v for k, v in config.items() if k != "agents"},
        "runs": {},
    }
    for run in runs:
        candidates = {
            s: numbers[agent_spec(run, s)] for s in steps if agent_spec(run, s) in numbers
        }
        chosen = choose(candidates)
        target = copy_validated(run, chosen, replace=args.replace)
        selection["runs"][_shown(run)] = {
            "run": _shown(run),
            "chosen_steps": chosen,
            "validated": _shown(target),
            "snapshots": {str(s): candidates[s] for s in sorted(candidates)},
        }
        print(f"{_shown(run)}: snapshot {chosen} steps")
        for s in sorted(candidates):
            c = candidates[s]
            mark = " <- chosen" if s == chosen else ""
            print(
                f"  {s:>6}  return {c['mean_return']:6.2f}  collisions {c['collision_rate']:.2f}"
                f"  near misses/km {c['near_misses_per_km']:.2f}  speed {c['mean_speed']:.1f}"
                f"  ({c['episodes']} episodes, {c['failed']} failed){mark}"
            )
    (args.out / "selection.json").write_text(json.dumps(selection, indent=2) + "\n")


if __name__ == "__main__":
    main()
