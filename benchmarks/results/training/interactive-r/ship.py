"""Ship the unit-weight relational SCALE-Net of seed 2 as the named predictor ``scalenet-r``.

Copies ``runs/interactive-r/scalenet-r-s<seed>/best`` to ``scalenet_sim/checkpoints/scalenet-r``
with the provenance the other shipped checkpoints carry: the data recipe and versions of
``data/mixed200``, the training schedule, the training wall time, the warm start, and the
test metrics of evaluate.sh on every set (the same 10 000 seeded windows as the shipped
predictors' rows in accuracy_<set>.json). Refuses to overwrite a shipped ``scalenet-r`` unless
``--overwrite``.

    python benchmarks/results/training/interactive-r/ship.py [--seed 2] [--overwrite]
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from scalenet_sim.checkpoint import load_checkpoint, save_checkpoint
from scalenet_sim.predictors import SHIPPED_CHECKPOINTS

HERE = Path(__file__).resolve().parent
SETS = {
    "test": "data/mixed200 test split",
    "heterogeneous": "data/heldout-heterogeneous",
    "aggressive": "data/heldout-aggressive",
    "default": "data/heldout-default",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--runs", type=Path, default=Path("runs/interactive-r"))
    parser.add_argument("--data", type=Path, default=Path("data/mixed200"))
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()

    run = args.runs / f"scalenet-r-s{args.seed}"
    key = str(run / "best")
    manifest = json.loads((args.data / "manifest.json").read_text())
    with open(run / "log.csv") as f:
        wall = float(list(csv.DictReader(f))[-1]["wall_s"])
    metrics = {}
    for name, description in SETS.items():
        report = json.loads((HERE / f"accuracy_{name}.json").read_text())
        if key not in report["results"]:
            raise SystemExit(f"accuracy_{name}.json has no row for {key}: rerun evaluate.sh")
        metrics[name] = {"set": description, **report["results"][key]}
    network, info = load_checkpoint(run / "best")
    metadata = {
        **info.metadata,
        "variant": "scalenet-r: lane-slot relations, relative messages, unit weights "
        "(no eqs. 6-7); not the paper's EGCN",
        "data_recipe": manifest["config"],
        "data_versions": manifest["versions"],
        "schedule": json.loads((run / "train_config.json").read_text()),
        "training_wall_s": wall,
        "warm_start_from": json.loads((run / "warm_start.json").read_text()),
        "test_metrics": metrics,
    }
    target = SHIPPED_CHECKPOINTS / "scalenet-r"
    save_checkpoint(network, target, metadata=metadata, overwrite=args.overwrite)
    print(f"shipped {run / 'best'} -> {target}")


if __name__ == "__main__":
    main()
