"""How much of V-LSTM's error could interaction explain on highway-env traffic? A probe.

SCALE-Net's accuracy target (issue #3: ≤ 0.75× V-LSTM's RMSE at 4 s in scenes with ≥ 8 vehicles)
presumes that the surrounding vehicles carry information about a vehicle's future that its own
history does not. This benchmark measures that headroom directly, independently of the EGCN:

1. The shipped V-LSTM predicts every target of a set of windows (targets with the full 3.5 s
   history and the full 4 s future only).
2. Small MLPs are fitted to V-LSTM's residual (true future − prediction, 8 × 2 values) from
   three feature sets, each with the same recipe (2 × 256 ReLU, Adam, MSE, early stopping on a
   validation split):

   - ``own``: the target's own 8-step history and V-LSTM's prediction — what V-LSTM already
     sees; it measures how far V-LSTM itself is from converged on its own input.
   - ``own+neighbours``: plus the six neighbours highway-env's driver models react to (IDM
     follows the leader; MOBIL weighs the leader and follower in the own and adjacent lanes):
     the nearest vehicle ahead and behind in the own lane and in each adjacent lane, their
     position and velocity relative to the target 0, 1 and 2 s before the last history step.
   - ``own+egcn``: the own features plus the shipped SCALE-Net's interaction embedding H^L of the
     target at every history step — what its EGCN actually passes on to its LSTM.

The gain of ``own+neighbours`` over ``own`` is a lower bound on the headroom for interaction (what
this probe recovers, not all there is); the gain of ``own+egcn`` over ``own`` is how much the
paper's EGCN embedding holds. Caveats: the probes are fitted on training-split residuals of models
trained on that split; lanes are told apart by lateral offsets in the ego's frame, right on
highway-v0's straight roads, approximate where the ego's heading departs from the road's.

    python benchmarks/interaction_headroom.py --data data/highway-v1
    python benchmarks/interaction_headroom.py --data data/highway-v1 --train-windows 2000 \
        --test-windows 2000   # a quick look
    python benchmarks/interaction_headroom.py --data data/mixed200 \
        --test-data heterogeneous=data/heldout-heterogeneous \
        --test-data aggressive=data/heldout-aggressive \
        --out benchmarks/results/interaction_headroom_interactive.json

Writes ``benchmarks/results/interaction_headroom.json`` (``--out``). ``--test-data NAME=DIR`` scores
the probes fitted on ``--data`` on the test split of another dataset too (a held-out population);
``--checkpoints DIR`` takes V-LSTM and SCALE-Net from ``DIR/vlstm`` and ``DIR/scalenet`` instead of
the shipped ones.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from scalenet_sim.checkpoint import load_checkpoint
from scalenet_sim.predictors import SHIPPED_CHECKPOINTS
from scalenet_sim.training import HORIZONS, WindowDataset, collate

ROOT = Path(__file__).resolve().parent
LANE_WIDTH = 4.0  # highway-env StraightLane.DEFAULT_WIDTH
PROBE_STEPS = (7, 5, 3)  # history steps whose neighbour states the probe sees (7 = last)
DENSE = 8  # vehicles in the scene, the "dense" threshold


def neighbour_features(
    states: torch.Tensor, valid: torch.Tensor, batch: torch.Tensor, target: torch.Tensor
) -> torch.Tensor:
    """The six IDM/MOBIL neighbours of M targets, ``[M, 6 · (1 + 4 · len(PROBE_STEPS))]``.

    Args:
        states: ``[B, T, N, 5]`` states in each scene's last-step ego frame.
        valid: ``[B, T, N]``.
        batch: ``[M]`` scene of each target.
        target: ``[M]`` its slot.

    Slots: (own lane, left, right) × (ahead, behind), lanes told apart by the lateral offset at
    the last step (|Δy| < w/2: own lane; w/2 ≤ |Δy| < 3w/2: adjacent). Each slot holds a presence
    flag and Δ(x, y, vx, vy) to the target at each of ``PROBE_STEPS`` (0 where absent or unseen).
    """
    s, v = states[batch], valid[batch]  # [M, T, N, 5], [M, T, N]
    m = torch.arange(len(batch))
    own = s[m, :, target]  # [M, T, 5]
    rel = s[:, -1, :, :4] - own[:, -1, None, :4]  # [M, N, 4]
    present = v[:, -1] & (torch.arange(s.shape[2])[None, :] != target[:, None])
    dy = rel[..., 1]
    lanes = (
        dy.abs() < LANE_WIDTH / 2,
        (dy <= -LANE_WIDTH / 2) & (dy > -1.5 * LANE_WIDTH),
        (dy >= LANE_WIDTH / 2) & (dy < 1.5 * LANE_WIDTH),
    )
    out = []
    for lane in lanes:
        for ahead in (True, False):
            match = present & lane & ((rel[..., 0] > 0) == ahead)
            has = match.any(1)
            gap = torch.where(match, rel[..., 0].abs(), torch.full_like(rel[..., 0], torch.inf))
            j = gap.argmin(1)
            out.append(has[:, None].to(s.dtype))
            for t in PROBE_STEPS:
                seen = has & v[m, t, j] & v[m, t, target]
                out.append((s[m, t, j, :4] - own[:, t, :4]) * seen[:, None])
    return torch.cat(out, 1)


@torch.no_grad()
def collect(
    dataset: WindowDataset,
    indices: np.ndarray,
    vlstm: nn.Module,
    scalenet: nn.Module,
    batch_size: int = 128,
) -> dict[str, np.ndarray]:
    """Features, V-LSTM residuals and scene sizes of every full-history, full-future target."""
    rows: dict[str, list[torch.Tensor]] = {
        k: [] for k in ("own", "neighbours", "egcn", "residual", "scalenet_error", "n")
    }
    for start in range(0, len(indices), batch_size):
        items = [dataset[int(i)] for i in indices[start : start + batch_size]]
        batch = collate(items, dataset.radius)
        scene = batch.scene
        full = scene.target & scene.valid.all(1) & batch.future_valid.all(-1)
        if not bool(full.any()):
            continue
        predicted = vlstm(scene)  # [B, N, F, 2]
        h = scalenet.interaction(scene)  # [B, T, N, f]
        scalenet_pred = scalenet(scene)
        b_idx, v_idx = torch.nonzero(full, as_tuple=True)
        last = scene.states_last[b_idx, -1, v_idx, :2]  # [M, 2]
        history = scene.states_last[b_idx, :, v_idx].clone()  # [M, T, 5]
        history[..., :2] -= last[:, None, :]
        vl = predicted[b_idx, v_idx] - last[:, None, :]  # [M, F, 2]
        rows["own"].append(torch.cat((history.flatten(1), vl.flatten(1)), 1))
        rows["egcn"].append(h[b_idx, :, v_idx].flatten(1))
        rows["neighbours"].append(neighbour_features(scene.states_last, scene.valid, b_idx, v_idx))
        truth = batch.future[b_idx, v_idx]
        rows["residual"].append((truth - predicted[b_idx, v_idx]).flatten(1))
        rows["scalenet_error"].append((truth - scalenet_pred[b_idx, v_idx]).flatten(1))
        rows["n"].append(batch.n_vehicles[b_idx])
    return {k: torch.cat(v).double().numpy() for k, v in rows.items()}


def features(data: dict[str, np.ndarray], kind: str) -> np.ndarray:
    """The probe input of one feature set."""
    if kind == "own":
        return data["own"]
    if kind == "own+neighbours":
        return np.concatenate((data["own"], data["neighbours"]), 1)
    if kind == "own+egcn":
        return np.concatenate((data["own"], data["egcn"]), 1)
    raise ValueError(f"unknown feature set {kind!r}")


def fit_probe(
    x_train: np.ndarray,
    y_train: np.ndarray,
    x_val: np.ndarray,
    y_val: np.ndarray,
    epochs: int,
    seed: int,
) -> nn.Module:
    """An MLP from features to the residual, with the validation-best weights."""
    torch.manual_seed(seed)
    mean, std = x_train.mean(0), x_train.std(0) + 1e-6
    net = nn.Sequential(
        nn.Linear(x_train.shape[1], 256),
        nn.ReLU(),
        nn.Linear(256, 256),
        nn.ReLU(),
        nn.Linear(256, y_train.shape[1]),
    )
    scaler = nn.Module()
    scaler.register_buffer("mean", torch.tensor(mean, dtype=torch.float32))
    scaler.register_buffer("std", torch.tensor(std, dtype=torch.float32))
    xt = (torch.tensor(x_train, dtype=torch.float32) - scaler.mean) / scaler.std
    yt = torch.tensor(y_train, dtype=torch.float32)
    xv = (torch.tensor(x_val, dtype=torch.float32) - scaler.mean) / scaler.std
    yv = torch.tensor(y_val, dtype=torch.float32)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-5)
    generator = torch.Generator().manual_seed(seed)
    best, best_state = float("inf"), None
    for _ in range(epochs):
        net.train()
        for chunk in torch.randperm(len(xt), generator=generator).split(512):
            optimizer.zero_grad()
            loss = (net(xt[chunk]) - yt[chunk]).square().mean()
            loss.backward()
            optimizer.step()
        net.eval()
        with torch.no_grad():
            val = float((net(xv) - yv).square().mean())
        if val < best:
            best, best_state = val, {k: v.clone() for k, v in net.state_dict().items()}
    if best_state is None:
        raise RuntimeError(f"the probe's validation loss was never finite (last: {val})")
    net.load_state_dict(best_state)

    class Probe(nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return net((x - scaler.mean) / scaler.std)

    return Probe()


def rmse(error: np.ndarray, mask: np.ndarray | None = None) -> dict[str, float]:
    """RMSE [m] at 1–4 s of ``[M, 16]`` errors (8 steps × (x, y))."""
    if mask is not None:
        error = error[mask]
    dist2 = (error.reshape(len(error), 8, 2) ** 2).sum(-1)
    return {f"{h:g}s": float(np.sqrt(dist2[:, k].mean())) for h, k in HORIZONS.items()}


def named_dataset(text: str) -> tuple[str, Path]:
    """``NAME=DIR`` of ``--test-data``."""
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=DIR (aggressive=data/x), got {text!r}")
    return name, Path(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--train-windows", type=int, default=30000)
    parser.add_argument("--val-windows", type=int, default=4000)
    parser.add_argument("--test-windows", type=int, default=10000)
    parser.add_argument("--epochs", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "interaction_headroom.json")
    parser.add_argument(
        "--test-data",
        action="append",
        default=[],
        type=named_dataset,
        metavar="NAME=DIR",
        help="also score the probes on this dataset's test split (repeatable)",
    )
    parser.add_argument(
        "--checkpoints",
        type=Path,
        default=SHIPPED_CHECKPOINTS,
        help="directory holding vlstm/ and scalenet/ (default: the shipped ones)",
    )
    args = parser.parse_args()
    names = [name for name, _ in args.test_data]
    if len(set(names)) != len(names) or "test" in names:
        raise SystemExit(f"--test-data names must be distinct and not 'test'; got {names}")
    for name, path in args.test_data:
        if not path.is_dir():
            raise SystemExit(f"--test-data {name}={path}: no such dataset directory")
    started = time.perf_counter()
    vlstm, _ = load_checkpoint(args.checkpoints / "vlstm")
    scalenet, _ = load_checkpoint(args.checkpoints / "scalenet")
    vlstm.eval()
    scalenet.eval()
    rng = np.random.default_rng(args.seed)
    data = {}
    for split, size in (
        ("train", args.train_windows),
        ("val", args.val_windows),
        ("test", args.test_windows),
    ):
        dataset = WindowDataset(args.data, split)
        indices = np.arange(len(dataset))
        if len(indices) > size:
            indices = np.sort(rng.choice(indices, size, replace=False))
        data[split] = collect(dataset, indices, vlstm, scalenet)
        print(f"{split}: {len(indices)} windows, {len(data[split]['n'])} targets", flush=True)
    tests = {"test": data["test"]}
    for name, path in args.test_data:
        dataset = WindowDataset(path, "test")
        indices = np.arange(len(dataset))
        if len(indices) > args.test_windows:
            indices = np.sort(rng.choice(indices, args.test_windows, replace=False))
        tests[name] = collect(dataset, indices, vlstm, scalenet)
        print(f"{name}: {len(indices)} windows, {len(tests[name]['n'])} targets", flush=True)
    dense = {name: test["n"] >= DENSE for name, test in tests.items()}
    scored = {
        name: {
            "vlstm": {"all": rmse(test["residual"]), "dense": rmse(test["residual"], dense[name])},
            "scalenet": {
                "all": rmse(test["scalenet_error"]),
                "dense": rmse(test["scalenet_error"], dense[name]),
            },
        }
        for name, test in tests.items()
    }
    for kind in ("own", "own+neighbours", "own+egcn"):
        probe = fit_probe(
            features(data["train"], kind),
            data["train"]["residual"],
            features(data["val"], kind),
            data["val"]["residual"],
            args.epochs,
            args.seed,
        )
        for name, test in tests.items():
            with torch.no_grad():
                x = torch.tensor(features(test, kind), dtype=torch.float32)
                corrected = probe(x).numpy()
            error = test["residual"] - corrected
            scored[name][f"vlstm+probe({kind})"] = {
                "all": rmse(error),
                "dense": rmse(error, dense[name]),
            }
            print(name, kind, scored[name][f"vlstm+probe({kind})"], flush=True)
    options = {k: v for k, v in vars(args).items() if k not in ("out", "test_data")}
    if options["checkpoints"] == SHIPPED_CHECKPOINTS:
        del options["checkpoints"]
    command = "python benchmarks/interaction_headroom.py " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in options.items()
    )
    command += "".join(f" --test-data {name}={path}" for name, path in args.test_data)
    report = {
        "command": command,
        "checkpoints": {
            "vlstm": str(args.checkpoints / "vlstm"),
            "scalenet": str(args.checkpoints / "scalenet"),
        },
        "targets": {s: len(d["n"]) for s, d in data.items()},
        "dense_targets": int(dense["test"].sum()),
        "note": "targets with the full 8-step history and 8-step future only; RMSE [m]; "
        f"'dense': scenes with >= {DENSE} vehicles",
        "rmse": scored["test"],
        "wall_s": round(time.perf_counter() - started, 1),
    }
    if args.test_data:
        report["held_out"] = {
            name: {
                "targets": len(tests[name]["n"]),
                "dense_targets": int(dense[name].sum()),
                "rmse": scored[name],
            }
            for name, _ in args.test_data
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(scored, indent=1))


if __name__ == "__main__":
    main()
