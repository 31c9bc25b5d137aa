"""The same agents under two sweep settings, paired episode by episode (issue 16).

``rl_ablation.py`` pairs *different agents* on the same episodes and refuses folders whose env
settings differ. This asks the other question: how did *the same agents* drive when only an
observation setting changed (e.g. ``study-rl50k-kin-y12``, Kinematics' lateral column normalised
as on the training road, against the study's own sweeps)? For every agent both folders ran, the
per-episode difference ``B − A`` of a metric over the episodes both ran (the same env, density,
episode and traffic seed), pooled over those agents, with a 95 % bootstrap CI over the episodes.

Only settings that leave the traffic alone may differ (an observation's, the sensing radius):
a folder pair whose road settings differ (lanes, vehicle count, duration) is refused, because
its episode k is other traffic.

    python benchmarks/paired_settings.py benchmarks/results/study/rl50k-g95k \
        benchmarks/results/study/rl50k-g95k-s2 --versus benchmarks/results/study/rl50k-kin-y12 \
        --agents dqn-kinematics-50k-g95
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

from scalenet_sim.evaluation.stats import bootstrap_mean_ci
from scalenet_sim.evaluation.store import read_episodes

#: Env settings that change only what the agents observe, not the traffic they meet.
OBSERVATION_KEYS = frozenset({"observation"})


def road(folder: Path) -> dict:
    """The folder's env tables without the observation settings (``config.json``)."""
    envs = json.loads((folder / "config.json").read_text())["config"]["envs"]
    return {
        env: {k: v for k, v in t.items() if k not in OBSERVATION_KEYS} for env, t in envs.items()
    }


def rows_by_episode(folders: Iterable[Path], prefix: str, metric: str) -> dict[tuple, float]:
    """``(agent, env, density, episode, seed) → metric`` of the finished rows of ``prefix*``."""
    out: dict[tuple, float] = {}
    for folder in folders:
        for row in read_episodes(folder / "episodes.csv"):
            if row["status"] != "ok" or not row["agent"].startswith(prefix):
                continue
            key = (row["agent"], row["env"], row["density"], row["episode"], row.get("seed", ""))
            out[key] = float(row[metric])
    return out


def paired(base: dict[tuple, float], other: dict[tuple, float]) -> list[dict]:
    """Per (env, density): the mean ``other − base`` over shared episodes, its CI, n, agents."""
    cells: dict[tuple, list[float]] = defaultdict(list)
    agents: dict[tuple, set] = defaultdict(set)
    for key in sorted(set(base) & set(other)):
        agent, env, density = key[:3]
        cells[(env, density)].append(other[key] - base[key])
        agents[(env, density)].add(agent)
    result = []
    for (env, density), diffs in sorted(cells.items()):
        mean, low, high, n = bootstrap_mean_ci(diffs)
        result.append(
            {
                "env": env,
                "density": density,
                "diff": mean,
                "ci_low": low,
                "ci_high": high,
                "episodes": n,
                "agents": sorted(agents[(env, density)]),
            }
        )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", type=Path, nargs="+", help="sweeps of setting A")
    parser.add_argument("--versus", type=Path, nargs="+", required=True, help="sweeps of B")
    parser.add_argument("--agents", default="", help="only agents whose name starts so")
    parser.add_argument("--metric", default="collided")
    parser.add_argument("--out", type=Path, help="write the result as JSON here")
    args = parser.parse_args()
    folders = [*args.folders, *args.versus]
    for folder in folders:
        for name in ("episodes.csv", "config.json"):
            if not (folder / name).is_file():
                parser.error(
                    f"{folder / name} does not exist: each folder must be a sweep's output"
                )
    roads = {str(folder): road(folder) for folder in folders}
    if len({json.dumps(r, sort_keys=True) for r in roads.values()}) > 1:
        parser.error(
            "the folders ran other roads (their episodes are other traffic and do not pair): "
            + "; ".join(f"{f}: {r}" for f, r in roads.items())
        )
    base = rows_by_episode(args.folders, args.agents, args.metric)
    other = rows_by_episode(args.versus, args.agents, args.metric)
    result = {
        "metric": args.metric,
        "a": [str(f) for f in args.folders],
        "b": [str(f) for f in args.versus],
        "cells": paired(base, other),
    }
    if not result["cells"]:
        parser.error("the two sides share no (agent, env, density, episode): nothing to pair")
    for cell in result["cells"]:
        print(
            f"{cell['env']} density {cell['density']}: B − A {cell['diff']:+.3f} "
            f"[{cell['ci_low']:+.3f}, {cell['ci_high']:+.3f}] over {cell['episodes']} episodes "
            f"({', '.join(cell['agents'])})"
        )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
