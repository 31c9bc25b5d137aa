"""Integration with the real highway-env: grid timing, a recorded scene's graph, and the demo."""

from __future__ import annotations

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np
import pytest

from envs.scene import check_grid_timing, record_scene
from scalenet_sim.cli import main
from scalenet_sim.demo import run_demo
from scalenet_sim.graph import build_scene_graph
from scalenet_sim.predictors import load_predictor

pytestmark = pytest.mark.slow


def _env(**config):
    base = {"simulation_frequency": 10, "policy_frequency": 2, "vehicles_count": 20, "duration": 60}
    return gym.make("highway-v0", config={**base, **config})


def test_default_timing_is_refused_with_the_reason() -> None:
    env = gym.make("highway-v0", config={"policy_frequency": 2})  # 15 Hz: 7/15 s steps
    with pytest.raises(ValueError, match=r"lasts 7/15 s = 0.4667 s.*even simulation_frequency"):
        check_grid_timing(env)


def test_recorded_scene_is_on_the_half_second_grid_and_builds_a_graph() -> None:
    env = _env()
    env.reset(seed=3)
    start = env.unwrapped.time
    states, valid, ego, vehicles = record_scene(env, steps=8)
    # Seven steps of exactly 0.5 s of simulated time.
    assert env.unwrapped.time - start == pytest.approx(3.5)
    assert states.shape == (8, len(vehicles), 5) and valid[:, ego].all()
    # Each recorded speed matches the displacement over 0.5 s within the IDM's acceleration.
    moving = valid[:-1] & valid[1:]
    displacement = np.linalg.norm(states[1:, :, :2] - states[:-1, :, :2], axis=-1)[moving]
    speed = np.linalg.norm(states[:-1, :, 2:4], axis=-1)[moving]
    assert np.median(np.abs(displacement - 0.5 * speed)) < 0.5
    graph = build_scene_graph(states, valid, ego=ego)
    assert np.isfinite(graph.edges_normalized).all()
    assert graph.nodes[-1, ego].tolist() == pytest.approx([0, 0, graph.nodes[-1, ego, 2], 0, 0])
    prediction = load_predictor("scalenet", pretrained=False).predict(states, valid, ego)
    assert not prediction.valid[ego] and np.isfinite(prediction.future).all()


def test_demo_scores_predictions_against_the_simulated_future() -> None:
    result = run_demo(predictors=("cv", "vlstm"), vehicles=30, density=1.5, seed=1)
    assert result.vehicles_in_graph >= 2 and result.predicted >= 1
    assert set(result.ade) == {"cv", "vlstm"}
    assert all(np.isfinite(v) and v >= 0 for v in (*result.ade.values(), *result.fde.values()))
    # CV is a sane baseline on IDM traffic over 4 s: metres, not tens of metres, on average.
    assert result.ade["cv"] < 10.0


def test_cli_demo_and_its_errors(capsys) -> None:
    assert main(["demo", "--predictors", "cv", "--vehicles", "15", "--seed", "2"]) == 0
    assert "ADE" in capsys.readouterr().out
    assert main(["demo", "--predictors", "nonsense"]) == 2
    assert "unknown predictor 'nonsense'" in capsys.readouterr().err
