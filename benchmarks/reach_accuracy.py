r"""SCALE-Net's accuracy when its graph reaches farther than the scenes it was trained on.

The shipped models were trained on scenes of the vehicles within 50 m of a centre vehicle. The
reach recipe (``-50k-g95nk200``) has the wrapper build the graph within 200 m, so SCALE-Net then
predicts vehicles at distances it never saw, and its EGCN mixes far vehicles into the near
ones' features. This script scores, on the test windows of a dataset (every vehicle of a window
present over all 16 frames and not crashed is a centre), per distance band from the centre at
the last observed step:

* ``cv``: constant velocity (its error does not depend on the graph);
* ``<model>@200``: the model over the 200 m scene (what the reach recipe's agents read);
* ``<model>@50``: the model over the 50 m scene (as trained), in the band within 50 m only.

Within 50 m the three are scored on the same vehicles, so ``@200`` against ``@50`` is what the
far vehicles in the graph cost the near ones. Writes JSON (RMSE [m] at 1–4 s per band, with the
vehicle counts).

    scalenet-sim generate-data --out data/reach-heterogeneous --rollouts 16 --seed 1300000 \
        --split 0,0,1 --traffic heterogeneous --lanes-count 4,4 --vehicles-count 20,20 \
        --vehicles-density 2.0,2.5 --congested-fraction 0 --workers 1
    python benchmarks/reach_accuracy.py --data data/reach-heterogeneous
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from rl_speed import cpu_model  # benchmarks/ is on the path of a script run from it

from scalenet_sim.data.windows import extract_scene
from scalenet_sim.predictors import load_predictor
from scalenet_sim.training import WindowDataset, collate, squared_errors

ROOT = Path(__file__).resolve().parent
HORIZONS = {"1s": 1, "2s": 3, "3s": 5, "4s": 7}  # future step index of each horizon (0.5 s)
NEAR, FAR = 50.0, 200.0
BANDS = ((0.0, 50.0), (50.0, 100.0), (100.0, 200.0))


def band_name(low: float, high: float) -> str:
    """``"0-50"`` for the band (0, 50] m."""
    return f"{low:g}-{high:g}"


def slot_distances(items: list[tuple[np.ndarray, np.ndarray, int, int]], width: int) -> np.ndarray:
    """``[B, width]`` each slot's distance [m] from its window's centre at the last history step."""
    out = np.full((len(items), width), np.inf)
    for b, (states, _, ego, _) in enumerate(items):
        last = states[7, :, :2]
        out[b, : last.shape[0]] = np.linalg.norm(last - last[ego], axis=-1)
    return out


def main() -> None:
    """Score the models by distance band (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="dataset directory")
    parser.add_argument("--split", default="test")
    parser.add_argument("--windows", type=int, default=3000, help="windows drawn (seed 0)")
    parser.add_argument("--models", default="scalenet,vlstm", help="comma-separated")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "results" / "reach_accuracy.json", help="JSON report"
    )
    args = parser.parse_args()
    if args.windows < 1:
        parser.error(f"--windows must be at least 1; got {args.windows}")
    if args.out.exists():
        raise SystemExit(f"{args.out} exists; give another --out or move it (nothing overwritten)")
    torch.set_num_threads(1)
    far_set = WindowDataset(args.data, args.split, radius=FAR)
    rng = np.random.default_rng(0)
    picked = np.sort(rng.choice(len(far_set), min(args.windows, len(far_set)), replace=False))
    models = [m for m in args.models.split(",") if m]
    predictors = {"cv": load_predictor("cv", radius=FAR)}
    for m in models:
        predictors[f"{m}@200"] = load_predictor(m, radius=FAR)
        predictors[f"{m}@50"] = load_predictor(m, radius=NEAR)
    sums = {
        name: {band_name(*b): dict.fromkeys(HORIZONS, 0.0) for b in BANDS} for name in predictors
    }
    counts = {band_name(*b): dict.fromkeys(HORIZONS, 0) for b in BANDS}
    graph_sizes = {"50": [], "200": []}
    for start in range(0, len(picked), 128):
        chunk = [int(i) for i in picked[start : start + 128]]
        far_items = [far_set[i] for i in chunk]
        near_items = []
        for i in chunk:
            rollout = far_set.rollouts[int(far_set.rollout_index[i])]
            states, valid, ego = extract_scene(
                rollout, int(far_set.start[i]), int(far_set.centre[i]), radius=NEAR
            )
            near_items.append((states, valid, ego, int(far_set.maneuver[i])))
        graph_sizes["200"] += [s.shape[1] for s, _, _, _ in far_items]
        graph_sizes["50"] += [s.shape[1] for s, _, _, _ in near_items]
        far_batch = collate(far_items, radius=FAR)
        near_batch = collate(near_items, radius=NEAR)
        far_d = slot_distances(far_items, far_batch.future_valid.shape[1])
        with torch.inference_mode():
            errors = {}
            for name, predictor in predictors.items():
                near = name.endswith("@50")
                batch = near_batch if near else far_batch
                e = squared_errors(predictor.predict_tensors(batch.scene), batch).numpy()
                if near:  # map the 50 m slots onto the 200 m slots of the same vehicles
                    e = remap_near(e, near_items, far_items, far_batch.future_valid.shape[1])
                errors[name] = e
        fv = far_batch.future_valid.numpy()
        for low, high in BANDS:
            key = band_name(low, high)
            in_band = (far_d > low) & (far_d <= high) if low > 0 else far_d <= high
            for h, k in HORIZONS.items():
                mask = fv[..., k] & in_band
                counts[key][h] += int(mask.sum())
                for name in predictors:
                    if name.endswith("@50") and low >= NEAR:
                        continue
                    sums[name][key][h] += float(errors[name][..., k][mask].sum())
    rmse: dict[str, dict[str, dict[str, float]]] = {}
    for name in predictors:
        rmse[name] = {}
        for low, high in BANDS:
            key = band_name(low, high)
            if name.endswith("@50") and low >= NEAR:
                continue
            rmse[name][key] = {
                h: float(np.sqrt(sums[name][key][h] / max(counts[key][h], 1))) for h in HORIZONS
            }
    ratios = {
        name: {key: rmse[name][key]["4s"] / rmse["cv"][key]["4s"] for key in rmse[name]}
        for name in rmse
        if name != "cv"
    }
    report = {
        "what": (
            "RMSE [m] at 1-4 s per distance band from the window's centre at the last observed "
            "step; <model>@200 over the 200 m scene, <model>@50 over the 50 m scene (the band "
            "within 50 m only); the same target vehicles in a band for every predictor"
        ),
        "data": str(args.data),
        "split": args.split,
        "windows": len(picked),
        "vehicles_per_scene_mean": {k: float(np.mean(v)) for k, v in graph_sizes.items()},
        "targets_per_band_at_4s": {key: counts[key]["4s"] for key in counts},
        "rmse": rmse,
        "ratio_to_cv_at_4s": ratios,
        "machine": f"{cpu_model()}, 1 torch thread",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    for name in rmse:
        print(name, {k: round(v["4s"], 3) for k, v in rmse[name].items()})
    print("ratio to cv at 4 s:", json.dumps(ratios, indent=1))


def remap_near(
    errors: np.ndarray,
    near_items: list[tuple[np.ndarray, np.ndarray, int, int]],
    far_items: list[tuple[np.ndarray, np.ndarray, int, int]],
    width: int,
) -> np.ndarray:
    """``errors[B, n50, F]`` of the 50 m scenes placed at the 200 m scenes' slots ``[B, width, F]``.

    Both scenes keep the rollout's vehicle order, and the 50 m scene's vehicles are the 200 m
    scene's within 50 m of the centre: slot j of the 50 m scene is the j-th such slot of the 200 m
    one (checked on the vehicles' states).
    """
    out = np.zeros((errors.shape[0], width, errors.shape[2]), errors.dtype)
    for b, ((near_s, _, _, _), (far_s, _, far_ego, _)) in enumerate(
        zip(near_items, far_items, strict=True)
    ):
        last = far_s[7, :, :2]
        slots = np.flatnonzero(np.linalg.norm(last - last[far_ego], axis=-1) <= NEAR)
        if len(slots) != near_s.shape[1] or not np.array_equal(
            far_s[:, slots], near_s, equal_nan=True
        ):
            raise RuntimeError(f"window {b}: the 50 m scene is not the 200 m scene's near part")
        out[b, slots] = errors[b, : len(slots)]
    return out


if __name__ == "__main__":
    main()
