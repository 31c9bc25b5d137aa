"""Accuracy report (the paper's Table II and Fig. 7 on highway-env) and shipping of checkpoints.

Scores CV, V-LSTM, CS-LSTM and SCALE-Net on the held-out test split of the training dataset and
on a held-out *congested* dataset generated with settings the training data never used, writes
``benchmarks/results/accuracy.json`` and ``accuracy_fig7.png``, and — with ``--ship`` — copies
each run's best checkpoint into ``scalenet_sim/checkpoints/<model>/`` with its provenance (data
recipe, schedule, wall time, validation and test metrics) in ``config.json``.

    python benchmarks/accuracy.py --data data/highway-v1 --congested data/congested-test --runs runs

``--held-out NAME=DIR`` (repeatable) scores every predictor on a further dataset held out as a
whole (e.g. one per driver population of :mod:`envs.traffic`), and ``--previous DIR`` adds the
checkpoints in ``DIR/<model>/`` (e.g. the models shipped before a retraining) as
``<model>-previous``, so that a retrained model is compared with the one it replaces on the same
windows.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import torch

from scalenet_sim.accuracy import accuracy_report, dense_rmse, plot_accuracy
from scalenet_sim.checkpoint import load_checkpoint, save_checkpoint
from scalenet_sim.predictors import SHIPPED_CHECKPOINTS, NeuralPredictor
from scalenet_sim.training import WARM_START_FILE

ROOT = Path(__file__).resolve().parent
MODELS = ("vlstm", "cslstm", "scalenet")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="training dataset directory")
    parser.add_argument("--congested", type=Path, help="held-out congested dataset directory")
    parser.add_argument("--runs", type=Path, required=True, help="directory of runs/<model>/")
    parser.add_argument(
        "--held-out",
        action="append",
        default=[],
        metavar="NAME=DIR",
        help="a further dataset scored as a whole (repeatable)",
    )
    parser.add_argument(
        "--previous", type=Path, help="directory of <model>/ checkpoints to compare with"
    )
    parser.add_argument("--max-windows", type=int, default=20000)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "accuracy.json")
    parser.add_argument(
        "--ship", action="store_true", help="copy best checkpoints into the package"
    )
    args = parser.parse_args()

    predictors = {"cv": "cv"}
    for model in MODELS:
        best = args.runs / model / "best"
        if (best / "config.json").exists():
            network, info = load_checkpoint(best)
            predictors[model] = NeuralPredictor(network, info)
    if "scalenet" in predictors:
        predictors["scalenet-without-interaction"] = _without_interaction(predictors["scalenet"])
    if args.previous:
        for model in MODELS:
            if (args.previous / model / "config.json").exists():
                network, info = load_checkpoint(args.previous / model)
                previous = NeuralPredictor(network, info)
                previous.name = f"{model}-previous"
                predictors[previous.name] = previous
    held_out = {}
    for entry in args.held_out:
        name, sep, directory = entry.partition("=")
        if not sep or not name or not directory:
            raise SystemExit(f"--held-out expects NAME=DIR; got {entry!r}")
        if name in ("test", "congested") or name in held_out:
            raise SystemExit(f"--held-out name {name!r} is taken; pick another")
        if not (Path(directory) / "manifest.json").exists():
            raise SystemExit(f"--held-out {name}: {directory} is not a dataset (no manifest.json)")
        held_out[name] = Path(directory)
    reports = {
        "test": accuracy_report(
            args.data, list(predictors.values()), split="test", max_windows=args.max_windows
        )
    }
    if args.congested:
        reports["congested"] = accuracy_report(
            args.congested, list(predictors.values()), split="all", max_windows=args.max_windows
        )
    for name, directory in held_out.items():
        reports[name] = accuracy_report(
            directory, list(predictors.values()), split="all", max_windows=args.max_windows
        )
    manifest = json.loads((args.data / "manifest.json").read_text())
    document = {
        "reports": reports,
        "data_manifest": manifest,
        "held_out_manifests": {
            name: json.loads((directory / "manifest.json").read_text())["config"]
            for name, directory in held_out.items()
        },
        "runs": {},
    }
    for model in MODELS:
        if model not in predictors:
            continue
        run = args.runs / model
        log = list(csv.DictReader((run / "log.csv").open()))
        document["runs"][model] = {
            "train_config": json.loads((run / "train_config.json").read_text()),
            "epochs_done": len(log),
            "wall_s": float(log[-1]["wall_s"]),
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=1, default=str) + "\n")
    # Figures named after the report: accuracy.json → accuracy_fig7.png, accuracy_congested.png
    plot_accuracy(reports["test"], args.out.with_name(f"{args.out.stem}_fig7.png"))
    for name in reports:
        if name != "test":
            plot_accuracy(reports[name], args.out.with_name(f"{args.out.stem}_{name}.png"))
    for split, report in reports.items():
        print(f"\n{split} ({report['windows']} windows)")
        print("| predictor | 1 s | 2 s | 3 s | 4 s | 4 s vs CV | 4 s, ≥ 8 vehicles |")
        print("|---|---|---|---|---|---|---|")
        cv4 = report["results"]["cv"]["rmse"]["4s"]
        for name, values in report["results"].items():
            r = values["rmse"]
            dense = dense_rmse(values)
            print(
                f"| {name} | {r['1s']:.3f} | {r['2s']:.3f} | {r['3s']:.3f} | {r['4s']:.3f} | "
                f"{r['4s'] / cv4:.2f}× | {dense:.3f} |"
            )
        print("\n| predictor | lane change left | lane change right | lane keeping |")
        print("|---|---|---|---|")
        for name, values in report["results"].items():
            cells = [
                f"{m['4s']:.3f} ({m['vehicles']})" if m.get("vehicles") else "–"
                for m in (values["by_maneuver"].get(k, {}) for k in ("LCL", "LCR", "LK"))
            ]
            print(f"| {name} | " + " | ".join(cells) + " |")
    if args.ship:
        # Warm starts (train --init-from) recorded their sources when the run began.
        warm: dict[str, list] = {}
        for model in MODELS:
            if model not in predictors:
                continue
            record = args.runs / model / WARM_START_FILE
            if record.exists():
                warm[model] = json.loads(record.read_text())
            elif document["runs"][model]["train_config"].get("init_from"):
                raise SystemExit(
                    f"{args.runs / model} was warm-started but has no {WARM_START_FILE} (a run "
                    "from before it was recorded): its provenance is unknown; retrain it"
                )
            else:
                warm[model] = []
        for model in MODELS:
            if model not in predictors:
                continue
            network, info = load_checkpoint(args.runs / model / "best")
            metadata = {
                **info.metadata,
                "data_recipe": manifest["config"],
                "data_versions": manifest["versions"],
                "schedule": document["runs"][model]["train_config"],
                "training_wall_s": document["runs"][model]["wall_s"],
                "warm_start_from": warm[model],
                "test_metrics": {
                    split: report["results"][model] for split, report in reports.items()
                },
            }
            target = SHIPPED_CHECKPOINTS / model
            save_checkpoint(network, target, metadata=metadata, overwrite=True)
            print(f"shipped {model} -> {target}")


class _Ablated(NeuralPredictor):
    """SCALE-Net with its interaction features H^L replaced by zeros: does the LSTM use them?"""

    def predict_tensors(self, scene):  # type: ignore[no-untyped-def]
        model = self.model
        original = model.step_features
        model.step_features = lambda s, h: torch.zeros_like(original(s, h))
        try:
            return model(scene)
        finally:
            del model.step_features


def _without_interaction(predictor: NeuralPredictor) -> NeuralPredictor:
    ablated = _Ablated(predictor.model, predictor.info)
    ablated.name = "scalenet-without-interaction"
    return ablated


if __name__ == "__main__":
    main()
