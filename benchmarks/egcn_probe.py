r"""What do SCALE-Net's EGCN layers (and CS-LSTM's social context) know about a target's leader?

IDM, the driver model of every highway-env NPC, accelerates on the gap to the leader and the
closing speed to it; MOBIL weighs the leader and follower too. A predictor's interaction features
help only as far as they carry such quantities. This benchmark asks how much of them what a
trained model passes on about a target holds:

1. Targets: every target with the full history and future in a sample of the dataset's windows
   (as ``interaction_headroom.py``) that has a leader (resp. a follower) in its own lane — the
   nearest vehicle ahead (behind) whose lateral offset is under half a lane at the last history
   step (``interaction_headroom.neighbour_features``).
2. Quantities, at the last history step, in the scene's ego frame: the leader's gap Δx, its
   closing speed Δvx (leader − target) and that closing speed's change over the last second
   (a leader's braking, which a driver with a reaction time answers late); the follower's the
   same.
3. Inputs, at the history steps ``--steps`` (default the last): ``own`` — the target's node
   features X_i (eq. 1, scaled as SCALE-Net's first layer reads them), the same for every
   model; ``own+H<l>`` — plus its row of SCALE-Net's EGCN layer l (before the batch norm),
   l = 1…L; ``own+social`` — plus CS-LSTM's pooled social context (its neighbours' encodings,
   built from their whole histories, placed on the grid, convolved, pooled).
4. A small MLP (2 × 128 ReLU, Adam 1e-3, early stopping) per (input, quantity), fitted on 60 % of
   the windows, stopped on 20 %, scored on the other 20 % (split by window, so targets of one
   scene stay on one side): R² = 1 − MSE / Var on the scored part.

R² of ``own+<embedding>`` above ``own`` is what the embedding adds about that neighbour. The
report also gives each input's *within-scene variance share* over the targets (per channel, the
variance across the targets of one window over the total, median over channels), near 0 where
a layer gives every vehicle of a scene the same embedding (over-smoothing).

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
from scalenet_sim.graph import SceneTensors
from scalenet_sim.models.common import gather_histories, scale_states
from scalenet_sim.models.cslstm import CSLSTM
from scalenet_sim.models.scalenet import ScaleNet
from scalenet_sim.training import WindowDataset, collate

QUANTITIES = (
    "leader_dx",
    "leader_dvx",
    "leader_dvx_change",
    "follower_dx",
    "follower_dvx",
    "follower_dvx_change",
)


def neighbour_targets(features: torch.Tensor) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """``QUANTITIES`` from ``neighbour_features`` rows: name → (present ``[M]``, value ``[M]``).

    Slot 0 is the own lane ahead, slot 1 behind; each slot is a presence flag, then Δ(x, y, vx,
    vy) at each of ``PROBE_STEPS`` (7, 5, 3: the last history step first, then 1 s and 2 s
    before), zero where the neighbour was not seen. ``*_dvx_change`` is the closing speed's
    change over the last second (a leader braking shows there first), for neighbours seen 1 s
    before.
    """
    per_slot = features.shape[1] // 6
    out = {}
    for slot, who in ((0, "leader"), (1, "follower")):
        base = slot * per_slot
        present = features[:, base] > 0
        out[f"{who}_dx"] = (present, features[:, base + 1])
        out[f"{who}_dvx"] = (present, features[:, base + 3])
        earlier = features[:, base + 5 : base + 9]  # Δ(x, y, vx, vy) 1 s before
        seen = present & (earlier != 0).any(1)
        out[f"{who}_dvx_change"] = (seen, features[:, base + 3] - earlier[:, 2])
    return out


def embeddings(
    model: ScaleNet | CSLSTM,
    scene: SceneTensors,
    full: torch.Tensor,
    steps: tuple[int, ...] = (-1,),
) -> dict[str, torch.Tensor]:
    """What a model passes on about each target of ``full`` (``[B, N]``), at history ``steps``.

    ``own``: its node features X_i (eq. 1, scaled as SCALE-Net's first layer reads them), the
    same for every model; SCALE-Net: ``H1`` … ``HL``, its row of each EGCN layer's output
    (before the batch norm); both side by side for each of ``steps`` (history step indices,
    -1 the last). CS-LSTM: ``social``, its pooled social context (the decoder's input besides
    the target's own dynamics), which its neighbour encodings already built from their whole
    histories.
    """
    scene_b, vehicle = torch.nonzero(full, as_tuple=True)
    b, t, n, _ = scene.nodes.shape
    nodes = scale_states(scene.nodes, model.config)
    own = torch.cat([nodes[:, s][scene_b, vehicle] for s in steps], 1)
    if isinstance(model, CSLSTM):
        return {"own": own, "social": model.social_context(scene, gather_histories(scene, full))[1]}
    layers = model.egcn_layers(scene)[1:]
    out = {"own": own}
    for k, h in enumerate(layers, 1):
        h = h.reshape(b, t, n, -1)
        out[f"H{k}"] = torch.cat([h[:, s][scene_b, vehicle] for s in steps], 1)
    return out


@torch.no_grad()
def collect(
    dataset: WindowDataset,
    indices: np.ndarray,
    model: ScaleNet | CSLSTM,
    steps: tuple[int, ...] = (-1,),
    batch_size: int = 100,
) -> dict[str, np.ndarray]:
    """Per target: its window, scene, :func:`embeddings` and the neighbour quantities."""
    rows: dict[str, list] = {"window": [], "scene": []}
    for start in range(0, len(indices), batch_size):
        chosen = indices[start : start + batch_size]
        batch = collate([dataset[int(i)] for i in chosen], dataset.radius)
        scene = batch.scene
        full = scene.target & scene.valid.all(1) & batch.future_valid.all(-1)
        scene_b, vehicle = torch.nonzero(full, as_tuple=True)
        for name, value in embeddings(model, scene, full, steps).items():
            rows.setdefault(f"x_{name}", []).append(value)
        near = neighbour_targets(
            neighbour_features(scene.states_last, scene.valid, scene_b, vehicle)
        )
        for name, (present, value) in near.items():
            rows.setdefault(f"{name}_present", []).append(present)
            rows.setdefault(f"{name}_value", []).append(value)
        rows["window"].append(torch.as_tensor(chosen)[scene_b])
        rows["scene"].append(start + scene_b)
    return {k: torch.cat(v).numpy() for k, v in rows.items()}


def within_scene_share(x: np.ndarray, scene: np.ndarray) -> float:
    """Median over channels of within-scene variance / total variance of the rows ``x``.

    ``scene`` labels each row (a target); scenes with a single target add no within-scene
    variance but count in the total.
    """
    total = x.var(0)
    means = np.zeros_like(x)
    for label in np.unique(scene):
        rows = scene == label
        means[rows] = x[rows].mean(0)
    within = ((x - means) ** 2).mean(0)
    share = np.where(total > 0, within / np.maximum(total, 1e-300), 0.0)
    return float(np.median(share))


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


def probe(data: dict[str, np.ndarray], seed: int, epochs: int) -> dict:
    """R² of ``own`` and of ``own`` + each embedding per quantity; within-scene shares."""
    windows = np.unique(data["window"])
    order = np.random.default_rng(seed).permutation(len(windows))
    window_part = np.empty(len(windows), dtype=np.int64)
    window_part[order] = np.minimum((np.arange(len(windows)) * 5) // len(windows), 4)
    part_of_window = dict(zip(windows.tolist(), window_part.tolist(), strict=True))
    # fifths 0-2 fit, 3 stops, 4 scores
    part = np.array([min(max(part_of_window[w] - 2, 0), 2) for w in data["window"].tolist()])
    names = [k[2:] for k in data if k.startswith("x_")]
    result: dict = {"within_scene_variance_share": {}, "r2": {}, "targets": {}}
    for name in names:
        result["within_scene_variance_share"][name] = within_scene_share(
            data[f"x_{name}"], data["scene"]
        )
    own = data["x_own"]
    for quantity in QUANTITIES:
        present = data[f"{quantity}_present"]
        y = data[f"{quantity}_value"][present]
        parts = part[present]
        result["targets"][quantity] = {
            "fit": int((parts == 0).sum()),
            "stop": int((parts == 1).sum()),
            "score": int((parts == 2).sum()),
        }
        scores = {"own": fit_r2(own[present], y, parts, seed, epochs)}
        for name in names[1:]:
            x = np.concatenate((own[present], data[f"x_{name}"][present]), 1)
            scores[f"own+{name}"] = fit_r2(x, y, parts, seed, epochs)
        result["r2"][quantity] = scores
    return result


def history_steps(text: str) -> tuple[int, ...]:
    """``--steps``: comma-separated history step indices in -8…-1 (or 0…7), distinct."""
    try:
        steps = tuple(int(part) for part in text.split(","))
    except ValueError:
        steps = ()
    if not steps or len(set(steps)) != len(steps) or not all(-8 <= s <= 7 for s in steps):
        raise argparse.ArgumentTypeError(
            f"expected distinct history steps in -8..7 separated by commas (-1,-3), got {text!r}"
        )
    return steps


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
        help="a SCALE-Net or CS-LSTM checkpoint to probe (repeatable)",
    )
    parser.add_argument("--windows", type=int, default=3000, help="windows sampled")
    parser.add_argument("--epochs", type=int, default=150, help="MLP epochs at most")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--steps",
        type=history_steps,
        default=(-1,),
        help="history steps the own features and SCALE-Net's layers are read at, e.g. -1,-3 "
        "(the last and 1 s before); default -1",
    )
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    names = [name for name, _ in args.checkpoint]
    if len(set(names)) != len(names):
        parser.error(f"--checkpoint names must be distinct; got {names}")
    models = {}
    for name, path in args.checkpoint:
        model, _ = load_checkpoint(path)
        if not isinstance(model, ScaleNet | CSLSTM):
            kind = type(model).__name__
            parser.error(f"--checkpoint {name}={path} is a {kind}, not SCALE-Net or CS-LSTM")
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
        "quantities": list(QUANTITIES),
        "windows": len(indices),
        "checkpoints": {},
    }
    report["args"]["checkpoint"] = {name: str(path) for name, path in args.checkpoint}
    for name, model in models.items():
        data = collect(dataset, indices, model, args.steps)
        result = probe(data, args.seed, args.epochs)
        result["model"] = model.model_type
        if isinstance(model, ScaleNet):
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
