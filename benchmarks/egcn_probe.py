r"""What does SCALE-Net's EGCN embedding know about a target's leader and follower? A probe.

IDM, the driver model of every highway-env NPC, accelerates on the gap to the leader and the
closing speed to it; MOBIL weighs the leader and follower too. A predictor's interaction features
help only as far as they carry such quantities. This benchmark asks, layer by layer, how much of
them a trained SCALE-Net's EGCN embedding H^l of a target holds:

1. Targets: every target with the full history and future in a sample of the dataset's windows
   (as ``interaction_headroom.py``) that has a leader (resp. a follower) in its own lane — the
   nearest vehicle ahead (behind) whose lateral offset is under half a lane at the last history
   step (``interaction_headroom.neighbour_features``).
2. Quantities, at the last history step, in the scene's ego frame: the leader's gap Δx and
   closing speed Δvx (leader − target), the follower's the same.
3. Inputs: ``own`` — the target's node features X_i (eq. 1, scaled as the first layer reads them);
   ``own+H^l`` — plus its row of layer l's output (before the batch norm), l = 1…L.
4. A small MLP (2 × 128 ReLU, Adam 1e-3, early stopping) per (input, quantity), fitted on 60 % of
   the windows, stopped on 20 %, scored on the other 20 % (split by window, so targets of one
   scene stay on one side): R² = 1 − MSE / Var on the scored part.

R² of ``own+H^l`` above ``own`` is what layer l adds about that neighbour. The report also gives
each layer's *within-scene variance share* (per channel, the variance across a scene's vehicles
over the total, median over channels), which is near 0 where a graph convolution has smoothed
every vehicle to the same embedding.

    python benchmarks/egcn_probe.py --data data/reactive --out OUT.json \
        --checkpoint paper=runs/reactive-long/scalenet/best \
        --checkpoint signed=runs/reactive/scalenet-fresh-signed/best

Writes JSON (``--out``) with the machine, the arguments, counts and every R².
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from interaction_headroom import neighbour_features  # benchmarks/ is on a script's path
from rl_speed import cpu_model
from torch import nn

from scalenet_sim.checkpoint import load_checkpoint
from scalenet_sim.models.scalenet import ScaleNet
from scalenet_sim.training import WindowDataset, collate

QUANTITIES = ("leader_dx", "leader_dvx", "follower_dx", "follower_dvx")


def neighbour_targets(features: torch.Tensor) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """``QUANTITIES`` from ``neighbour_features`` rows: name → (present ``[M]``, value ``[M]``).

    Slot 0 is the own lane ahead, slot 1 behind; each slot is a presence flag, then Δ(x, y, vx,
    vy) at the last history step first.
    """
    per_slot = features.shape[1] // 6
    out = {}
    for slot, who in ((0, "leader"), (1, "follower")):
        base = slot * per_slot
        present = features[:, base] > 0
        out[f"{who}_dx"] = (present, features[:, base + 1])
        out[f"{who}_dvx"] = (present, features[:, base + 3])
    return out


@torch.no_grad()
def collect(
    dataset: WindowDataset, indices: np.ndarray, model: ScaleNet, batch_size: int = 100
) -> dict[str, np.ndarray]:
    """Per target: its window, each layer's row at the last step and the neighbour quantities.

    Per (scene, layer): the within-scene variance and mean of every channel (``spread<k>``).
    """
    layers = len(model.egcn) + 1
    rows: dict[str, list] = {"window": [], **{f"h{k}": [] for k in range(layers)}}
    rows.update({f"{q}_{part}": [] for q in QUANTITIES for part in ("present", "value")})
    spread: dict[int, list] = {k: [] for k in range(layers)}
    for start in range(0, len(indices), batch_size):
        chosen = indices[start : start + batch_size]
        batch = collate([dataset[int(i)] for i in chosen], dataset.radius)
        scene = batch.scene
        b, t, n, _ = scene.nodes.shape
        full = scene.target & scene.valid.all(1) & batch.future_valid.all(-1)
        scene_b, vehicle = torch.nonzero(full, as_tuple=True)
        hidden = model.egcn_layers(scene)
        valid_last = scene.valid[:, -1]
        for k, h in enumerate(hidden):
            last = h.reshape(b, t, n, -1)[:, -1]
            rows[f"h{k}"].append(last[scene_b, vehicle])
            for g in range(b):
                members = last[g][valid_last[g]]
                if len(members) >= 2:
                    spread[k].append(torch.stack((members.var(0, unbiased=False), members.mean(0))))
        near = neighbour_targets(
            neighbour_features(scene.states_last, scene.valid, scene_b, vehicle)
        )
        for name, (present, value) in near.items():
            rows[f"{name}_present"].append(present)
            rows[f"{name}_value"].append(value)
        rows["window"].append(torch.as_tensor(chosen)[scene_b])
    out = {k: torch.cat(v).numpy() for k, v in rows.items()}
    for k, stats in spread.items():
        out[f"spread{k}"] = torch.stack(stats).double().numpy()  # [scenes, 2, f]
    return out


def within_scene_share(stats: np.ndarray) -> float:
    """Median over channels of within-scene variance / (within + between-scene variance)."""
    within = stats[:, 0].mean(0)
    between = stats[:, 1].var(0)
    total = within + between
    return float(np.median(np.where(total > 0, within / np.maximum(total, 1e-300), 0.0)))


def fit_r2(x: np.ndarray, y: np.ndarray, part: np.ndarray, seed: int, epochs: int) -> float:
    """R² on ``part == 2`` of an MLP fitted on ``part == 0``, early-stopped on ``part == 1``."""
    torch.manual_seed(seed)
    xt = torch.tensor(x, dtype=torch.float32)
    yt = torch.tensor(y, dtype=torch.float32)
    fit, stop, score = (torch.as_tensor(part == p) for p in range(3))
    mean, std = xt[fit].mean(0), xt[fit].std(0) + 1e-6
    xt = (xt - mean) / std
    y_mean, y_std = yt[fit].mean(), yt[fit].std() + 1e-6
    yt = (yt - y_mean) / y_std
    net = nn.Sequential(
        nn.Linear(x.shape[1], 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, 1)
    )
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-5)
    generator = torch.Generator().manual_seed(seed)
    x_fit, y_fit = xt[fit], yt[fit]
    best, best_state = float("inf"), None
    for _ in range(epochs):
        net.train()
        for chunk in torch.randperm(len(x_fit), generator=generator).split(256):
            optimizer.zero_grad()
            loss = (net(x_fit[chunk]).squeeze(1) - y_fit[chunk]).square().mean()
            loss.backward()
            optimizer.step()
        net.eval()
        with torch.no_grad():
            val = float((net(xt[stop]).squeeze(1) - yt[stop]).square().mean())
        if val < best:
            best, best_state = val, {k: v.clone() for k, v in net.state_dict().items()}
    net.load_state_dict(best_state)
    with torch.no_grad():
        residual = net(xt[score]).squeeze(1) - yt[score]
    return float(1.0 - residual.square().mean() / yt[score].var(unbiased=False))


def probe(data: dict[str, np.ndarray], layers: int, seed: int, epochs: int) -> dict:
    """R² of every (input, quantity) and each layer's within-scene variance share."""
    windows = np.unique(data["window"])
    order = np.random.default_rng(seed).permutation(len(windows))
    window_part = np.empty(len(windows), dtype=np.int64)
    window_part[order] = np.minimum((np.arange(len(windows)) * 5) // len(windows), 4)
    part_of_window = dict(zip(windows.tolist(), window_part.tolist(), strict=True))
    # fifths 0-2 fit, 3 stops, 4 scores
    part = np.array([min(max(part_of_window[w] - 2, 0), 2) for w in data["window"].tolist()])
    result: dict = {"within_scene_variance_share": {}, "r2": {}, "targets": {}}
    for k in range(layers):
        result["within_scene_variance_share"][f"H{k}"] = within_scene_share(data[f"spread{k}"])
    for quantity in QUANTITIES:
        present = data[f"{quantity}_present"]
        y = data[f"{quantity}_value"][present]
        parts = part[present]
        result["targets"][quantity] = {
            "fit": int((parts == 0).sum()),
            "stop": int((parts == 1).sum()),
            "score": int((parts == 2).sum()),
        }
        scores = {"own": fit_r2(data["h0"][present], y, parts, seed, epochs)}
        for k in range(1, layers):
            x = np.concatenate((data["h0"][present], data[f"h{k}"][present]), 1)
            scores[f"own+H{k}"] = fit_r2(x, y, parts, seed, epochs)
        result["r2"][quantity] = scores
    return result


def named_checkpoint(text: str) -> tuple[str, Path]:
    """``NAME=DIR`` of ``--checkpoint``."""
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=DIR (paper=runs/x/best), got {text!r}")
    return name, Path(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="dataset directory")
    parser.add_argument("--split", default="test")
    parser.add_argument(
        "--checkpoint",
        action="append",
        required=True,
        type=named_checkpoint,
        metavar="NAME=DIR",
        help="a SCALE-Net checkpoint to probe (repeatable)",
    )
    parser.add_argument("--windows", type=int, default=3000, help="windows sampled")
    parser.add_argument("--epochs", type=int, default=150, help="MLP epochs at most")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    names = [name for name, _ in args.checkpoint]
    if len(set(names)) != len(names):
        parser.error(f"--checkpoint names must be distinct; got {names}")
    models = {}
    for name, path in args.checkpoint:
        model, _ = load_checkpoint(path)
        if not isinstance(model, ScaleNet):
            parser.error(f"--checkpoint {name}={path} is a {type(model).__name__}, not SCALE-Net")
        models[name] = model.eval()
    torch.set_num_threads(1)
    started = time.time()
    dataset = WindowDataset(args.data, args.split)
    indices = np.arange(len(dataset))
    if len(indices) > args.windows:
        rng = np.random.default_rng(args.seed)
        indices = np.sort(rng.choice(indices, args.windows, replace=False))
    report = {
        "machine": f"{cpu_model()}, {os.cpu_count()} cpus, 1 torch thread",
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "windows": len(indices),
        "checkpoints": {},
    }
    report["args"]["checkpoint"] = {name: str(path) for name, path in args.checkpoint}
    for name, model in models.items():
        data = collect(dataset, indices, model)
        result = probe(data, len(model.egcn) + 1, args.seed, args.epochs)
        result["edge_features"] = model.config.edge_features
        report["checkpoints"][name] = result
        print(name, json.dumps(result["r2"]), flush=True)
    report["wall_s"] = time.time() - started
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
