"""Accuracy against the length of the observed history: why the learned predictors need a floor.

At every ``reset`` of a closed-loop episode each vehicle has been seen for one step only, and it
takes 3.5 s before a full 8-step history exists. The datasets' windows almost always give every
target its full history, so the learned models never learned the short-history case. This script
scores each predictor on the test windows of a dataset with every vehicle's history cut to its
last L steps (L = 1 … 8), and writes ``benchmarks/results/short_history.json`` — the numbers
behind :class:`~scalenet_sim.predictors.NeuralPredictor`'s ``min_history`` default.

    python benchmarks/short_history.py --data data/highway-v1 --windows 4000
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from scalenet_sim.predictors import load_predictor
from scalenet_sim.training import WindowDataset, collate, squared_errors

ROOT = Path(__file__).resolve().parent


def main() -> None:
    """Score the predictors at every history length."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="data/highway-v1")
    parser.add_argument("--split", default="test")
    parser.add_argument("--windows", type=int, default=4000)
    parser.add_argument("--predictors", default="cv,vlstm,cslstm,scalenet")
    parser.add_argument("--out", default=str(ROOT / "results" / "short_history.json"))
    args = parser.parse_args()
    dataset = WindowDataset(args.data, args.split)
    rng = np.random.default_rng(0)
    indices = rng.choice(len(dataset), min(args.windows, len(dataset)), replace=False)
    items = [dataset[int(i)] for i in np.sort(indices)]
    predictors = {
        name: load_predictor(name, radius=dataset.radius, min_history=1)
        if name != "cv"
        else load_predictor(name, radius=dataset.radius)
        for name in args.predictors.split(",")
    }
    history = 8
    results: dict[str, dict[str, float]] = {name: {} for name in predictors}
    for length in range(1, history + 1):
        cut = []
        for states, valid, ego, maneuver in items:
            valid = valid.copy()
            valid[: history - length] = False  # seen for the last `length` history steps only
            cut.append((states, valid, ego, maneuver))
        totals = {name: 0.0 for name in predictors}
        count = 0
        for start in range(0, len(cut), 256):
            batch = collate(cut[start : start + 256], radius=dataset.radius, history=history)
            count += int(batch.future_valid[..., -1].sum())
            with torch.inference_mode():
                for name, predictor in predictors.items():
                    errors = squared_errors(predictor.predict_tensors(batch.scene), batch)
                    totals[name] += float(errors[..., -1].sum())
        for name in predictors:
            results[name][str(length)] = float(np.sqrt(totals[name] / max(count, 1)))
        print(f"L={length}: " + "  ".join(f"{n} {results[n][str(length)]:.3f}" for n in results))
    report = {
        "what": "RMSE at 4 s [m] with every vehicle's history cut to its last L steps (0.5 s each)",
        "data": args.data,
        "split": args.split,
        "windows": len(items),
        "rmse_4s_by_history_steps": results,
    }
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
