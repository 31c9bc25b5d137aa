"""The collision-cost lever of the RL ablation: ``TrainAgentConfig.collision_penalty``."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from agents.rl import SHIPPED_AGENTS, CollisionPenalty, TrainAgentConfig, training_envs
from agents.rl_config import COLLISION_PENALTY, RL_AGENTS, rl_agent_config

TINY = {"duration": 3, "vehicles_count": (4, 6), "vehicles_density": (1.0, 1.5)}


class _Scripted(gym.Env):
    """Reward 0.5 a step; the ego crashes on step ``crash_at`` (the episode ends there)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
    action_space = gym.spaces.Discrete(2)

    def __init__(self, crash_at: int) -> None:
        self.crash_at, self.t = crash_at, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        crashed = self.t == self.crash_at
        return np.zeros(1, np.float32), 0.5, crashed, self.t >= 5, {"crashed": crashed}


def test_the_penalty_is_paid_once_on_the_crash_step_and_the_monitor_logs_the_raw_reward() -> None:
    from stable_baselines3.common.monitor import Monitor

    env = CollisionPenalty(Monitor(_Scripted(crash_at=3)), 12.0)
    env.reset(seed=0)
    rewards, info = [], {}
    for _ in range(3):
        _, reward, terminated, _, info = env.step(0)
        rewards.append(reward)
    assert rewards == [0.5, 0.5, 0.5 - 12.0] and terminated
    assert info["episode"]["r"] == pytest.approx(1.5)  # highway-env's return, unshaped
    safe = CollisionPenalty(_Scripted(crash_at=99), 12.0)
    safe.reset(seed=0)
    assert [safe.step(0)[1] for _ in range(5)] == [0.5] * 5


def test_a_bad_penalty_is_refused_with_what_was_expected() -> None:
    for bad in (-1.0, float("nan"), float("inf"), "12", True):
        with pytest.raises(ValueError, match="collision_penalty must be a"):
            TrainAgentConfig(collision_penalty=bad)
    with pytest.raises(ValueError, match="penalty must be a finite number >= 0"):
        CollisionPenalty(_Scripted(1), -2.0)
    assert TrainAgentConfig(collision_penalty=3).collision_penalty == 3.0


def test_only_the_training_envs_wear_the_penalty() -> None:
    config = TrainAgentConfig(algo="dqn", obs="graph", n_envs=1, collision_penalty=12.0, **TINY)
    venv, eval_env = training_envs(config, vec_env="dummy")
    try:
        wrapped = venv.envs[0]
        assert isinstance(wrapped, CollisionPenalty) and wrapped.penalty == 12.0
        assert not isinstance(eval_env, CollisionPenalty)
    finally:
        venv.close()
        eval_env.close()
    plain, plain_eval = training_envs(
        TrainAgentConfig(obs="graph", n_envs=1, **TINY), vec_env="dummy"
    )
    assert not isinstance(plain.envs[0], CollisionPenalty)
    plain.close()
    plain_eval.close()


def test_the_c12_agents_differ_from_the_50k_ones_only_by_the_penalty() -> None:
    for kind in ("dqn-kinematics", "dqn-graph", "dqn-pred"):
        c12 = rl_agent_config(f"{kind}-50k-c12")
        base = rl_agent_config(f"{kind}-50k")
        assert c12.collision_penalty == COLLISION_PENALTY == 12.0
        assert RL_AGENTS[f"{kind}-50k-c12"] == {
            **RL_AGENTS[f"{kind}-50k"],
            "collision_penalty": 12.0,
        }
        assert base.collision_penalty == 0.0
    # a recipe written before the field existed trained without a penalty
    recorded = json.loads((SHIPPED_AGENTS / "dqn-pred-50k" / "config.json").read_text())
    assert "collision_penalty" not in recorded["config"]
    assert TrainAgentConfig.from_dict(recorded["config"]).collision_penalty == 0.0
