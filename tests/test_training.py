"""Training: the loss of eq. 10, balancing, a run that learns, resuming, and torchrun/gloo."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from scalenet_sim.checkpoint import load_checkpoint
from scalenet_sim.data import Rollout, save_rollout
from scalenet_sim.training import (
    WARM_START_FILE,
    TrainConfig,
    WindowDataset,
    collate,
    epoch_indices,
    evaluate,
    rmse_loss,
    train,
    warm_start,
)

ROOT = Path(__file__).resolve().parents[1]


def _synthetic_rollout(seed: int, n_frames: int = 24, n: int = 6) -> Rollout:
    """Vehicles that brake or accelerate smoothly (constant velocity is not exact)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) * 0.5
    accel = rng.uniform(-1.5, 1.5, n)
    speed0 = rng.uniform(15, 25, n)
    x = rng.uniform(-30, 30, n) + speed0 * t[:, None] + 0.5 * accel * t[:, None] ** 2
    states = np.zeros((n_frames, n, 5), dtype=np.float32)
    states[..., 0] = x
    states[..., 1] = rng.integers(0, 3, n) * 4.0
    states[..., 2] = speed0 + accel * t[:, None]
    lane = np.broadcast_to((states[0, :, 1] / 4).astype(np.int16), (n_frames, n)).copy()
    valid = np.ones((n_frames, n), dtype=bool)
    return Rollout(states, valid, lane, np.zeros_like(valid), t, seed=seed)


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data")
    for seed in range(6):
        split = "train" if seed < 4 else "val"
        save_rollout(_synthetic_rollout(seed), root / "rollouts" / split / f"{seed:07d}.npz")
    return root


def test_loss_is_eq10_by_hand() -> None:
    states = np.zeros((16, 3, 5))
    states[:, 1, 0] = 10.0
    states[:, 2, 0] = 20.0
    valid = np.ones((16, 3), bool)
    valid[12:, 2] = False  # vehicle 2 leaves after 2 future steps
    batch = collate([(states, valid, 0, 2)])
    predicted = batch.future.clone()
    predicted[0, 1, :, 0] += 1.0  # 1 m off at all 8 steps
    predicted[0, 2, :, 1] += 2.0  # 2 m off; only 4 of its steps are observed
    expected = np.sqrt((8 * 1.0 + 4 * 4.0) / 2)  # eq. 10: the denominator counts vehicles
    assert float(rmse_loss(predicted, batch)) == pytest.approx(expected)


def test_collate_gives_the_future_in_the_last_step_ego_frame() -> None:
    states = np.zeros((16, 2, 5))
    states[:, 0, 4] = np.pi / 2  # the ego faces world +y
    states[:, 1, :2] = [0.0, 10.0]
    states[8:, 1, 1] = 10.0 + np.arange(1, 9)
    batch = collate([(states, np.ones((16, 2), bool), 0, 2)])
    np.testing.assert_allclose(batch.future[0, 1, :, 0], 10.0 + np.arange(1, 9), atol=1e-5)
    np.testing.assert_allclose(batch.future[0, 1, :, 1], 0.0, atol=1e-5)
    assert not batch.future_valid[0, 0].any() and batch.future_valid[0, 1].all()


def test_balancing() -> None:
    labels = np.array([0] * 5 + [1] * 20 + [2] * 200)
    rng = np.random.default_rng(0)
    down = epoch_indices(labels, "downsample", None, rng)
    assert np.bincount(labels[down]).tolist() == [5, 5, 5]
    over = epoch_indices(labels, "oversample", 300, rng)
    assert len(over) == 300 and np.bincount(labels[over]).min() >= 99
    assert sorted(epoch_indices(labels, "none", None, rng).tolist()) == list(range(225))


@pytest.mark.parametrize("model", ["scalenet", "vlstm", "cslstm"])
def test_training_reduces_the_loss_and_keeps_the_best(model, dataset_dir, tmp_path) -> None:
    config = TrainConfig(
        data=str(dataset_dir),
        model=model,
        epochs=(3, 1),
        batch_size=16,
        balance="none",
        epoch_windows=128,
        model_config={"encoder_hidden": 32, "decoder_hidden": 32} if model != "cslstm" else {},
    )
    result = train(config, tmp_path / "run", progress=False)
    rows = list(csv.DictReader((tmp_path / "run" / "log.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4]
    assert [int(r["phase"]) for r in rows] == [1, 1, 1, 2]
    assert float(rows[-1]["train_loss"]) < float(rows[0]["train_loss"])
    best, info = load_checkpoint(tmp_path / "run" / "best")
    assert info.metadata["epoch"] == result["best_epoch"]
    assert info.metadata["val"]["rmse_all"] == pytest.approx(result["best_val_rmse"])
    val = WindowDataset(dataset_dir, "val")
    assert len(val) < config.max_val_windows  # so validation used every window
    assert evaluate(best, val, np.arange(len(val)))["rmse_all"] == pytest.approx(
        result["best_val_rmse"], rel=1e-4
    )
    assert any((tmp_path / "run" / "tensorboard").iterdir())
    with pytest.raises(FileExistsError, match="is not empty"):
        train(config, tmp_path / "run", progress=False)


def test_resume_continues_from_its_step(dataset_dir, tmp_path) -> None:
    common = dict(
        data=str(dataset_dir),
        model="vlstm",
        batch_size=16,
        balance="none",
        epoch_windows=64,
        model_config={"encoder_hidden": 16, "decoder_hidden": 16},
    )
    straight = train(TrainConfig(epochs=(2, 1), **common), tmp_path / "a", progress=False)
    first = TrainConfig(epochs=(2, 1), **common)
    # An interrupted run: stop after 2 epochs by training a copy whose state we then resume.
    partial = tmp_path / "b"
    train(TrainConfig(epochs=(2, 0), **common), partial, progress=False)
    recorded = json.loads((partial / "train_config.json").read_text())
    recorded["epochs"] = [2, 1]
    (partial / "train_config.json").write_text(json.dumps(recorded))
    resumed = train(first, partial, resume=True, progress=False)
    assert resumed["epochs_done"] == 3
    rows = list(csv.DictReader((partial / "log.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    a, _ = load_checkpoint(tmp_path / "a" / "last")
    b, _ = load_checkpoint(partial / "last")
    for key, tensor in a.state_dict().items():
        torch.testing.assert_close(b.state_dict()[key], tensor, msg=key)
    assert resumed["best_val_rmse"] == pytest.approx(straight["best_val_rmse"], rel=1e-5)


def test_warm_start_from_vlstm_makes_scalenet_predict_as_that_vlstm(dataset_dir, tmp_path) -> None:
    from scalenet_sim.models import build_model

    small = {"encoder_hidden": 16, "decoder_hidden": 16}
    torch.manual_seed(0)
    vlstm = build_model("vlstm", small).eval()
    scalenet = build_model("scalenet", small).eval()
    copied = warm_start(scalenet, vlstm)
    assert "encoder.weight_ih_l0" in copied and not any(n.startswith("egcn") for n in copied)
    ih = scalenet.encoder.weight_ih_l0
    assert ih.shape[1] == 5 + scalenet.config.gcn_features[-1]
    assert not ih[:, 5:].any()  # the EGCN features start with no say
    batch = collate([WindowDataset(dataset_dir, "val")[i] for i in range(8)])
    with torch.no_grad():
        torch.testing.assert_close(scalenet(batch.scene), vlstm(batch.scene))
    # Applied in order: the EGCN of a trained SCALE-Net, then everything V-LSTM has.
    other = build_model("scalenet", small).eval()
    combined = build_model("scalenet", small).eval()
    warm_start(combined, other)
    warm_start(combined, vlstm)
    torch.testing.assert_close(combined.egcn[0].w_gcn, other.egcn[0].w_gcn)
    torch.testing.assert_close(combined.decoder.weight_hh_l0, vlstm.decoder.weight_hh_l0)
    assert not combined.encoder.weight_ih_l0[:, 5:].any()
    smaller = build_model("vlstm", {"encoder_hidden": 8, "decoder_hidden": 8})
    before = {k: v.clone() for k, v in smaller.state_dict().items()}
    with pytest.raises(ValueError, match="shape"):
        warm_start(smaller, vlstm)
    for key, tensor in smaller.state_dict().items():  # a refused warm start changes nothing
        torch.testing.assert_close(tensor, before[key], msg=key)
    with pytest.raises(ValueError, match="cannot start from a vlstm"):
        warm_start(build_model("cslstm"), vlstm)
    with pytest.raises(ValueError, match="no parameter"):
        warm_start(torch.nn.Linear(2, 2), vlstm)
    # Through the training run: the warm start is where its first epoch starts from.
    from scalenet_sim.checkpoint import save_checkpoint

    save_checkpoint(vlstm, tmp_path / "vlstm")
    common = dict(data=str(dataset_dir), model="scalenet", batch_size=16, balance="none")
    config = TrainConfig(
        epochs=(0, 1),
        epoch_windows=16,
        model_config=small,
        init_from=str(tmp_path / "vlstm"),
        lr=(1e-3, 1e-9),
        **common,
    )
    train(config, tmp_path / "run", progress=False)
    provenance = json.loads((tmp_path / "run" / WARM_START_FILE).read_text())
    weights = (tmp_path / "vlstm" / "model.safetensors").read_bytes()
    assert provenance[0]["path"] == str(tmp_path / "vlstm")
    assert provenance[0]["weights_sha256"] == hashlib.sha256(weights).hexdigest()
    after, _ = load_checkpoint(tmp_path / "run" / "last")
    torch.testing.assert_close(
        after.decoder.weight_hh_l0, vlstm.decoder.weight_hh_l0, atol=1e-6, rtol=0
    )  # a learning rate of 1e-9 cannot move it by more
    absent = TrainConfig(init_from=str(tmp_path / "absent"), epochs=(0, 1), **common)
    with pytest.raises(FileNotFoundError, match=r"init_from .* does not exist"):
        train(absent, tmp_path / "never", progress=False)
    assert not (tmp_path / "never").exists()  # refused before anything was written
    cslstm_source = tmp_path / "cslstm"
    save_checkpoint(build_model("cslstm"), cslstm_source)
    mismatched = TrainConfig(init_from=str(cslstm_source), epochs=(0, 1), **common)
    with pytest.raises(ValueError, match=r"init_from .*cslstm: warm start: a scalenet cannot"):
        train(mismatched, tmp_path / "never", progress=False)
    assert not (tmp_path / "never").exists()


@pytest.mark.slow
def test_torchrun_two_processes_with_gloo(dataset_dir, tmp_path) -> None:
    script = tmp_path / "run.py"
    script.write_text(
        "import sys\n"
        "from scalenet_sim.training import TrainConfig, train\n"
        f"config = TrainConfig(data={str(dataset_dir)!r}, model='scalenet', epochs=(1, 1),\n"
        "    batch_size=8, balance='none', epoch_windows=64,\n"
        "    model_config={'encoder_hidden': 16, 'decoder_hidden': 16})\n"
        "print(train(config, sys.argv[1], progress=False))\n"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node=2",
            "--standalone",
            str(script),
            str(tmp_path / "out"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    rows = list(csv.DictReader((tmp_path / "out" / "log.csv").open()))
    assert len(rows) == 2  # rank 0 alone writes the log
    assert (tmp_path / "out" / "best" / "model.safetensors").exists()


def test_accuracy_report_scores_cv_exactly_on_constant_velocity(tmp_path) -> None:
    from scalenet_sim.accuracy import accuracy_report, plot_accuracy

    for seed in range(2):
        rollout = _synthetic_rollout(seed)
        states = rollout.states.copy()
        t = rollout.time[:, None]
        states[..., 2] = states[0, :, 2]  # constant speed: x = x0 + v t
        states[..., 0] = states[0, :, 0] + states[0, :, 2] * t
        save_rollout(
            Rollout(states, rollout.valid, rollout.lane, rollout.crashed, rollout.time),
            tmp_path / "rollouts" / "test" / f"{seed:07d}.npz",
        )
    from scalenet_sim.predictors import load_predictor

    untrained = load_predictor("vlstm", pretrained=False)
    report = accuracy_report(tmp_path, ["cv", untrained], split="test", baseline="vlstm")
    assert report["windows"] > 0
    cv = report["results"]["cv"]
    assert max(cv["rmse"].values()) < 1e-3
    assert report["results"]["vlstm"]["rmse"]["4s"] > 0.01  # untrained weights
    assert cv["improvement"]["4s"] > 0.9 and report["improvement_over"] == "vlstm"
    assert sum(v["vehicles"] for v in cv["by_n_vehicles"].values()) == cv["vehicles"]
    plot_accuracy(report, tmp_path / "fig7.png")
    assert (tmp_path / "fig7.png").stat().st_size > 0


def test_a_run_that_failed_before_its_first_checkpoint_can_be_rerun(
    dataset_dir, tmp_path, monkeypatch
) -> None:
    import scalenet_sim.training as training

    config = TrainConfig(
        data=str(dataset_dir),
        model="vlstm",
        batch_size=16,
        balance="none",
        epoch_windows=32,
        epochs=(1, 0),
        model_config={"encoder_hidden": 8, "decoder_hidden": 8},
    )
    # a bad --data fails before anything is written
    with pytest.raises(FileNotFoundError, match="no rollouts"):
        train(TrainConfig(**{**config.__dict__, "data": str(tmp_path / "none")}), tmp_path / "x")
    assert not (tmp_path / "x").exists()

    def crash(*args, **kwargs):
        raise RuntimeError("a crash in the first epoch")

    out = tmp_path / "run"
    with monkeypatch.context() as patch:
        patch.setattr(training, "epoch_indices", crash)
        with pytest.raises(RuntimeError, match="first epoch"):
            train(config, out, progress=False)
    assert (out / "train_config.json").exists() and not (out / "state.pt").exists()
    # the same command again (with or without --resume) starts the run afresh
    result = train(config, out, resume=True, progress=False)
    assert result["epochs_done"] == 1 and (out / "state.pt").exists()
    # a finished run still refuses a fresh start, and another config is still refused
    with pytest.raises(FileExistsError, match="not empty"):
        train(config, out, progress=False)
    other = tmp_path / "other"
    other.mkdir()
    (other / "train_config.json").write_text(json.dumps({"model": "cslstm"}))
    with pytest.raises(FileExistsError, match="not empty"):
        train(config, other, progress=False)
    afile = tmp_path / "afile"
    afile.write_text("mine")
    with pytest.raises(FileExistsError, match="is a file"):
        train(config, afile, progress=False)
    assert afile.read_text() == "mine"


def test_truncated_histories_mask_the_first_steps_and_keep_the_targets() -> None:
    from scalenet_sim.training import truncate_histories

    states = np.zeros((16, 6, 5))
    valid = np.ones((16, 6), bool)
    item = (states, valid, 2, 0)
    assert truncate_histories(item, 0.0, np.random.default_rng(0)) is item
    _, cut, ego, _ = truncate_histories(item, 1.0, np.random.default_rng(0))
    assert valid.all()  # the window itself is not changed
    assert cut[:, ego].all()  # never the ego
    observed = cut[:8].sum(0)
    others = [n for n in range(6) if n != ego]
    assert all(1 <= observed[n] <= 8 for n in others) and observed[others].min() < 8
    for n in others:  # a contiguous run that ends at the last history step
        assert cut[8 - observed[n] : 8, n].all() and not cut[: 8 - observed[n], n].any()
    assert cut[8:].all()  # the future stays observed: every vehicle is still a target
    rng = np.random.default_rng(1)
    kept = [truncate_histories(item, 0.5, rng)[1][:8].all(0) for _ in range(200)]
    share_cut = 1.0 - np.mean([k[others].mean() for k in kept])
    assert 0.3 < share_cut < 0.6  # about half are cut (≈ 7/16 end up shorter than 8 steps)


def test_training_with_truncated_histories_runs_and_is_recorded(dataset_dir, tmp_path) -> None:
    common = dict(
        data=str(dataset_dir),
        model="vlstm",
        batch_size=16,
        balance="none",
        epoch_windows=32,
        epochs=(1, 0),
        model_config={"encoder_hidden": 8, "decoder_hidden": 8},
    )
    full = train(TrainConfig(**common), tmp_path / "full", progress=False)
    cut = train(TrainConfig(**common, truncate_history=0.5), tmp_path / "cut", progress=False)
    assert full["best_val_rmse"] != cut["best_val_rmse"]  # the training inputs differ
    recorded = json.loads((tmp_path / "cut" / "train_config.json").read_text())
    assert recorded["truncate_history"] == 0.5
    with pytest.raises(ValueError, match=r"truncate_history must be in \[0, 1\]"):
        TrainConfig(**common, truncate_history=1.5)


def test_weighted_loss_is_a_weighted_mean_under_the_root() -> None:
    states = np.zeros((16, 2, 5))
    states[:, 1, 0] = 10.0
    valid = np.ones((16, 2), bool)
    batch = collate([(states, valid, 0, 2), (states, valid, 0, 2)])
    predicted = batch.future.clone()
    predicted[0, 1, :, 0] += 1.0  # scene 0: 1 m off at 8 steps → Σ dist² = 8
    predicted[1, 1, :, 0] += 3.0  # scene 1: 3 m off → Σ dist² = 72
    ones = torch.ones(2)
    assert float(rmse_loss(predicted, batch, ones)) == pytest.approx(
        float(rmse_loss(predicted, batch))
    )
    # one target vehicle per scene: sqrt((4·8 + 1·72) / (4·1 + 1·1))
    weighted = rmse_loss(predicted, batch, torch.tensor([4.0, 1.0]))
    assert float(weighted) == pytest.approx(np.sqrt((4 * 8 + 72) / 5))


@pytest.fixture(scope="module")
def populations_dir(tmp_path_factory) -> Path:
    """Rollouts 0, 1 recorded as default traffic, 2, 3 as aggressive, 4 with no record."""
    root = tmp_path_factory.mktemp("populations")
    for seed in range(6):
        rollout = _synthetic_rollout(seed)
        if seed < 4:
            population = "default" if seed < 2 else "aggressive"
            rollout.source["traffic"] = {"population": population}
        split = "train" if seed < 5 else "val"
        save_rollout(rollout, root / "rollouts" / split / f"{seed:07d}.npz")
    return root


def test_window_weights_follow_each_rollouts_population(populations_dir) -> None:
    windows = WindowDataset(populations_dir, "train")
    assert windows.rollout_population.tolist() == [
        "default",
        "default",
        "aggressive",
        "aggressive",
        "default",  # a rollout that records no population is highway-env's own traffic
    ]
    weights = windows.window_weights({"default": 4.0})
    expected = np.where(np.isin(windows.rollout_index, [2, 3]), 1.0, 4.0)
    np.testing.assert_array_equal(weights, expected)
    with pytest.raises(ValueError, match=r"\['agressive'\].*\['aggressive', 'default'\]"):
        windows.window_weights({"agressive": 0.5})


def test_training_with_population_weights_is_recorded_and_checked(
    populations_dir, tmp_path
) -> None:
    common = dict(
        data=str(populations_dir),
        model="vlstm",
        batch_size=16,
        balance="none",
        epoch_windows=32,
        epochs=(1, 0),
        model_config={"encoder_hidden": 8, "decoder_hidden": 8},
    )
    plain = train(TrainConfig(**common), tmp_path / "plain", progress=False)
    ones = train(
        TrainConfig(**common, population_weights={"default": 1.0}),
        tmp_path / "ones",
        progress=False,
    )
    assert ones["best_val_rmse"] == pytest.approx(plain["best_val_rmse"], rel=1e-5)
    weighted = train(
        TrainConfig(**common, population_weights={"default": 8.0, "aggressive": 0.25}),
        tmp_path / "weighted",
        progress=False,
    )
    assert weighted["best_val_rmse"] != pytest.approx(plain["best_val_rmse"], rel=1e-5)
    recorded = json.loads((tmp_path / "weighted" / "train_config.json").read_text())
    assert recorded["population_weights"] == {"default": 8.0, "aggressive": 0.25}
    # the best epoch is chosen by the validation RMSE weighted as the loss
    rows = list(csv.DictReader((tmp_path / "weighted" / "log.csv").open()))
    assert float(rows[0]["val_rmse_weighted"]) == pytest.approx(weighted["best_val_rmse"])
    assert "val_rmse_weighted" not in next(csv.DictReader((tmp_path / "plain" / "log.csv").open()))
    with pytest.raises(ValueError, match="population weights for"):
        train(
            TrainConfig(**common, population_weights={"congested": 2.0}),
            tmp_path / "misspelt",
            progress=False,
        )
    assert not (tmp_path / "misspelt").exists()  # refused before anything was written
    with pytest.raises(ValueError, match="population_weights must be positive finite"):
        TrainConfig(**common, population_weights={"default": -1.0})


def test_evaluate_weighs_windows_as_the_loss(populations_dir) -> None:
    windows = WindowDataset(populations_dir, "train")
    model, _ = load_checkpoint(ROOT / "scalenet_sim" / "checkpoints" / "vlstm")
    model.eval()
    indices = np.arange(0, len(windows), 3)
    plain = evaluate(model, windows, indices)
    ones = evaluate(model, windows, indices, weights=np.ones(len(indices)))
    assert ones["rmse_all_weighted"] == pytest.approx(plain["rmse_all"])
    # only the aggressive rollouts' windows count: their own RMSE
    aggressive = np.isin(windows.rollout_index[indices], [2, 3])
    only = evaluate(model, windows, indices, weights=aggressive.astype(float) + 1e-9)
    alone = evaluate(model, windows, indices[aggressive])
    assert only["rmse_all_weighted"] == pytest.approx(alone["rmse_all"], rel=1e-6)
    assert only["rmse_all_weighted"] != pytest.approx(plain["rmse_all"], rel=1e-3)
    with pytest.raises(ValueError, match="2 weights for"):
        evaluate(model, windows, indices, weights=[1.0, 1.0])


def test_dense_rmse_weighs_each_dense_scene_size_by_its_vehicles() -> None:
    import math

    from scalenet_sim.accuracy import dense_rmse

    values = {
        "by_n_vehicles": {
            "5": {"4s": 9.0, "1s": 9.0, "vehicles": 100},  # not dense: left out
            "8": {"4s": 1.0, "1s": 0.5, "vehicles": 30},
            "12": {"4s": 3.0, "1s": 1.0, "vehicles": 10},
            "20": {"4s": 7.0, "1s": 2.0, "vehicles": 0},  # no vehicles scored there
        }
    }
    assert dense_rmse(values) == pytest.approx(math.sqrt((30 * 1.0 + 10 * 9.0) / 40))
    assert dense_rmse(values, horizon="1s") == pytest.approx(math.sqrt((30 * 0.25 + 10) / 40))
    assert dense_rmse(values, min_vehicles=10) == pytest.approx(3.0)
    assert math.isnan(dense_rmse(values, min_vehicles=30))
