"""benchmarks/egcn_probe.py: its quantities, its R² and its smoothing measure."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def probe():
    sys.path.insert(0, str(BENCHMARKS))  # its sibling imports, as when run as a script
    try:
        spec = importlib.util.spec_from_file_location("egcn_probe", BENCHMARKS / "egcn_probe.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(BENCHMARKS))
    return module


def test_leader_and_follower_quantities_come_from_the_own_lane_slots(probe) -> None:
    t = 8
    positions = [(-30.0, 0.0), (0.0, 0.0), (20.0, 0.0), (-12.0, 0.0), (10.0, 4.0)]
    speeds = [25.0, 24.0, 20.0, 27.0, 30.0]
    states = torch.zeros(1, t, len(positions), 5, dtype=torch.float64)
    for j, ((x, y), v) in enumerate(zip(positions, speeds, strict=True)):
        states[0, :, j, 0], states[0, :, j, 1], states[0, :, j, 2] = x, y, v
    valid = torch.ones(1, t, len(positions), dtype=torch.bool)
    features = probe.neighbour_features(states, valid, torch.tensor([0, 0]), torch.tensor([1, 2]))
    near = probe.neighbour_targets(features)
    assert set(near) == set(probe.QUANTITIES)
    present, value = near["leader_dx"]
    assert present.tolist() == [True, False] and value[0] == pytest.approx(20.0)
    assert near["leader_dvx"][1][0] == pytest.approx(-4.0)  # the leader is 4 m/s slower
    present, value = near["follower_dx"]
    assert present.tolist() == [True, True] and value.tolist() == pytest.approx([-12.0, -20.0])
    assert near["follower_dvx"][1].tolist() == pytest.approx([3.0, 4.0])  # 27 - 24, 24 - 20


def test_r2_is_high_for_a_readable_quantity_and_near_zero_for_noise(probe) -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3000, 4))
    part = rng.integers(0, 5, 3000).clip(2, 4) - 2  # 60 / 20 / 20
    readable = np.tanh(x[:, 0]) * 3 + x[:, 1] ** 2
    assert probe.fit_r2(x, readable, part, seed=0, epochs=40) > 0.95
    noise = rng.normal(size=3000)
    assert abs(probe.fit_r2(x, noise, part, seed=0, epochs=40)) < 0.05


def test_within_scene_share_is_zero_for_smoothed_scenes_and_one_for_shared_means(probe) -> None:
    rng = np.random.default_rng(1)
    scene = np.repeat(np.arange(50), 4)
    smoothed = np.repeat(rng.normal(size=(50, 3)), 4, axis=0)  # every target alike in a scene
    assert probe.within_scene_share(smoothed, scene) == 0.0
    spread = rng.normal(size=(200, 3))
    spread -= np.repeat(spread.reshape(50, 4, 3).mean(1), 4, axis=0)  # scenes alike on average
    assert probe.within_scene_share(spread, scene) == pytest.approx(1.0)
    half = np.c_[np.repeat(np.tile([-1.0, 1.0], 25), 4), np.tile([-1.0, 1.0, -1.0, 1.0], 50)]
    half = half[:, :1] + half[:, 1:]  # between- and within-scene variance 1 each
    assert probe.within_scene_share(half, scene) == pytest.approx(0.5)


def test_both_models_embeddings_line_up_with_the_targets(probe, rng) -> None:
    from scalenet_sim.models import CSLSTM, ScaleNet
    from tests.test_models import _tensors, highway_scene

    scene = _tensors([highway_scene(rng, 6), highway_scene(rng, 4)])
    full = scene.target & scene.valid.all(1)
    for model in (ScaleNet().eval(), CSLSTM().eval()):
        with torch.no_grad():
            out = probe.embeddings(model, scene, full)
        m = int(full.sum())
        assert all(len(v) == m for v in out.values())
        expected = {"own", "H1", "H2", "H3"} if isinstance(model, ScaleNet) else {"own", "social"}
        assert set(out) == expected
        b, v = torch.nonzero(full, as_tuple=True)
        torch.testing.assert_close(out["own"][0, :2], scene.nodes[b[0], -1, v[0], :2] * 0.1)


def test_checkpoint_arguments_are_name_equals_directory(probe) -> None:
    import argparse

    assert probe.named_checkpoint("paper=runs/x/best") == ("paper", Path("runs/x/best"))
    for bad in ("runs/x/best", "=runs/x", "paper="):
        with pytest.raises(argparse.ArgumentTypeError, match="expected NAME=DIR"):
            probe.named_checkpoint(bad)


def test_closing_speed_change_and_history_steps(probe) -> None:
    t = 8
    states = torch.zeros(1, t, 3, 5, dtype=torch.float64)
    states[0, :, 0, 0] = -30.0  # the ego
    states[0, :, 2, 0] = 20.0  # the target's leader, braking: 25 m/s until step 5, then 22
    states[0, :, 1, 2] = 24.0
    states[0, :, 2, 2] = torch.tensor([25.0] * 6 + [22.0] * 2)
    valid = torch.ones(1, t, 3, dtype=torch.bool)
    features = probe.neighbour_features(states, valid, torch.tensor([0]), torch.tensor([1]))
    near = probe.neighbour_targets(features)
    present, change = near["leader_dvx_change"]
    assert present.tolist() == [True] and change[0] == pytest.approx(-3.0)  # (22-24) - (25-24)
    assert probe.history_steps("-1,-3") == (-1, -3)
    for bad in ("", "-1,-1", "9", "last"):
        with pytest.raises(argparse.ArgumentTypeError, match="distinct history steps"):
            probe.history_steps(bad)
