"""The wrapper takes its time grid from the predictor: checkpoints with T ≠ 8 work end to end."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import scalenet_sim  # noqa: F401  (registers the ids)
from envs.wrapper import ScaleNetObservation, find_wrapper
from scalenet_sim.checkpoint import save_checkpoint
from scalenet_sim.models import VLSTM, VLSTMConfig
from scalenet_sim.predictors import ConstantVelocityPredictor


def _small_checkpoint(directory, history_steps: int, future_steps: int = 8):
    """An untrained V-LSTM saved with ``save_checkpoint``: nothing is trained, only the shapes."""
    config = VLSTMConfig(
        history_steps=history_steps,
        future_steps=future_steps,
        encoder_hidden=16,
        decoder_hidden=16,
        mlp_hidden=(16,),
    )
    return save_checkpoint(VLSTM(config), directory)


@pytest.mark.parametrize(("history_steps", "future_steps"), [(5, 8), (10, 6)])
def test_a_checkpoint_with_another_history_length_runs_in_the_wrapper(
    tmp_path, history_steps, future_steps
) -> None:
    path = _small_checkpoint(tmp_path / f"t{history_steps}", history_steps, future_steps)
    env = gym.make("scalenet_sim/highway-v0", config={"vehicles_count": 10}, predictor=str(path))
    try:
        wrapper = find_wrapper(env)
        assert wrapper.history_steps == history_steps
        assert wrapper.scene_builder.history_steps == history_steps
        obs, _ = env.reset(seed=3)
        observations = [obs]
        for _ in range(history_steps + 2):  # past the first full history
            obs, _, terminated, truncated, _ = env.step(1)
            observations.append(obs)
            if terminated or truncated:
                break
        for obs in observations:
            assert env.observation_space.contains(obs)
            assert obs["history"].shape == (history_steps, wrapper.max_vehicles + 1, 5)
            assert obs["history_mask"].shape == (history_steps, wrapper.max_vehicles + 1)
            assert obs["predictions"].shape == (wrapper.max_vehicles, future_steps, 2)
            assert np.isfinite(obs["predictions"]).all()
        # After enough steps the full T-step history is observed for the ego.
        assert observations[-1]["history_mask"][:, 0].all()
        assert observations[-1]["prediction_mask"].any()
    finally:
        env.close()


def test_scene_builder_follows_the_predictor_grid(tmp_path) -> None:
    path = _small_checkpoint(tmp_path / "t5", 5)
    base = gym.make("highway-v0")
    base.unwrapped.configure({"simulation_frequency": 10, "vehicles_count": 10})
    base.unwrapped.define_spaces()
    wrapper = ScaleNetObservation(base, predictor=str(path))
    try:
        builder = wrapper.scene_builder
        # the scene builder is no predictor: it has the predictor's history grid (T, dt)
        assert (builder.history_steps, builder.dt) == (5, 0.5)
        assert (wrapper.history_steps, wrapper.future_steps, wrapper.dt) == (5, 8, 0.5)
        assert builder.radius == wrapper.radius
        assert wrapper.history.steps == 5
    finally:
        wrapper.close()


def test_constant_velocity_predictor_takes_a_grid() -> None:
    default = ConstantVelocityPredictor()
    assert (default.history_steps, default.future_steps, default.dt) == (8, 8, 0.5)
    cv = ConstantVelocityPredictor(history_steps=5, future_steps=3, dt=0.25)
    states = np.zeros((5, 2, 5))
    states[:, 1, 0] = 10.0 + np.arange(5) * 0.25 * 4.0  # 4 m/s along x
    states[:, 1, 2] = 4.0
    prediction = cv.predict(states, np.ones((5, 2), bool))
    np.testing.assert_allclose(prediction.future[1, :, 0], 14.0 + 0.25 * 4.0 * np.arange(1, 4))
    with pytest.raises(ValueError, match=r"history_steps must be an integer in \[1, 256\]"):
        ConstantVelocityPredictor(history_steps=0)
    with pytest.raises(ValueError, match=r"dt must be a number in \(0, 10\]"):
        ConstantVelocityPredictor(dt=float("inf"))
