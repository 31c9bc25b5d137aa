"""Reduced-precision inference: speed against fp32 and the RMSE change it costs.

For each learned model, on one thread, alternates fp32 and int8 (dynamically quantised LSTMs and
linear layers) forward passes on scenes of N vehicles, and scores both on the same test windows.
bf16 autocast is tried too: on CPUs without native bf16 support oneDNN has no bf16 LSTM, which the
run records instead of a number.

    python benchmarks/precision.py --data data/highway-v1 --runs runs
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from latency import make_scene, to_tensors

from scalenet_sim.checkpoint import load_checkpoint
from scalenet_sim.models import build_model
from scalenet_sim.predictors import quantize_int8
from scalenet_sim.training import WindowDataset, evaluate

ROOT = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, help="dataset whose test split is scored")
    parser.add_argument("--runs", type=Path, help="runs/<model>/best checkpoints (else untrained)")
    parser.add_argument("--ns", default="5,10,20,50")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--max-windows", type=int, default=5000)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "precision.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    result: dict = {"latency": [], "accuracy": {}, "bf16": None}
    dataset = WindowDataset(args.data, "test") if args.data else None
    indices = None
    if dataset is not None:
        rng = np.random.default_rng(0)
        indices = np.sort(
            rng.choice(len(dataset), min(args.max_windows, len(dataset)), replace=False)
        )
    for name in ("scalenet", "vlstm", "cslstm"):
        best = args.runs / name / "best" if args.runs else None
        if best is not None and (best / "config.json").exists():
            model = load_checkpoint(best)[0]
        else:
            model = build_model(name).eval()
        variants = {"fp32": model, "int8": quantize_int8(model)}
        for n in [int(v) for v in args.ns.split(",")]:
            scene = to_tensors(*make_scene(n))
            times: dict[str, list[float]] = {k: [] for k in variants}
            with torch.inference_mode():
                for variant in variants.values():
                    for _ in range(3):
                        variant(scene)
                for _ in range(args.repeats):  # alternate, so drifts hit both alike
                    for key, variant in variants.items():
                        start = time.perf_counter()
                        variant(scene)
                        times[key].append((time.perf_counter() - start) * 1e3)
            row = {
                "model": name,
                "n_vehicles": n,
                **{f"{k}_ms": statistics.median(v) for k, v in times.items()},
            }
            row["speedup"] = row["fp32_ms"] / row["int8_ms"]
            result["latency"].append(row)
            print(row, flush=True)
        if dataset is not None:
            scores = {k: evaluate(v, dataset, indices) for k, v in variants.items()}
            change = {
                h: scores["int8"]["rmse"][h] / scores["fp32"]["rmse"][h] - 1.0
                for h in scores["fp32"]["rmse"]
            }
            result["accuracy"][name] = {
                "fp32": scores["fp32"]["rmse"],
                "int8": scores["int8"]["rmse"],
                "relative_change": change,
            }
            print(name, result["accuracy"][name], flush=True)
    try:
        model = build_model("scalenet").eval()
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            model(to_tensors(*make_scene(10)))
        result["bf16"] = "ran (not timed here)"
    except RuntimeError as error:
        result["bf16"] = f"unavailable on this CPU: {str(error).splitlines()[0]}"
    print("bf16:", result["bf16"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
