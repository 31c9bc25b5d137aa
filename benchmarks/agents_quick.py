"""A first closed-loop sanity check of every agent: collision rate and mean speed by density.

Every agent drives the same seeded episodes of ``scalenet_sim/highway-v0`` (its env made with
the predictor it declares) at three traffic densities (``vehicles_density``, with
``vehicles_count`` scaled so the road stays filled): a small sweep through the evaluator
(:func:`scalenet_sim.evaluation.run_sweep`, resumable in ``--out``), summarised into
``benchmarks/results/agents_quick.json``. The full study, with paired comparisons, is
``scalenet_sim/sweeps/study.toml``.

    python benchmarks/agents_quick.py --workers 2             # 20 episodes per cell, ≈ 1 h here
    python benchmarks/agents_quick.py --episodes 5 --duration 20
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from scalenet_sim.evaluation import SweepConfig, run_sweep

ROOT = Path(__file__).resolve().parent
DENSITIES = (0.75, 1.5, 2.5)
#: dqn-pred-highway is the DQN of the committed results (named dqn-pred when they were written)
AGENTS = "idm,planner-cv,planner-scalenet,planner-oracle,ppo,ppo-pred,dqn-pred-highway"


def main() -> None:
    """Run the sweep and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", default=AGENTS)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--duration", type=int, default=40, help="episode length [s]")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="runs/agents_quick", help="the sweep's folder")
    parser.add_argument("--json", default=str(ROOT / "results" / "agents_quick.json"))
    args = parser.parse_args()
    config = SweepConfig(
        name="agents-quick",
        envs={"highway-v0": {"vehicles_count": 20, "duration": args.duration}},
        agents=tuple(args.agents.split(",")),
        densities=DENSITIES,
        episodes=args.episodes,
    )
    results = run_sweep(config, out=args.out, workers=args.workers, progress=True)
    summary: dict = {}
    for row in results.summary:
        if row["metric"] in ("collided", "mean_speed"):
            cell = summary.setdefault(row["agent"], {}).setdefault(str(row["density"]), {})
            cell[row["metric"]] = {k: row[k] for k in ("n", "mean", "ci_low", "ci_high")}
    report = {
        "command": "python benchmarks/agents_quick.py "
        + " ".join(f"--{k} {v}" for k, v in vars(args).items() if k != "json"),
        "sweep": config.to_dict(),
        "failed": results.failed,
        "wall_s": round(results.wall_s, 1),
        "summary": summary,
    }
    Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    print(f"{'agent':18s}" + "".join(f"  d={d}: coll / speed" for d in DENSITIES))
    for agent, cells in summary.items():
        parts = []
        for density in map(str, DENSITIES):
            if density in cells:
                collided, speed = cells[density]["collided"], cells[density]["mean_speed"]
                parts.append(f"  {collided['mean']:5.2f} / {speed['mean']:5.1f}")
        print(f"{agent:18s}" + "".join(parts))
    print(f"{results.failed} failed; wall {results.wall_s:.0f} s -> {args.json}")


if __name__ == "__main__":
    main()
