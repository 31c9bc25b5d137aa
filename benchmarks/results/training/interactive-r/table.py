"""The README's tables for the relational SCALE-Net trained with the shipped recipe.

Reads evaluate.sh's reports (the same 10 000 seeded windows of each set for every predictor) and
prints RMSE at every horizon, the ≥ 8-vehicle ratio against V-LSTM and the per-manoeuvre RMSE at
4 s. Intervals over rollouts: ../popweights/per_rollout.py.

    python benchmarks/results/training/interactive-r/table.py [DIR]

DIR: where evaluate.sh wrote its reports (its OUT; default this directory).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from scalenet_sim.accuracy import dense_rmse

HERE = Path(__file__).resolve().parent
SETS = ("test", "heterogeneous", "aggressive", "default")
HORIZONS = ("1s", "2s", "3s", "4s")


def label(key: str) -> str:
    named = {"cv": "CV", "vlstm": "V-LSTM", "cslstm": "CS-LSTM", "scalenet": "SCALE-Net (shipped)"}
    if key in named:
        return named[key]
    if "scalenet-r-s" not in key:
        return key  # another checkpoint (evaluate.sh's EXTRA): its path
    run = key.split("scalenet-r-s")[1].split("/")[0]  # "2", or a lever's run: "2-longer"
    return f"SCALE-Net, unit-weight relational, seed {run}"


def main() -> None:
    directory = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    reports = {}
    for s in SETS:
        path = directory / f"accuracy_{s}.json"
        if path.exists():
            reports[s] = json.loads(path.read_text())
    for s, report in reports.items():
        results = report["results"]
        base = results["vlstm"]
        print(f"\n{s}: {report['windows']} windows, {results['cv']['vehicles']} targets at 4 s")
        print(
            "| predictor | 1 s | 2 s | 3 s | 4 s | ≥ 8 vehicles, 4 s (× V-LSTM) | LCL | LCR | LK |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for key, r in results.items():
            cells = [f"{r['rmse'][h]:.3f}" for h in HORIZONS]
            dense = dense_rmse(r)
            ratio = dense / dense_rmse(base)
            man = [f"{r['by_maneuver'][m]['4s']:.3f}" for m in ("LCL", "LCR", "LK")]
            print(
                f"| {label(key)} | "
                + " | ".join(cells)
                + f" | {dense:.3f} ({ratio:.3f}×) | "
                + " | ".join(man)
                + " |"
            )


if __name__ == "__main__":
    main()
