"""Accuracy against the length of the observed history: why the learned predictors need a floor.

At every ``reset`` of a closed-loop episode each vehicle has been seen for one step only, and it
takes 3.5 s before a full 8-step history exists. The datasets' windows almost always give every
target its full history, so the learned models never learned the short-history case. This script
scores each predictor on the test windows of a dataset with every vehicle's history cut to its
last L steps (L = 1 … 8), and writes ``benchmarks/results/short_history.json`` — the numbers
behind :class:`~scalenet_sim.predictors.NeuralPredictor`'s ``min_history`` default.

    python benchmarks/short_history.py --data data/highway-v1 --windows 4000
    python benchmarks/short_history.py --data data/mixed200 \
        --out benchmarks/results/short_history_interactive.json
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
    horizons = {"1s": 1, "2s": 3, "3s": 5, "4s": 7}  # future step index of each horizon (0.5 s)
    results: dict[str, dict[str, dict[str, float]]] = {name: {} for name in predictors}
    for length in range(1, history + 1):
        cut = []
        for states, valid, ego, maneuver in items:
            valid = valid.copy()
            valid[: history - length] = False  # seen for the last `length` history steps only
            cut.append((states, valid, ego, maneuver))
        totals = {name: dict.fromkeys(horizons, 0.0) for name in predictors}
        counts = dict.fromkeys(horizons, 0)
        for start in range(0, len(cut), 256):
            batch = collate(cut[start : start + 256], radius=dataset.radius, history=history)
            for h, k in horizons.items():
                counts[h] += int(batch.future_valid[..., k].sum())
            with torch.inference_mode():
                for name, predictor in predictors.items():
                    errors = squared_errors(predictor.predict_tensors(batch.scene), batch)
                    for h, k in horizons.items():
                        totals[name][h] += float(errors[..., k].sum())
        for name in predictors:
            results[name][str(length)] = {
                h: float(np.sqrt(totals[name][h] / max(counts[h], 1))) for h in horizons
            }
        print(
            f"L={length}: "
            + "  ".join(
                f"{n} " + "/".join(f"{v:.3f}" for v in results[n][str(length)].values())
                for n in results
            )
        )
    worse = (
        [
            f"{name} at L={length}, {h}"
            for name in predictors
            if name != "cv"
            for length in map(str, range(1, 6))
            for h in horizons
            if results[name][length][h] > results["cv"][length][h]
        ]
        if "cv" in predictors
        else []
    )
    report = {
        "what": "RMSE [m] at 1-4 s, every vehicle's history cut to its last L steps (0.5 s each)",
        "data": args.data,
        "split": args.split,
        "windows": len(items),
        "min_history": 1,
        "rmse_by_history_steps": results,
        "learned_worse_than_cv_with_1_to_5_steps": worse,
    }
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    print("learned predictors worse than CV with 1-5 steps:", worse or "none")


if __name__ == "__main__":
    main()
