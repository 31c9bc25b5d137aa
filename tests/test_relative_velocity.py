"""The closing-speed lever of the RL ablation: ``TrainAgentConfig.relative_velocity``."""

from __future__ import annotations

import json
from dataclasses import asdict

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents.extractors import GraphPredictionExtractor
from agents.rl import SHIPPED_AGENTS, TrainAgentConfig
from agents.rl_config import (
    RL_AGENTS,
    describe_policy_kwargs,
    policy_kwargs,
    rl_agent_config,
    run_policy_kwargs,
)
from envs import spec
from scalenet_sim.cli import build_parser

TINY = {"duration": 3, "vehicles_count": (4, 6), "vehicles_density": (1.0, 1.5)}


def _batch(use_predictions: bool, seed: int = 0) -> tuple[gym.spaces.Dict, dict]:
    """A batch of 3 sampled observations, some slots empty, the ego present."""
    space = spec.ObservationSpec(6, 8, 8, 50.0).space(gym.spaces.Box(-1, 1, (5, 5), np.float32))
    space.seed(seed)
    obs = {k: np.stack([space[k].sample() for _ in range(3)]) for k in space}
    mask = np.ones((3, 7), np.int8)
    mask[:, 5:] = 0
    obs[spec.NODE_MASK] = mask
    obs[spec.NODES] = np.random.default_rng(seed).normal(0, 10, (3, 7, 5)).astype(np.float32)
    return space, {k: torch.as_tensor(v) for k, v in obs.items()}


@pytest.mark.parametrize("use_predictions", [True, False])
def test_each_slot_reads_its_velocity_minus_the_ego_s(use_predictions: bool) -> None:
    space, obs = _batch(use_predictions)
    plain = GraphPredictionExtractor(space, use_predictions=use_predictions)
    extractor = GraphPredictionExtractor(
        space, use_predictions=use_predictions, relative_velocity=True
    )
    assert extractor.encoder[0].in_features == plain.encoder[0].in_features + 2
    inputs, before = extractor.slot_inputs(obs), plain.slot_inputs(obs)
    nodes, mask = obs[spec.NODES], obs[spec.NODE_MASK].float()[..., None]
    expected = (nodes[..., 2:4] - nodes[:, :1, 2:4]) / 30.0 * mask
    torch.testing.assert_close(inputs[..., 6:8], expected)
    assert torch.count_nonzero(inputs[:, 0, 6:8]) == 0  # the ego's own is zero
    assert torch.count_nonzero(inputs[:, 5:]) == 0  # empty slots stay blind
    # the other columns are the plain extractor's, in the same order
    torch.testing.assert_close(torch.cat([inputs[..., :6], inputs[..., 8:]], -1), before)
    # a velocity added to every vehicle, the ego's too, leaves the closing speeds alone
    shifted = dict(obs, **{spec.NODES: nodes + nodes.new_tensor([0, 0, 4.0, -1.5, 0])})
    torch.testing.assert_close(extractor.slot_inputs(shifted)[..., 6:8], inputs[..., 6:8])
    assert not torch.allclose(plain.slot_inputs(shifted), before)


def test_it_stays_invariant_to_slot_order() -> None:
    space, obs = _batch(True, seed=1)
    torch.manual_seed(0)
    extractor = GraphPredictionExtractor(space, features_dim=32, relative_velocity=True)
    features = extractor(obs)
    order = np.array([2, 0, 3, 1, 4, 5])  # slots 1..M, the empty ones last
    permuted = dict(obs)
    slots = np.concatenate([[0], order + 1])
    for key in (spec.NODES, spec.NODE_MASK):
        permuted[key] = obs[key][:, slots]
    permuted[spec.EDGES] = obs[spec.EDGES][:, slots][:, :, slots]
    for key in (spec.PREDICTIONS, spec.PREDICTION_MASK):
        permuted[key] = obs[key][:, order]
    torch.testing.assert_close(extractor(permuted), features)


def test_the_policy_kwargs_name_it_only_when_on() -> None:
    for obs in ("graph", "graph+predictions"):
        assert "relative_velocity" not in policy_kwargs(obs)["features_extractor_kwargs"]
        on = policy_kwargs(obs, relative_velocity=True)["features_extractor_kwargs"]
        assert on["relative_velocity"] is True
        config = TrainAgentConfig(obs=obs, relative_velocity=True)
        assert run_policy_kwargs(config) == policy_kwargs(obs, relative_velocity=True)
        assert describe_policy_kwargs(config)["features_extractor_class"] == (
            "GraphPredictionExtractor"
        )
    # the recipes recorded before the field read the same as they were written
    for name in ("dqn-graph-50k-g95", "dqn-pred-50k-g95", "dqn-kinematics-50k-g95"):
        recorded = json.loads((SHIPPED_AGENTS / name / "config.json").read_text())
        config = TrainAgentConfig.from_dict(recorded["config"])
        assert config.relative_velocity is False
        assert recorded["policy_kwargs"] == json.loads(json.dumps(describe_policy_kwargs(config)))


def test_it_is_refused_where_it_means_nothing_or_is_not_a_bool() -> None:
    with pytest.raises(ValueError, match="kinematics observation is relative to the ego"):
        TrainAgentConfig(obs="kinematics", relative_velocity=True)
    with pytest.raises(ValueError, match="graph kinds' setting"):
        policy_kwargs("kinematics", relative_velocity=True)
    with pytest.raises(ValueError, match="relative_velocity must be True or False"):
        TrainAgentConfig(obs="graph", relative_velocity="yes")
    config = TrainAgentConfig(obs="graph", relative_velocity=True)
    again = TrainAgentConfig.from_dict(json.loads(json.dumps(asdict(config))))
    assert again.relative_velocity is True
    args = build_parser().parse_args(["train-agent", "--out", "o", "--relative-velocity"])
    assert args.relative_velocity is True


def test_the_closing_speed_agents_are_the_discount_recipe_plus_the_input() -> None:
    for kind in ("dqn-graph", "dqn-pred"):
        assert RL_AGENTS[f"{kind}-50k-g95rv"] == {
            **RL_AGENTS[f"{kind}-50k-g95"],
            "relative_velocity": True,
        }
        config = rl_agent_config(f"{kind}-50k-g95rv")
        assert config.gamma == 0.95 and config.relative_velocity is True
    assert "dqn-kinematics-50k-g95rv" not in RL_AGENTS


@pytest.mark.slow
def test_a_trained_agent_rebuilds_its_extractor_from_the_recipe(tmp_path) -> None:
    from agents.rl import SB3Agent, train_agent

    config = TrainAgentConfig(
        algo="dqn",
        obs="graph",
        relative_velocity=True,
        total_timesteps=64,
        n_envs=1,
        eval_freq=64,
        eval_episodes=1,
        **TINY,
    )
    path = train_agent(config, tmp_path / "run", progress=False, vec_env="dummy")
    recipe = json.loads((path / "config.json").read_text())
    assert recipe["policy_kwargs"]["features_extractor_kwargs"]["relative_velocity"] is True
    agent = SB3Agent(path)
    extractor = agent.model.policy.q_net.features_extractor
    assert isinstance(extractor, GraphPredictionExtractor) and extractor.relative_velocity
    env = gym.make(config.env_id, **config.env_kwargs())
    agent.attach(env)
    obs, info = env.reset(seed=4)
    assert env.action_space.contains(agent.act(obs, info))
    env.close()
