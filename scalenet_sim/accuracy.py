"""Prediction accuracy on a dataset split: the paper's Table II and Fig. 7 layouts.

``accuracy_report`` scores predictors on the scene windows of one split: RMSE at 1–4 s, the
improvement ratio over V-LSTM (Table II), RMSE at 4 s against the number of vehicles in the scene
(Fig. 7), and RMSE at 4 s per manoeuvre of the centre vehicle.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from scalenet_sim.predictors import Predictor, load_predictor
from scalenet_sim.training import WindowDataset, evaluate

__all__ = ["DENSE", "accuracy_report", "dense_rmse", "plot_accuracy"]


def accuracy_report(
    data: str | os.PathLike[str],
    predictors: Sequence[str | Predictor],
    split: str = "test",
    max_windows: int | None = None,
    seed: int = 0,
    baseline: str | None = "vlstm",
) -> dict[str, Any]:
    """Score each predictor on the same windows of ``split``.

    Args:
        data: dataset directory.
        predictors: names or checkpoint paths (``load_predictor``) or Predictor objects.
        split: ``train``, ``val`` or ``test``.
        max_windows: a seeded random subset of this many windows (None: all).
        seed: seed of that subset.
        baseline: the entry of ``predictors`` the improvement ratios are taken against (Table
            II compares with V-LSTM); skipped when it is not among them.
    """
    dataset = WindowDataset(data, split)
    indices = np.arange(len(dataset))
    if max_windows and len(indices) > max_windows:
        indices = np.sort(np.random.default_rng(seed).choice(indices, max_windows, replace=False))
    results: dict[str, Any] = {}
    for entry in predictors:
        predictor = load_predictor(entry, radius=dataset.radius)
        name = entry if isinstance(entry, str) else predictor.name
        with torch.inference_mode():
            results[str(name)] = evaluate(predictor.predict_tensors, dataset, indices)
    report: dict[str, Any] = {"split": split, "windows": len(indices), "results": results}
    if baseline in results:
        report["improvement_over"] = baseline
        for values in results.values():
            values["improvement"] = {
                h: 1.0 - values["rmse"][h] / results[baseline]["rmse"][h] for h in values["rmse"]
            }
    return report


#: Vehicles in a scene from which it counts as dense (the accuracy targets' "≥ 8 vehicles").
DENSE = 8


def dense_rmse(values: dict[str, Any], min_vehicles: int = DENSE, horizon: str = "4s") -> float:
    """RMSE at ``horizon`` over the scenes with ``min_vehicles`` or more, from a report entry.

    ``values`` is one predictor's entry of :func:`accuracy_report` (or its JSON): the squared
    RMSE of every scene size, weighted by its vehicles. NaN where no such scene was scored.
    """
    total = count = 0.0
    for n, entry in values["by_n_vehicles"].items():
        if int(n) >= min_vehicles and entry["vehicles"]:
            total += entry[horizon] ** 2 * entry["vehicles"]
            count += entry["vehicles"]
    return (total / count) ** 0.5 if count else float("nan")


def plot_accuracy(report: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """RMSE at 4 s against vehicles in the scene (Fig. 7 layout), one line per predictor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, values in report["results"].items():
        sizes = sorted(int(n) for n in values["by_n_vehicles"])
        points = [
            (n, values["by_n_vehicles"][n]["4s"])
            for n in sizes
            if values["by_n_vehicles"][n]["vehicles"] >= 20
        ]
        ax.plot([p[0] for p in points], [p[1] for p in points], marker="o", label=name)
    ax.set(
        xlabel="vehicles in the scene",
        ylabel="RMSE at 4 s [m]",
        title=f"{report['split']} split, {report['windows']} windows",
    )
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def write_report(report: dict[str, Any], out: str | os.PathLike[str]) -> None:
    """Write the JSON report (``by_n_vehicles`` keys as strings)."""
    Path(out).write_text(json.dumps(report, indent=1, default=str) + "\n")
