"""Training of SCALE-Net, V-LSTM and CS-LSTM on scene windows (paper Sec. VI-A).

- **Loss**, eqs. 9–10: ``sqrt(Σ_scenes Σ_vehicles Σ_k dist² / Σ_scenes n_vehicles)`` over the
  predicted vehicles of a batch — the denominator counts vehicles, not vehicle-steps. Future
  steps where a vehicle is no longer observed are left out of the numerator.
- **Schedule**: Adam in two phases, ``lr 0.0011`` then ``lr 1e-4``, each with ``decay 1e-4``.
  "decay" is read as Keras' (the paper's framework era) time-based decay: within a phase the
  learning rate at iteration i is ``lr / (1 + decay · i)``; the iteration count restarts with the
  second optimiser. Epoch counts are configurable (the paper: 100 + 50).
- **Balance**: the training windows of an epoch can be balanced over the centre's manoeuvre
  (``"oversample"``: every class drawn equally often, with replacement; ``"downsample"``: every
  class cut to the rarest one's count, as in the paper's Table I; ``"none"``).
- **Outputs** of ``train(config, out)``: ``out/best/`` (a checkpoint of the epoch with the lowest
  validation RMSE), ``out/last/`` (the same format, every epoch), ``out/state.pt`` (optimiser,
  scheduler, epoch and random states, to resume), ``out/log.csv`` and TensorBoard events in
  ``out/tensorboard/``, ``out/train_config.json``.
- **Warm start** (``init_from``): the run starts from another checkpoint's weights wherever the
  parameter names and shapes match (:func:`warm_start`). From a trained V-LSTM, SCALE-Net gets
  V-LSTM's encoder, decoder and output MLP; the encoder's input columns for the EGCN features
  start at zero, so training begins from that V-LSTM's predictions exactly. The EGCN starts from
  its usual initialisation unless an earlier source (a trained SCALE-Net) provides it.
- **Several processes** (``torchrun --nproc_per_node=K``): each process trains on a disjoint
  shard of every epoch's windows; gradients are averaged by ``DistributedDataParallel`` (gloo on
  the CPU, NCCL on GPUs); rank 0 validates, logs and saves.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import random
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.distributed as dist

from scalenet_sim.checkpoint import load_checkpoint, save_checkpoint
from scalenet_sim.data.rollout import Rollout, load_rollout
from scalenet_sim.data.windows import MANEUVERS, SceneWindows, extract_scene, scene_windows
from scalenet_sim.graph import SceneTensors, pad_scenes, scene_tensors, to_frame
from scalenet_sim.models import MODEL_TYPES, build_model

__all__ = [
    "HORIZONS",
    "WARM_START_FAMILIES",
    "WARM_START_FILE",
    "Batch",
    "TrainConfig",
    "WindowDataset",
    "batches",
    "collate",
    "evaluate",
    "rmse_loss",
    "train",
    "warm_start",
]

#: Reported horizons [s] → future step index (0.5 s steps).
HORIZONS = {1.0: 1, 2.0: 3, 3.0: 5, 4.0: 7}

Balance = Literal["none", "oversample", "downsample"]


@dataclass(frozen=True)
class TrainConfig:
    """A training run (recorded next to its outputs).

    ``init_from=(scalenet_ckpt, vlstm_ckpt)`` takes the EGCN from the first checkpoint and the
    LSTMs and MLP from the second.
    """

    data: str
    """Dataset directory (``scalenet-sim generate-data``)."""
    model: str = "scalenet"
    """``scalenet``, ``vlstm`` or ``cslstm``."""
    model_config: dict[str, Any] = field(default_factory=dict)
    """Overrides of the model config's defaults."""
    epochs: tuple[int, int] = (100, 50)
    """Epochs of the two phases (the paper: 100 and 50)."""
    lr: tuple[float, float] = (0.0011, 1e-4)
    """Initial learning rate of each phase."""
    decay: float = 1e-4
    """Keras time-based decay of each phase: lr_i = lr / (1 + decay · i)."""
    batch_size: int = 64
    """Scenes per batch (the paper: 64)."""
    epoch_windows: int | None = None
    """Training windows drawn per epoch (None: as many as the split has)."""
    balance: Balance = "oversample"
    """Manoeuvre balancing of each epoch's training windows."""
    include_crash: bool = False
    """Train on windows that contain a crash too."""
    stride: int = 1
    """Frames between window starts."""
    radius: float = 50.0
    """Sensing radius [m]."""
    max_val_windows: int | None = 4096
    """Validation windows used each epoch (a fixed, seeded subset)."""
    seed: int = 0
    """Seeds Python, numpy and torch."""
    device: str = "cpu"
    """``cpu`` or ``cuda`` (``cuda:<rank>`` under torchrun)."""
    init_from: str | tuple[str, ...] | None = None
    """Checkpoints whose matching weights start the run, applied in order (:func:`warm_start`)."""
    truncate_history: float = 0.0
    """Fraction of each vehicle's training histories cut to 1…T observed steps (uniform), as the
    wrapper masks a vehicle that just appeared; 0 trains on full histories only."""
    population_weights: dict[str, float] = field(default_factory=dict)
    """Loss weight of each driver population's training windows, e.g. ``{"default": 4.0,
    "aggressive": 0.5}`` (a population not named weighs 1; a rollout's population is the one
    ``generate-data`` recorded, ``default`` where none is). Each window's squared errors and
    vehicle count are weighted (:func:`rmse_loss`): populations whose errors differ threefold
    otherwise make shares of the loss ninefold apart. Empty: eq. 10 as it is."""

    def __post_init__(self) -> None:
        problems = []
        if not 0.0 <= self.truncate_history <= 1.0:
            problems.append(f"truncate_history must be in [0, 1]; got {self.truncate_history}")
        if self.model not in MODEL_TYPES:
            problems.append(f"model must be one of {sorted(MODEL_TYPES)}; got {self.model!r}")
        if len(self.epochs) != 2 or min(self.epochs) < 0 or sum(self.epochs) < 1:
            problems.append(f"epochs must be two counts >= 0, not both 0; got {self.epochs}")
        if len(self.lr) != 2 or min(self.lr) <= 0:
            problems.append(f"lr must be two positive rates; got {self.lr}")
        if self.decay < 0 or self.batch_size < 1 or self.stride < 1:
            problems.append("decay must be >= 0, batch_size and stride >= 1")
        if self.balance not in ("none", "oversample", "downsample"):
            problems.append(f"balance must be none, oversample or downsample; got {self.balance!r}")
        bad = {
            k: v
            for k, v in self.population_weights.items()
            if not isinstance(v, int | float) or isinstance(v, bool) or not 0 < v < math.inf
        }
        if bad:
            problems.append(f"population_weights must be positive finite numbers; got {bad}")
        if problems:
            raise ValueError("TrainConfig: " + "; ".join(problems))

    def init_paths(self) -> list[str]:
        """The warm-start checkpoints, in the order they are applied."""
        if self.init_from is None:
            return []
        return [self.init_from] if isinstance(self.init_from, str) else list(self.init_from)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }


class WindowDataset(torch.utils.data.Dataset):
    """Every scene window of one split of a dataset directory.

    Args:
        directory: dataset directory (with ``rollouts/<split>/*.npz``), or a list of rollouts.
        split: ``train``, ``val``, ``test``, or ``all`` (every split: for a dataset held out
            as a whole); ignored for a list of rollouts.
        include_crash: keep windows that contain a crash.
        stride: frames between window starts.
        radius: sensing radius [m].
    """

    def __init__(
        self,
        directory: str | os.PathLike[str] | Sequence[Rollout],
        split: str = "train",
        include_crash: bool = False,
        stride: int = 1,
        radius: float = 50.0,
    ) -> None:
        if isinstance(directory, str | os.PathLike):
            pattern = f"rollouts/{'*' if split == 'all' else split}/*.npz"
            files = sorted(Path(directory).glob(pattern))
            if not files:
                raise FileNotFoundError(
                    f"no rollouts match {Path(directory) / pattern}; generate them with "
                    "`scalenet-sim generate-data` or import NGSIM with `scalenet-sim import-ngsim`"
                )
            self.rollouts = [load_rollout(f) for f in files]
        else:
            self.rollouts = list(directory)
        self.radius = radius
        parts: list[tuple[int, SceneWindows]] = [
            (i, scene_windows(r, stride=stride, radius=radius)) for i, r in enumerate(self.rollouts)
        ]
        keep = [(i, w, np.ones(len(w), bool) if include_crash else ~w.crash) for i, w in parts]
        self.rollout_index = np.concatenate([np.full(int(k.sum()), i) for i, _, k in keep])
        self.start = np.concatenate([w.start[k] for _, w, k in keep])
        self.centre = np.concatenate([w.centre[k] for _, w, k in keep])
        self.maneuver = np.concatenate([w.maneuver[k] for _, w, k in keep])
        self.n_vehicles = np.concatenate([w.n_vehicles[k] for _, w, k in keep])
        #: each rollout's driver population (``default`` where the rollout records none)
        self.rollout_population = np.array(
            [str(r.source.get("traffic", {}).get("population", "default")) for r in self.rollouts]
        )

    def window_weights(self, weights: Mapping[str, float], strict: bool = True) -> np.ndarray:
        """Each window's weight: its rollout's population's entry of ``weights`` (1 if absent).

        Raises:
            ValueError: ``strict`` and ``weights`` names a population that no rollout of this
                split has (a misspelt name would otherwise weigh nothing).
        """
        present = sorted(set(self.rollout_population.tolist()))
        unknown = sorted(set(weights) - set(present))
        if unknown and strict:
            raise ValueError(
                f"population weights for {unknown}, but the rollouts of this split have the "
                f"populations {present}"
            )
        per_rollout = np.array([float(weights.get(p, 1.0)) for p in self.rollout_population])
        return per_rollout[self.rollout_index]

    def __len__(self) -> int:
        return int(self.start.shape[0])

    def __getitem__(self, index: int) -> tuple[np.ndarray, np.ndarray, int, int]:
        """``(states[16, n, 5], valid[16, n], ego, maneuver)`` of window ``index``."""
        states, valid, ego = extract_scene(
            self.rollouts[int(self.rollout_index[index])],
            int(self.start[index]),
            int(self.centre[index]),
            radius=self.radius,
        )
        return states, valid, ego, int(self.maneuver[index])

    def class_counts(self) -> dict[str, int]:
        """Windows per manoeuvre."""
        return {name: int((self.maneuver == k).sum()) for k, name in enumerate(MANEUVERS)}


@dataclass(frozen=True)
class Batch:
    """A collated batch: the history as scene tensors and the future in the last-step ego frame.

    Attributes:
        scene: history (8 steps) of every scene. future: ``[B, N, 8, 2]`` true positions.
        future_valid: ``[B, N, 8]`` observed and a target. maneuver: ``[B]``.
        n_vehicles: ``[B]`` vehicles per scene (the ego included).
    """

    scene: SceneTensors
    future: torch.Tensor
    future_valid: torch.Tensor
    maneuver: torch.Tensor
    n_vehicles: torch.Tensor


def collate(
    items: Sequence[tuple[np.ndarray, np.ndarray, int, int]],
    radius: float = 50.0,
    history: int = 8,
) -> Batch:
    """Pad windows and split them into history scene tensors and future targets."""
    states, valid = pad_scenes([s for s, _, _, _ in items], [v for _, v, _, _ in items])
    ego = torch.tensor([e for _, _, e, _ in items], dtype=torch.int64)
    states_t, valid_t = torch.from_numpy(states), torch.from_numpy(valid)
    scene = scene_tensors(states_t[:, :history], valid_t[:, :history], ego, radius)
    batch = torch.arange(len(items))
    origin = states_t[batch, history - 1, ego]  # [B, 5] ego at the last history step
    future = to_frame(states_t[:, history:], origin[:, None, None, :])[..., :2]  # [B, F, N, 2]
    future_valid = valid_t[:, history:].transpose(1, 2) & scene.target[..., None]
    return Batch(
        scene=scene,
        future=future.transpose(1, 2).float(),
        future_valid=future_valid,
        maneuver=torch.tensor([m for _, _, _, m in items], dtype=torch.int64),
        n_vehicles=torch.tensor([s.shape[1] for s, _, _, _ in items], dtype=torch.int64),
    )


def squared_errors(predicted: torch.Tensor, batch: Batch) -> torch.Tensor:
    """``[B, N, F]`` squared distances (eq. 9), 0 where the future is not observed."""
    dist = (predicted - batch.future).square().sum(-1)
    return torch.where(batch.future_valid, dist, torch.zeros_like(dist))


def rmse_loss(
    predicted: torch.Tensor, batch: Batch, weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Eq. 10 on a batch: sqrt(Σ dist² / number of predicted vehicles).

    ``weights`` (``[B]``, one per scene) weigh each scene's squared distances and its vehicles
    alike — a weighted mean under the root, so weights of 1 give eq. 10 exactly.
    """
    if weights is None:
        vehicles = batch.future_valid.any(-1).sum().clamp(min=1)
        return torch.sqrt(squared_errors(predicted, batch).sum() / vehicles + 1e-12)
    per_scene = squared_errors(predicted, batch).sum((1, 2))  # [B]
    vehicles = batch.future_valid.any(-1).sum(1).to(per_scene.dtype)  # [B]
    total = (weights * vehicles).sum().clamp(min=1e-12)
    return torch.sqrt((weights * per_scene).sum() / total + 1e-12)


def truncate_histories(
    item: tuple[np.ndarray, np.ndarray, int, int],
    fraction: float,
    rng: np.random.Generator,
    history: int = 8,
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """A window whose vehicles' histories are cut short, each with probability ``fraction``.

    A cut vehicle keeps its last ``L`` history steps observed, ``L`` uniform in 1 … ``history``
    (the steps before are masked, as the wrapper masks a vehicle that just appeared); the future
    is untouched, so it stays a target. The ego is never cut (the scene's frame is its pose).
    """
    states, valid, ego, maneuver = item
    if fraction <= 0.0:
        return item
    valid = valid.copy()
    n = valid.shape[1]
    cut = rng.random(n) < fraction
    kept = rng.integers(1, history + 1, size=n)
    for vehicle in np.flatnonzero(cut):
        if vehicle != ego:
            valid[: history - kept[vehicle], vehicle] = False
    return states, valid, ego, maneuver


def batches(
    dataset: WindowDataset,
    indices: Sequence[int],
    batch_size: int,
    radius: float,
    transform: Callable[[tuple], tuple] | None = None,
) -> Iterator[Batch]:
    """The windows ``indices`` of ``dataset`` in order, collated ``batch_size`` at a time.

    ``radius`` is the graph's edge radius [m] (:func:`collate`); ``transform``, if given, is
    applied to each window before collation (training's random history truncation).
    """
    for start in range(0, len(indices), batch_size):
        items = [dataset[int(i)] for i in indices[start : start + batch_size]]
        yield collate([transform(i) for i in items] if transform else items, radius)


@torch.no_grad()
def evaluate(
    predict: Any,
    dataset: WindowDataset,
    indices: Sequence[int] | None = None,
    batch_size: int = 128,
    weights: Sequence[float] | np.ndarray | None = None,
) -> dict[str, Any]:
    """RMSE per horizon, overall, per manoeuvre and per scene size of a predictor on windows.

    Args:
        predict: a callable ``SceneTensors -> [B, N, 8, 2]`` (a model in eval mode, or a
            :class:`~scalenet_sim.predictors.Predictor`'s ``predict_tensors``).
        dataset: the windows.
        indices: the subset to use (default: all).
        batch_size: scenes per forward pass.
        weights: one per window of ``indices`` (:meth:`WindowDataset.window_weights`): adds
            ``rmse_all_weighted``, ``rmse_all`` with each window's squared errors and observed
            steps multiplied by its weight (training's :func:`rmse_loss` weighs the same
            windows, counting vehicles instead of steps).

    Returns:
        ``{"rmse": {"1s": …, …, "4s": …}, "rmse_all": …, "by_maneuver": {name: {"4s": …}},
        "by_n_vehicles": {n: {"4s": …, "vehicles": …}}, "vehicles": …}`` — RMSE [m] at a horizon
        is ``sqrt(mean over observed predicted vehicles of dist²)``.
    """
    indices = range(len(dataset)) if indices is None else indices
    if weights is not None and len(weights) != len(indices):
        raise ValueError(f"evaluate: {len(weights)} weights for {len(indices)} windows")
    total = torch.zeros(8, dtype=torch.float64)
    count = torch.zeros(8, dtype=torch.float64)
    weighted = [0.0, 0.0]
    done = 0
    per_class = {k: [0.0, 0] for k in range(len(MANEUVERS))}
    per_size: dict[int, list[float]] = {}
    for batch in batches(dataset, list(indices), batch_size, dataset.radius):
        errors = squared_errors(predict(batch.scene), batch).double()  # [B, N, F]
        total += errors.sum((0, 1))
        count += batch.future_valid.sum((0, 1)).double()
        if weights is not None:
            w = torch.as_tensor(
                np.asarray(weights[done : done + len(batch.maneuver)]), dtype=torch.float64
            )
            weighted[0] += float((w * errors.sum((1, 2))).sum())
            weighted[1] += float((w * batch.future_valid.sum((1, 2)).double()).sum())
            done += len(batch.maneuver)
        last = errors[..., 7]
        seen = batch.future_valid[..., 7]
        for b in range(len(batch.maneuver)):
            s, c = float(last[b][seen[b]].sum()), int(seen[b].sum())
            per_class[int(batch.maneuver[b])][0] += s
            per_class[int(batch.maneuver[b])][1] += c
            entry = per_size.setdefault(int(batch.n_vehicles[b]), [0.0, 0])
            entry[0] += s
            entry[1] += c
    rmse = torch.sqrt(total / count.clamp(min=1))
    extra = (
        {}
        if weights is None
        else {"rmse_all_weighted": math.sqrt(weighted[0] / max(weighted[1], 1e-12))}
    )
    return {
        **extra,
        "rmse": {f"{h:g}s": float(rmse[k]) for h, k in HORIZONS.items()},
        "rmse_all": float(torch.sqrt(total.sum() / count.sum().clamp(min=1))),
        "by_maneuver": {
            MANEUVERS[k]: {"4s": math.sqrt(s / c) if c else None, "vehicles": c}
            for k, (s, c) in per_class.items()
        },
        "by_n_vehicles": {
            n: {"4s": math.sqrt(s / c) if c else None, "vehicles": c}
            for n, (s, c) in sorted(per_size.items())
        },
        "vehicles": int(count[7]),
    }


def epoch_indices(
    maneuver: np.ndarray, balance: str, size: int | None, rng: np.random.Generator
) -> np.ndarray:
    """The training window indices of one epoch, shuffled and balanced as asked."""
    classes = [np.flatnonzero(maneuver == k) for k in range(len(MANEUVERS))]
    present = [c for c in classes if len(c)]
    if balance == "downsample":
        smallest = min(len(c) for c in present)
        chosen = np.concatenate([rng.choice(c, smallest, replace=False) for c in present])
    elif balance == "oversample":
        n = size or len(maneuver)
        per = -(-n // len(present))
        chosen = np.concatenate([rng.choice(c, per, replace=len(c) < per) for c in present])
    else:
        chosen = np.arange(len(maneuver))
    rng.shuffle(chosen)
    return chosen[:size] if size else chosen


def _world() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


#: Model types whose weights :func:`warm_start` may carry into each other (same names, same
#: meaning: SCALE-Net is V-LSTM's encoder-decoder with extra encoder inputs appended).
WARM_START_FAMILIES = ({"vlstm", "scalenet"}, {"cslstm"})


def warm_start(model: torch.nn.Module, source: torch.nn.Module) -> list[str]:
    """Copy ``source``'s weights into ``model`` wherever names and shapes match.

    A parameter whose source is narrower only in its last dimension (an LSTM's input weights
    when ``model`` feeds it extra features) gets the source's columns first and zeros in the
    extra ones. Parameters ``source`` lacks keep their initialisation. Every shape is checked
    before anything is copied, so a refused warm start leaves ``model`` untouched.

    Returns:
        The names copied (fully or by columns).

    Raises:
        ValueError: the two model types do not share a meaning for their weights (see
            :data:`WARM_START_FAMILIES`), a shared name has incompatible shapes, or nothing
            matches.
    """
    kinds = (getattr(model, "model_type", None), getattr(source, "model_type", None))
    if None not in kinds and not any(set(kinds) <= family for family in WARM_START_FAMILIES):
        raise ValueError(
            f"warm start: a {kinds[0]} cannot start from a {kinds[1]} checkpoint (their "
            f"weights do not correspond); compatible: {[sorted(f) for f in WARM_START_FAMILIES]}"
        )
    target_state = model.state_dict()
    plan = []
    for name, value in source.state_dict().items():
        if name not in target_state:
            continue
        target = target_state[name]
        widened = (
            target.dim() == value.dim() == 2
            and target.shape[0] == value.shape[0]
            and target.shape[1] > value.shape[1]
        )
        if target.shape != value.shape and not widened:
            raise ValueError(
                f"warm start: {name} has shape {tuple(value.shape)} in the source and "
                f"{tuple(target.shape)} in the model; only equal shapes or extra input "
                "columns can be carried over (are the two model configs the same size?)"
            )
        plan.append((name, target, value, widened))
    if not plan:
        raise ValueError(
            f"warm start: no parameter of the source {type(source).__name__} matches the "
            f"model {type(model).__name__}"
        )
    with torch.no_grad():
        for _, target, value, widened in plan:
            if widened:
                target.zero_()
                target[:, : value.shape[1]] = value
            else:
                target.copy_(value)
    model.load_state_dict(target_state)
    return [name for name, *_ in plan]


def train(
    config: TrainConfig, out: str | os.PathLike[str], resume: bool = False, progress: bool = True
) -> dict[str, Any]:
    """Train ``config.model`` and write the outputs listed in the module docstring.

    Args:
        config: the run.
        out: output directory; it must be empty unless ``resume`` (nothing is overwritten) —
            or hold only the start of this same run (its ``train_config.json``, no checkpoint
            yet: a run that failed or was killed in its first epoch), which then starts again.
        resume: continue from ``out/state.pt`` (the config must be the one recorded there).
        progress: show progress bars (rank 0).

    Returns:
        ``{"best_val_rmse": …, "best_epoch": …, "epochs_done": …, "wall_s": …}`` (the validation
        RMSE population-weighted as the loss, when the run has ``population_weights``).
    """
    distributed, device = _init_processes(config)
    rank, _ = _world()
    out = Path(out)
    sources = [] if resume else config.init_paths()  # a resumed run never reads them again
    # Built (and warm-started) before anything is written, so a refused warm start leaves no
    # folder behind; the datasets below draw nothing from torch's generator.
    model, loaded = _initial_model(config, sources)
    # Opened before anything is written, so a bad --data leaves no folder behind either.
    train_set = WindowDataset(
        config.data, "train", config.include_crash, config.stride, config.radius
    )
    val_set = WindowDataset(config.data, "val", False, config.stride, config.radius)
    # Checked here too, before anything is written: a misspelt population leaves no folder.
    window_weights = val_weights = None
    val_indices = _validation_subset(config, len(val_set))
    if config.population_weights:
        window_weights = train_set.window_weights(config.population_weights)
        # the best epoch is chosen by the loss's own weighting
        val_weights = val_set.window_weights(config.population_weights, strict=False)[val_indices]
    # The same run stopped (failed, or was killed) before its first checkpoint: nothing it wrote
    # holds a result (its start files are written again), so it starts again, with or without
    # --resume.
    restart = _never_checkpointed(out, config)
    resume = resume and not restart
    if rank == 0:
        _start_out(out, config, resume, restart, list(zip(sources, loaded, strict=True)))

    model = model.to(device)
    wrapped: torch.nn.Module = model
    if distributed:
        wrapped = torch.nn.parallel.DistributedDataParallel(model)
    run = _RunState()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr[0])
    if resume:
        run = _restore(out / _STATE_FILE, model, optimizer, device)
    writer = None
    if rank == 0:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tensorboard"))
    started = time.time()
    while run.epoch < sum(config.epochs):
        phase = 0 if run.epoch < config.epochs[0] else 1
        if phase != run.phase:
            # Second phase: a fresh Adam (the paper trains "twice"), its own decay clock.
            optimizer = torch.optim.Adam(model.parameters(), lr=config.lr[1])
            run.phase_step, run.phase = 0, phase
        losses, lr = _train_epoch(
            config,
            wrapped,
            optimizer,
            train_set,
            run,
            device,
            progress and rank == 0,
            window_weights,
        )
        run.epoch += 1
        if rank == 0:
            assert writer is not None
            model.eval()
            metrics = evaluate(model, val_set, val_indices, weights=val_weights)
            _save_epoch(out, config, model, metrics, run, started)
            _log_epoch(out, writer, run, metrics, losses, lr, started)
            _save_state(out / _STATE_FILE, model, optimizer, run)
        if distributed:
            dist.barrier()
    if writer is not None:
        writer.close()
    return {
        "best_val_rmse": run.best,
        "best_epoch": run.best_epoch,
        "epochs_done": run.epoch,
        "wall_s": time.time() - started,
    }


#: Optimiser, scheduler, epoch and random states of a run, to resume it.
_STATE_FILE = "state.pt"


@dataclass
class _RunState:
    """Where a run stands; saved in ``state.pt`` after every epoch (with the model and Adam)."""

    epoch: int = 0
    """Epochs done."""
    best: float = math.inf
    """Lowest validation RMSE so far [m]."""
    best_epoch: int = -1
    """The epoch that reached it."""
    phase_step: int = 0
    """Iterations of the current phase: the clock of the time-based decay."""
    phase: int = 0
    """The current phase (0 or 1)."""


def _init_processes(config: TrainConfig) -> tuple[bool, torch.device]:
    """Join the process group under torchrun; ``(distributed, this process's device)``."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if distributed and not dist.is_initialized():
        backend = "nccl" if config.device.startswith("cuda") else "gloo"
        dist.init_process_group(backend)
    device = torch.device(config.device)
    if device.type == "cuda" and distributed:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return distributed, device


def _initial_model(
    config: TrainConfig, sources: Sequence[str]
) -> tuple[torch.nn.Module, list[tuple[torch.nn.Module, Any]]]:
    """Seed, build the model and warm-start it from ``sources``: ``(model, loaded checkpoints)``."""
    for path in sources:
        if not Path(path).exists():
            raise FileNotFoundError(f"init_from {path!r} does not exist (a checkpoint directory)")
    random.seed(config.seed)
    torch.manual_seed(config.seed)
    model = build_model(config.model, config.model_config or None)
    loaded = [load_checkpoint(path) for path in sources]
    for path, (network, _) in zip(sources, loaded, strict=True):
        try:
            warm_start(model, network)
        except ValueError as error:
            raise ValueError(f"init_from {path}: {error}") from error
    return model, loaded


def _start_out(
    out: Path, config: TrainConfig, resume: bool, restart: bool, sources: list[tuple[str, Any]]
) -> None:
    """Check ``out`` (empty, or this run's to resume or restart); record the config and sources."""
    state_path = out / _STATE_FILE
    if resume and not state_path.exists():
        raise FileNotFoundError(f"nothing to resume: {state_path} does not exist")
    if not resume and out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file; --out must be a directory")
    if not resume and not restart and out.exists() and any(out.iterdir()):
        raise FileExistsError(
            f"{out} is not empty ({', '.join(sorted(p.name for p in out.iterdir())[:5])}); "
            "pass resume=True to continue the run it holds, or choose another directory"
        )
    out.mkdir(parents=True, exist_ok=True)
    recorded = out / "train_config.json"
    # a field added since the run began counts as its default
    if (
        resume
        and {**TrainConfig(data=config.data).to_dict(), **json.loads(recorded.read_text())}
        != config.to_dict()
    ):
        raise ValueError(f"{recorded} differs from the requested config; cannot resume")
    recorded.write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    if sources:
        # What the run started from, recorded now: the sources may be replaced later.
        provenance = [_source_provenance(path, info) for path, (_, info) in sources]
        (out / WARM_START_FILE).write_text(json.dumps(provenance, indent=2) + "\n")


def _validation_subset(config: TrainConfig, size: int) -> np.ndarray:
    """The validation windows of every epoch: all, or a seeded subset of ``max_val_windows``."""
    val_rng = np.random.default_rng(config.seed + 1)
    val_indices = np.arange(size)
    if config.max_val_windows and len(val_indices) > config.max_val_windows:
        val_indices = np.sort(val_rng.choice(val_indices, config.max_val_windows, replace=False))
    return val_indices


def _restore(
    path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, device: torch.device
) -> _RunState:
    """Load ``state.pt`` into the model, the optimiser and torch's generator."""
    state = torch.load(path, map_location=device, weights_only=True)
    model.load_state_dict(state["model"])
    run = _RunState(
        epoch=state["epoch"],
        best=state["best"],
        best_epoch=state["best_epoch"],
        phase_step=state["phase_step"],
        phase=state["phase"],
    )
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"])
    return run


def _train_epoch(
    config: TrainConfig,
    wrapped: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    train_set: WindowDataset,
    run: _RunState,
    device: torch.device,
    progress: bool,
    window_weights: np.ndarray | None = None,
) -> tuple[list[float], float]:
    """One epoch over this process's shard of the epoch's windows: ``(losses, last lr)``.

    Advances ``run.phase_step`` (the decay clock) once per batch; the lr is NaN without batches.
    ``window_weights`` (one per training window) weigh the loss (:func:`rmse_loss`).
    """
    rank, world = _world()
    rng = np.random.default_rng([config.seed, run.epoch])
    indices = epoch_indices(train_set.maneuver, config.balance, config.epoch_windows, rng)
    indices = indices[rank::world]
    n_batches = len(indices) // config.batch_size
    wrapped.train()
    losses: list[float] = []
    lr = float("nan")
    bar = _bar(n_batches, f"epoch {run.epoch + 1}/{sum(config.epochs)}", progress)
    # its own generator: a run without truncation draws exactly what it always did
    cut_rng = np.random.default_rng([config.seed, run.epoch, 1])

    def transform(item: tuple) -> tuple:
        return truncate_histories(item, config.truncate_history, cut_rng)

    used = indices[: n_batches * config.batch_size]
    for number, batch in enumerate(
        batches(
            train_set,
            used,
            config.batch_size,
            config.radius,
            transform if config.truncate_history > 0 else None,
        )
    ):
        lr = config.lr[run.phase] / (1.0 + config.decay * run.phase_step)
        for group in optimizer.param_groups:
            group["lr"] = lr
        scene = batch.scene.to(device)
        predicted = wrapped(scene)
        weights = None
        if window_weights is not None:
            chosen = used[number * config.batch_size : (number + 1) * config.batch_size]
            weights = torch.as_tensor(window_weights[chosen], dtype=torch.float32, device=device)
        loss = rmse_loss(predicted, _to(batch, device), weights)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        run.phase_step += 1
        losses.append(float(loss.detach()))
        bar.update(1)
        bar.set_postfix(loss=f"{losses[-1]:.3f}")
    bar.close()
    return losses, lr


def _save_epoch(
    out: Path,
    config: TrainConfig,
    model: torch.nn.Module,
    metrics: dict[str, Any],
    run: _RunState,
    started: float,
) -> None:
    """Checkpoint ``last/`` every epoch and ``best/`` at a new lowest validation RMSE.

    The RMSE is weighted by population as the loss is, when the run has ``population_weights``.
    """
    meta = {
        "train_config": config.to_dict(),
        "epoch": run.epoch,
        "val": metrics,
        "wall_s": time.time() - started,
    }
    save_checkpoint(model, out / "last", metadata=meta, overwrite=True)
    score = metrics.get("rmse_all_weighted", metrics["rmse_all"])
    if score < run.best:
        run.best, run.best_epoch = score, run.epoch
        save_checkpoint(model, out / "best", metadata=meta, overwrite=True)


def _log_epoch(
    out: Path,
    writer: Any,
    run: _RunState,
    metrics: dict[str, Any],
    losses: list[float],
    lr: float,
    started: float,
) -> None:
    """One row of ``log.csv`` and the same scalars in TensorBoard."""
    row = {
        "epoch": run.epoch,
        "phase": run.phase + 1,
        "lr": lr if losses else float("nan"),
        "train_loss": float(np.mean(losses)) if losses else float("nan"),
        "val_rmse": metrics["rmse_all"],
        **{f"val_rmse_{k}": v for k, v in metrics["rmse"].items()},
        **(
            {"val_rmse_weighted": metrics["rmse_all_weighted"]}
            if "rmse_all_weighted" in metrics
            else {}
        ),
        "wall_s": time.time() - started,
    }
    _append_csv(out / "log.csv", row)
    for key, value in row.items():
        if key != "epoch":
            writer.add_scalar(key, value, run.epoch)
    writer.flush()


def _save_state(
    path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, run: _RunState
) -> None:
    """Write ``state.pt`` atomically (a temporary name, then a rename)."""
    state = {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "epoch": run.epoch,
        "best": run.best,
        "best_epoch": run.best_epoch,
        "phase_step": run.phase_step,
        "phase": run.phase,
        "torch_rng": torch.get_rng_state(),
    }
    tmp = path.with_suffix(".pt.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


WARM_START_FILE = "warm_start.json"
#: What a run writes before its first epoch (the TensorBoard folder too, while it starts).
_START_FILES = ("train_config.json", WARM_START_FILE)


def _never_checkpointed(out: Path, config: TrainConfig) -> bool:
    """``out`` holds only the start of this very run: its config, no checkpoint, no log."""
    recorded = out / "train_config.json"
    if not out.is_dir() or not recorded.is_file() or (out / _STATE_FILE).exists():
        return False
    if {p.name for p in out.iterdir()} - {*_START_FILES, "tensorboard"}:
        return False
    try:
        return json.loads(recorded.read_text()) == config.to_dict()
    except ValueError:
        return False


"""Written next to ``train_config.json`` by a warm-started run: each source's path, the SHA-256
of its weights and its own provenance (schedule, data recipe, earlier warm starts)."""

_PROVENANCE_KEYS = (
    "schedule",
    "train_config",
    "epoch",
    "training_wall_s",
    "wall_s",
    "data_recipe",
    "warm_start_from",
)


def _source_provenance(path: str, info: Any) -> dict[str, Any]:
    from scalenet_sim.checkpoint import CONFIG_FILE

    # load_checkpoint verified the weights against this recorded digest
    digest = json.loads((info.path / CONFIG_FILE).read_text())["weights_sha256"]
    metadata = info.metadata or {}
    return {
        "path": str(path),
        "weights_sha256": digest,
        **{k: metadata[k] for k in _PROVENANCE_KEYS if k in metadata},
    }


def _to(batch: Batch, device: torch.device) -> Batch:
    if device.type == "cpu":
        return batch
    return Batch(
        batch.scene.to(device),
        batch.future.to(device),
        batch.future_valid.to(device),
        batch.maneuver.to(device),
        batch.n_vehicles.to(device),
    )


def _append_csv(path: Path, row: dict[str, Any]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


def _bar(total: int, description: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=description, disable=not enabled, dynamic_ncols=True, leave=False)
