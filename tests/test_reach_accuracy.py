"""benchmarks/reach_accuracy.py: the predictors' error by distance band, 50 m and 200 m scenes."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from scalenet_sim.data.rollout import Rollout, save_rollout

ROOT = Path(__file__).resolve().parents[1]
PATH = ROOT / "benchmarks" / "reach_accuracy.py"


@pytest.fixture(scope="module")
def reach_accuracy():
    sys.path.insert(0, str(PATH.parent))  # the script imports its sibling rl_speed
    try:
        spec = importlib.util.spec_from_file_location("reach_accuracy", PATH)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(PATH.parent))
    return module


def _spread_rollout(seed: int, n_frames: int = 20, n: int = 14) -> Rollout:
    """Vehicles spread over 360 m of a 4-lane road, braking or accelerating smoothly."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) * 0.5
    accel = rng.uniform(-1.5, 1.5, n)
    speed0 = rng.uniform(15, 25, n)
    x = np.linspace(-180, 180, n) + speed0 * t[:, None] + 0.5 * accel * t[:, None] ** 2
    states = np.zeros((n_frames, n, 5), dtype=np.float32)
    states[..., 0] = x
    states[..., 1] = rng.integers(0, 4, n) * 4.0
    states[..., 2] = speed0 + accel * t[:, None]
    lane = np.broadcast_to((states[0, :, 1] / 4).astype(np.int16), (n_frames, n)).copy()
    valid = np.ones((n_frames, n), dtype=bool)
    return Rollout(states, valid, lane, np.zeros_like(valid), t, seed=seed)


def test_bands_share_vehicles_and_a_graph_free_model_scores_the_same(
    reach_accuracy, tmp_path, monkeypatch
):
    data = tmp_path / "data"
    for seed in range(2):
        save_rollout(_spread_rollout(seed), data / "rollouts" / "test" / f"{seed:07d}.npz")
    out = tmp_path / "reach.json"
    argv = ["reach_accuracy.py", "--data", str(data), "--windows", "60", "--models", "vlstm"]
    monkeypatch.setattr(sys, "argv", [*argv, "--out", str(out)])
    reach_accuracy.main()
    report = json.loads(out.read_text())
    assert report["windows"] == 60
    counts = report["targets_per_band_at_4s"]
    assert all(counts[band] > 0 for band in ("0-50", "50-100", "100-200"))
    rmse = report["rmse"]
    assert set(rmse["vlstm@50"]) == {"0-50"}  # the 50 m scene has no farther vehicles
    # V-LSTM predicts each vehicle from its own history: the same vehicles get the same error
    # whichever scene they sit in, so the near band pairs the 50 m and 200 m scenes slot by slot
    for h in ("1s", "2s", "3s", "4s"):
        assert rmse["vlstm@50"]["0-50"][h] == pytest.approx(rmse["vlstm@200"]["0-50"][h], 1e-5)
        assert rmse["cv"]["0-50"][h] > 0
    assert report["vehicles_per_scene_mean"]["200"] > report["vehicles_per_scene_mean"]["50"]
    # nothing a user produced is overwritten
    with pytest.raises(SystemExit, match="exists"):
        reach_accuracy.main()


def test_remap_refuses_scenes_that_do_not_nest(reach_accuracy):
    states = np.zeros((16, 3, 5))
    states[:, :, 0] = np.array([0.0, 30.0, 120.0])
    far = [(states, np.ones((16, 3), bool), 0, 2)]
    near_ok = [(states[:, :2], np.ones((16, 2), bool), 0, 2)]
    errors = np.arange(2 * 8, dtype=float).reshape(1, 2, 8)
    mapped = reach_accuracy.remap_near(errors, near_ok, far, 3)
    np.testing.assert_array_equal(mapped[0, :2], errors[0])
    assert not mapped[0, 2].any()
    near_wrong = [(states[:, [0, 2]], np.ones((16, 2), bool), 0, 2)]
    with pytest.raises(RuntimeError, match="not the 200 m scene's near part"):
        reach_accuracy.remap_near(errors, near_wrong, far, 3)


def test_it_refuses_no_windows(reach_accuracy, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(
        sys, "argv", ["reach_accuracy.py", "--data", str(tmp_path), "--windows", "0"]
    )
    with pytest.raises(SystemExit):
        reach_accuracy.main()
    assert "--windows must be at least 1; got 0" in capsys.readouterr().err
