"""Paired differences pooled over several densities of a sweep: more seeds for one comparison.

The report gives every paired comparison per (env, density) cell. With 30 seeds a cell, a
collision-rate difference has a CI of about ±0.1; pooling the per-seed differences of the
densest cells (each seed is still one paired comparison: both agents met the same traffic)
doubles the seeds. Bootstrap 95 % CI of the mean of the pooled per-seed differences
(``scalenet_sim.evaluation.stats.bootstrap_mean_ci``, 9 999 resamples, seed 0).

    python benchmarks/study_pooled.py benchmarks/results/study/interactive --densities 2.0,2.5
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from scalenet_sim.evaluation.stats import bootstrap_mean_ci
from scalenet_sim.evaluation.store import read_episodes

METRICS = (
    "collided",
    "near_misses_per_km",
    "false_safe_rate",
    "unsafe_decision_rate",
    "mean_speed",
)


def pooled(rows: list[dict], baseline: str, other: str, densities: set[str], metric: str) -> dict:
    """Mean per-seed difference ``other − baseline`` over the given densities, with its CI."""
    ok = [r for r in rows if r["status"] == "ok"]
    by = {(r["agent"], r["env"], r["density"], r["episode"]): r for r in ok}
    differences = []
    for (agent, env, density, episode), row in by.items():
        if agent != baseline or density not in densities:
            continue
        partner = by.get((other, env, density, episode))
        if partner is None:
            continue
        a, b = float(row[metric]), float(partner[metric])
        if math.isfinite(a) and math.isfinite(b):
            differences.append(b - a)
    mean, low, high, n = bootstrap_mean_ci(differences, rng=0)
    return {"n": n, "mean_diff": mean, "ci_low": low, "ci_high": high}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a sweep folder (episodes.csv)")
    parser.add_argument("--baseline", default="lattice-cv")
    parser.add_argument("--densities", default="2.0,2.5", help="comma-separated density keys")
    parser.add_argument("--out", type=Path, help="JSON (default: FOLDER/pooled.json)")
    args = parser.parse_args()
    rows = read_episodes(args.folder / "episodes.csv")
    densities = set(args.densities.split(","))
    agents = sorted({r["agent"] for r in rows} - {args.baseline})
    result = {
        "baseline": args.baseline,
        "densities": sorted(densities, key=float),
        "comparisons": {
            other: {m: pooled(rows, args.baseline, other, densities, m) for m in METRICS}
            for other in agents
        },
    }
    out = args.out or args.folder / "pooled.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"pooled over densities {', '.join(result['densities'])}; B − {args.baseline}")
    for other, metrics in result["comparisons"].items():
        for metric, v in metrics.items():
            print(
                f"{other:>28} {metric:>22}: n {v['n']:3d}  {v['mean_diff']:+.3f} "
                f"[{v['ci_low']:+.3f}, {v['ci_high']:+.3f}]"
            )


if __name__ == "__main__":
    main()
