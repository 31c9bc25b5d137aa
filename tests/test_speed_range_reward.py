"""The speed-band lever of the RL ablation: ``TrainAgentConfig.reward_speed_range``."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import pytest

from agents.rl import SHIPPED_AGENTS, SpeedRangeReward, TrainAgentConfig, training_envs
from envs.highway import meta_action_indexes, reward_with_speed_range
from scalenet_sim.cli import build_parser

TINY = {"duration": 4, "vehicles_count": (4, 6), "vehicles_density": (1.0, 1.5)}


def _env(config: TrainAgentConfig, speed_range: list[float] | None = None) -> gym.Env:
    kwargs = config.env_kwargs()
    if speed_range is not None:
        kwargs["config"] = {**kwargs["config"], "reward_speed_range": speed_range}
    return gym.make(config.env_id, **kwargs)


def _rewards(env: gym.Env, actions: list[int]) -> tuple[list[float], list[float]]:
    """Each step's reward and the ego's forward speed after it (same seed every time)."""
    env.reset(seed=3)
    rewards, speeds = [], []
    for action in actions:
        _, reward, terminated, truncated, _ = env.step(action)
        ego = env.unwrapped.vehicle
        rewards.append(float(reward))
        speeds.append(float(ego.speed * math.cos(ego.heading)))
        if terminated or truncated:
            break
    return rewards, speeds


def test_the_wrapper_gives_exactly_the_env_own_reward_under_the_other_band() -> None:
    config = TrainAgentConfig(algo="dqn", obs="kinematics", n_envs=1, **TINY)
    slower = meta_action_indexes(_env(config))["SLOWER"]
    actions = [slower] * 8
    native, speeds = _rewards(_env(config, [10.0, 30.0]), actions)
    wrapped, _ = _rewards(SpeedRangeReward(_env(config), (10.0, 30.0)), actions)
    plain, _ = _rewards(_env(config), actions)
    assert len(native) >= 3 and wrapped == pytest.approx(native, abs=1e-12)
    # braking took the ego below 20 m/s, where the default band pays nothing for speed and the
    # wider one still does: the lever changes the reward exactly there
    slow = [i for i, v in enumerate(speeds) if 10.0 < v < 20.0]
    assert slow, f"the ego never drove between 10 and 20 m/s: {speeds}"
    assert all(wrapped[i] > plain[i] for i in slow)
    # the env's own band through the wrapper is the env's own reward, and its config is kept
    same, _ = _rewards(SpeedRangeReward(_env(config), (20.0, 30.0)), actions)
    assert same == pytest.approx(plain, abs=1e-12)
    env = SpeedRangeReward(_env(config), (10.0, 30.0))
    env.reset(seed=0)
    env.step(slower)
    assert list(env.unwrapped.config["reward_speed_range"]) == [20, 30]


def test_only_the_training_envs_wear_it_and_the_monitor_logs_the_raw_reward() -> None:
    config = TrainAgentConfig(
        algo="dqn", obs="graph", n_envs=1, reward_speed_range=(10, 30), **TINY
    )
    venv, eval_env = training_envs(config, vec_env="dummy")
    try:
        outer = venv.envs[0]
        assert isinstance(outer, SpeedRangeReward) and outer.speed_range == (10.0, 30.0)
        assert not isinstance(eval_env, SpeedRangeReward)
        assert outer.env.__class__.__name__ == "Monitor"
        shaped, raw = 0.0, None
        outer.reset(seed=1)
        for _ in range(20):
            _, reward, terminated, truncated, info = outer.step(0)
            shaped += reward
            if terminated or truncated:
                raw = info["episode"]["r"]
                break
        # the wider band never pays less: (v − 10) / 20 ≥ (v − 20) / 10 up to 30 m/s
        assert raw is not None and raw <= shaped + 1e-9
    finally:
        venv.close()
        eval_env.close()
    plain, plain_eval = training_envs(
        TrainAgentConfig(obs="graph", n_envs=1, **TINY), vec_env="dummy"
    )
    assert not isinstance(plain.envs[0], SpeedRangeReward)
    plain.close()
    plain_eval.close()


def test_a_bad_band_is_refused_with_what_was_expected() -> None:
    for bad in ((30, 10), (20, 20), (float("nan"), 30), (10,), "10,30", (True, 30), (10, 20, 30)):
        with pytest.raises(ValueError, match="reward speed range"):
            TrainAgentConfig(reward_speed_range=bad)
    assert TrainAgentConfig(reward_speed_range=[10, 30]).reward_speed_range == (10.0, 30.0)
    with pytest.raises(ValueError, match="a single value V means V,V"):
        TrainAgentConfig(reward_speed_range=(20, 20))
    assert TrainAgentConfig().reward_speed_range is None
    with pytest.raises(KeyError, match="no reward_speed_range"):
        reward_with_speed_range(type("Bare", (), {"config": {}})(), (10, 30), 0)
    with pytest.raises(ValueError, match="no reward_speed_range in its config"):
        SpeedRangeReward(gym.make("CartPole-v1"), (10, 30))
    args = build_parser().parse_args(["train-agent", "--out", "o", "--reward-speed-range", "10,30"])
    assert args.reward_speed_range == (10.0, 30.0)


def test_a_recipe_written_before_the_field_trained_on_the_env_own_band() -> None:
    recorded = json.loads((SHIPPED_AGENTS / "dqn-pred-50k" / "config.json").read_text())
    assert "reward_speed_range" not in recorded["config"]
    assert TrainAgentConfig.from_dict(recorded["config"]).reward_speed_range is None
    # and a new one round-trips through its JSON record
    config = TrainAgentConfig(reward_speed_range=(10, 30))
    from dataclasses import asdict

    again = TrainAgentConfig.from_dict(json.loads(json.dumps(asdict(config))))
    assert again.reward_speed_range == (10.0, 30.0)


def test_the_speed_band_agents_are_the_discount_recipe_plus_the_band() -> None:
    from agents.rl_config import RL_AGENTS, SPEED_BAND, rl_agent_config

    assert SPEED_BAND == (10.0, 30.0)
    for kind in ("dqn-kinematics", "dqn-graph", "dqn-pred"):
        assert RL_AGENTS[f"{kind}-50k-g95r10"] == {
            **RL_AGENTS[f"{kind}-50k-g95"],
            "reward_speed_range": SPEED_BAND,
        }
        config = rl_agent_config(f"{kind}-50k-g95r10")
        assert config.gamma == 0.95 and config.reward_speed_range == SPEED_BAND
        assert rl_agent_config(f"{kind}-50k-g95").reward_speed_range is None


def test_the_collision_penalty_is_added_on_top_of_the_band() -> None:
    from agents.rl import CollisionPenalty

    config = TrainAgentConfig(
        algo="dqn",
        obs="kinematics",
        n_envs=1,
        reward_speed_range=(10, 30),
        collision_penalty=12.0,
        **TINY,
    )
    venv, eval_env = training_envs(config, vec_env="dummy")
    try:
        outer = venv.envs[0]
        assert isinstance(outer, CollisionPenalty) and isinstance(outer.env, SpeedRangeReward)
        base = outer.unwrapped
        outer.reset(seed=2)
        _, reward, *_ = outer.step(0)  # no crash: the band's reward alone
        assert not base.vehicle.crashed
        assert reward == pytest.approx(reward_with_speed_range(base, (10, 30), 0))
        base.vehicle.crashed = True  # the next step is a crash step
        _, reward, terminated, _, info = outer.step(0)
        assert info["crashed"] and terminated
        assert reward == pytest.approx(reward_with_speed_range(base, (10, 30), 0) - 12.0)
    finally:
        venv.close()
        eval_env.close()
