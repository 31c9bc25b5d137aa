"""A first closed-loop sanity check of every agent: collision rate and mean speed by density.

Each agent drives the same seeded episodes of ``scalenet_sim/highway-v0`` (its env made with the
predictor it declares, and :data:`agents.AGENT_ENV_CONFIG`) at three traffic densities
(``vehicles_density``; ``vehicles_count`` scaled with it so the road stays filled). Episodes run in
a spawn-safe process pool, one task per (agent, density, episode). Writes
``benchmarks/results/agents_quick.json``; the full study, with confidence intervals, is the
evaluator's job (``scalenet-sim sweep``).

    python benchmarks/agents_quick.py                       # 20 episodes per cell
    python benchmarks/agents_quick.py --episodes 5 --duration 20 --workers 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
DENSITIES = (0.75, 1.5, 2.5)
BASE_COUNT = 20  # vehicles at density 1.0


def episode(agent_name: str, density: float, seed: int, duration: int) -> dict:
    """One seeded episode; returns collided, mean speed [m/s], steps."""
    import gymnasium as gym

    import agents
    import scalenet_sim  # noqa: F401

    agent = agents.load(agent_name)
    config = {
        **agent.env_config,
        "vehicles_density": density,
        "vehicles_count": round(BASE_COUNT * density),
        "duration": duration,
    }
    env = gym.make("scalenet_sim/highway-v0", predictor=agent.predictor or "cv", config=config)
    agent.attach(env)
    obs, info = env.reset(seed=seed)
    agent.reset(seed)
    speeds, done = [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        speeds.append(float(env.unwrapped.vehicle.speed))
        done = terminated or truncated
    collided = bool(env.unwrapped.vehicle.crashed)
    env.close()
    return {"collided": collided, "mean_speed": float(np.mean(speeds)), "steps": len(speeds)}


def main() -> None:
    """Run the grid and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--agents", default="idm,planner-cv,planner-scalenet,planner-oracle,ppo,ppo-pred,dqn-pred"
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--duration", type=int, default=40, help="episode length [s]")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(ROOT / "results" / "agents_quick.json"))
    args = parser.parse_args()
    names = args.agents.split(",")
    tasks = [
        (a, d, 1000 + e, args.duration)
        for a in names
        for d in DENSITIES
        for e in range(args.episodes)
    ]
    started = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(args.workers, mp_context=context) as pool:
        rows = list(pool.map(episode, *zip(*tasks, strict=True)))
    wall = time.perf_counter() - started
    table: dict = {}
    for (agent, density, _, _), row in zip(tasks, rows, strict=True):
        cell = table.setdefault(agent, {}).setdefault(str(density), [])
        cell.append(row)
    summary = {
        agent: {
            density: {
                "episodes": len(cell),
                "collision_rate": float(np.mean([r["collided"] for r in cell])),
                "mean_speed": float(np.mean([r["mean_speed"] for r in cell])),
                "mean_steps": float(np.mean([r["steps"] for r in cell])),
            }
            for density, cell in by_density.items()
        }
        for agent, by_density in table.items()
    }
    result = {
        "command": "python benchmarks/agents_quick.py "
        + " ".join(f"--{k} {v}" for k, v in vars(args).items() if k != "out"),
        "env": "scalenet_sim/highway-v0",
        "densities": list(DENSITIES),
        "vehicles_count": {str(d): round(BASE_COUNT * d) for d in DENSITIES},
        "seeds": [1000, 1000 + args.episodes - 1],
        "wall_s": round(wall, 1),
        "summary": summary,
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'agent':18s}" + "".join(f"  d={d}: coll / speed" for d in DENSITIES))
    for agent, by_density in summary.items():
        cells = "".join(
            f"  {by_density[str(d)]['collision_rate']:5.2f}"
            f" / {by_density[str(d)]['mean_speed']:5.1f}"
            for d in DENSITIES
        )
        print(f"{agent:18s}{cells}")
    print(f"wall {wall:.0f} s -> {args.out}")


if __name__ == "__main__":
    main()
