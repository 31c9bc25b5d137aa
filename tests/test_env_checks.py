"""Every registered id passes Gymnasium's and SB3's checkers; vector envs and SB3 policies work."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import scalenet_sim  # noqa: F401
from scalenet_sim.gym_ids import SCENARIO_IDS

pytestmark = pytest.mark.slow

IDS = [f"scalenet_sim/{i}" for i in SCENARIO_IDS] + ["scalenet_sim/highway-random-density-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers_pass(env_id: str) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(
        env_id,
        predictor="cv",
        config={"vehicles_count": 15} if "highway" in env_id or "exit" in env_id else None,
    )
    with warnings.catch_warnings():
        # The wrapped env's own Kinematics space is unbounded (it is passed through unchanged),
        # and SB3 notes that 3-D float boxes are not images: both are expected.
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)
    env.close()


def _make() -> gym.Env:
    return gym.make(
        "scalenet_sim:scalenet_sim/highway-fast-v0",
        predictor="cv",
        config={"vehicles_count": 10, "duration": 5},
    )


def test_async_vector_env() -> None:
    envs = gym.make_vec(
        "scalenet_sim/highway-fast-v0",
        num_envs=2,
        vectorization_mode="async",
        vector_kwargs={"context": "spawn"},
        predictor="cv",
        config={"vehicles_count": 10},
    )
    obs, _ = envs.reset(seed=0)
    assert obs["predictions"].shape == (2, 16, 8, 2)
    for _ in range(3):
        obs, *_ = envs.step(envs.action_space.sample())
    assert envs.single_observation_space.contains({k: v[0] for k, v in obs.items()})
    envs.close()


def test_sb3_subproc_spawn_and_multi_input_policy(tmp_path) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import SubprocVecEnv

    vec = SubprocVecEnv([_make, _make], start_method="spawn")
    model = PPO("MultiInputPolicy", vec, n_steps=16, batch_size=16, n_epochs=1, seed=0, verbose=0)
    model.learn(total_timesteps=32)
    obs = vec.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2,) and np.isin(action, np.arange(5)).all()
    vec.close()
