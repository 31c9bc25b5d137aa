"""Per-rollout RMSE at 4 s of several predictors, and their ratios with bootstrap intervals.

Is the default-traffic gap between two predictors a property of default traffic, or of a few
rollouts? Each rollout's RMSE at 4 s for every predictor (the same seeded windows of it), and the
pooled ratio B / A with a 95 % bootstrap interval over rollouts (rollouts resampled with
replacement, 10 000 draws).

    python benchmarks/results/training/popweights/per_rollout.py --out per_rollout.json \
        --set NAME=DIR ... --predictors A,B,...
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from scalenet_sim.data.rollout import load_rollout
from scalenet_sim.predictors import load_predictor
from scalenet_sim.training import WindowDataset, batches, squared_errors

torch.set_num_threads(1)


def per_rollout(directory: Path, predictors: dict, windows: int, seed: int) -> list[dict]:
    rows = []
    for path in sorted(directory.glob("rollouts/*/*.npz")):
        rollout = load_rollout(path)
        data = WindowDataset([rollout])
        rng = np.random.default_rng([seed, rollout.seed])
        chosen = np.sort(rng.choice(len(data), min(windows, len(data)), replace=False))
        row = {
            "seed": rollout.seed,
            "windows": len(chosen),
            "traffic": rollout.source.get("traffic"),
        }
        for name, predictor in predictors.items():
            total = count = 0.0
            with torch.no_grad():
                for batch in batches(data, list(chosen), 128, data.radius):
                    errors = squared_errors(predictor.predict_tensors(batch.scene), batch)
                    total += float(errors[..., 7].sum())
                    count += float(batch.future_valid[..., 7].sum())
            row[name] = {"sq_sum_4s": total, "targets_4s": count}
        rows.append(row)
    return rows


def ratio(rows: list[dict], a: str, b: str, draws: int = 10000) -> dict:
    sa = np.array([r[a]["sq_sum_4s"] for r in rows])
    sb = np.array([r[b]["sq_sum_4s"] for r in rows])
    n = np.array([r[a]["targets_4s"] for r in rows])
    point = float(np.sqrt(sb.sum() / n.sum()) / np.sqrt(sa.sum() / n.sum()))
    rng = np.random.default_rng(0)
    boot = []
    for _ in range(draws):
        k = rng.integers(len(rows), size=len(rows))
        boot.append(np.sqrt(sb[k].sum() / sa[k].sum()))
    per = np.sqrt(sb / np.maximum(sa, 1e-12))
    return {
        "ratio": point,
        "ci95": [float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975))],
        "rollouts_where_b_is_worse": int((per > 1).sum()),
        "rollouts": len(rows),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--set", action="append", default=[], metavar="NAME=DIR")
    parser.add_argument("--predictors", help="comma-separated checkpoints; first is A")
    parser.add_argument("--windows", type=int, default=500, help="seeded windows per rollout")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument(
        "--pool-only",
        action="store_true",
        help="only (re)compute the ratios pooled over every set's rollouts of an existing --out",
    )
    args = parser.parse_args()
    if args.pool_only:
        document = json.loads(args.out.read_text())
        _pool(document)
        args.out.write_text(json.dumps(document, indent=1) + "\n")
        return
    if not args.set or not args.predictors:
        parser.error("--set and --predictors are required (unless --pool-only)")
    names = args.predictors.split(",")
    predictors = {name: load_predictor(name) for name in names}
    document: dict = {"predictors": names, "windows_per_rollout": args.windows, "sets": {}}
    for entry in args.set:
        label, _, directory = entry.partition("=")
        rows = per_rollout(Path(directory), predictors, args.windows, 0)
        document["sets"][label] = {
            "rollouts": rows,
            "against_first": {b: ratio(rows, names[0], b) for b in names[1:]},
        }
        for b, r in document["sets"][label]["against_first"].items():
            print(
                f"{label}: {b} / {names[0]} = {r['ratio']:.3f} {r['ci95']} "
                f"(worse in {r['rollouts_where_b_is_worse']}/{r['rollouts']} rollouts)"
            )
    _pool(document)
    args.out.write_text(json.dumps(document, indent=1) + "\n")


def _pool(document: dict) -> None:
    """The ratios against the first predictor over the rollouts of all sets together."""
    names = document["predictors"]
    rows = [row for entry in document["sets"].values() for row in entry["rollouts"]]
    document["pooled"] = {b: ratio(rows, names[0], b) for b in names[1:]}
    for b, r in document["pooled"].items():
        print(f"all sets: {b} / {names[0]} = {r['ratio']:.3f} {r['ci95']}")


if __name__ == "__main__":
    main()
