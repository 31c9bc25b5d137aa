"""The leader lever of the RL ablation: ``TrainAgentConfig.leader_readout``."""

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


def _scene() -> tuple[gym.spaces.Dict, dict[str, torch.Tensor]]:
    """Four scenes of 6 slots: which one leads the ego is known by construction."""
    space = spec.ObservationSpec(6, 8, 8, 50.0).space(gym.spaces.Box(-1, 1, (5, 5), np.float32))
    space.seed(0)
    obs = {k: np.stack([space[k].sample() for _ in range(4)]) for k in space}
    nodes = np.zeros((4, 7, 5), np.float32)
    nodes[:, :, 2] = 25.0
    mask = np.ones((4, 7), np.int8)
    # scene 0: ahead in lane at 30 m (slot 3) and 12 m (slot 5); behind in lane; ahead next lane
    nodes[0, 1, :2] = (-8.0, 0.5)
    nodes[0, 2, :2] = (6.0, 4.0)
    nodes[0, 3, :2] = (30.0, -1.0)
    nodes[0, 4, :2] = (40.0, 0.0)
    nodes[0, 5, :2] = (12.0, 1.5)
    nodes[0, 6, :2] = (5.0, 0.0)
    mask[0, 6] = 0  # the nearest in lane is an empty slot: not a vehicle
    # scene 1: nobody in the ego's lane ahead
    nodes[1, 1:, :2] = [(-5.0, 0.0), (10.0, 4.0), (20.0, -4.0), (0.0, 3.0), (-30, 0), (9, 8)]
    # scene 2: no vehicle at all
    mask[2, 1:] = 0
    # scene 3: the leader is the first slot
    nodes[3, 1:, :2] = [(15.0, 0.0), (16.0, 0.2), (20.0, -4.0), (-2.0, 0.0), (50, 1), (9, 8)]
    obs[spec.NODES], obs[spec.NODE_MASK] = nodes, mask
    return space, {k: torch.as_tensor(v) for k, v in obs.items()}


def test_the_leader_is_the_nearest_present_vehicle_ahead_in_the_ego_lane() -> None:
    _, obs = _scene()
    index, has = GraphPredictionExtractor.leader(obs)
    assert has.tolist() == [True, False, False, True]
    assert index[0].item() == 4 and index[3].item() == 0  # slots 5 and 1 (0-based among 1..M)


@pytest.mark.parametrize("use_predictions", [True, False])
def test_the_read_out_holds_the_leader_s_row_embedding_and_flag(use_predictions: bool) -> None:
    space, obs = _scene()
    torch.manual_seed(0)
    extractor = GraphPredictionExtractor(
        space, features_dim=16, use_predictions=use_predictions, leader_readout=True
    )
    plain = GraphPredictionExtractor(space, features_dim=16, use_predictions=use_predictions)
    hidden = extractor.self_weight.out_features
    width = extractor.input_width
    assert extractor.head[0].in_features == plain.head[0].in_features + width + hidden + 1
    seen: list[torch.Tensor] = []
    extractor.head.register_forward_hook(lambda _m, args, _out: seen.append(args[0]))
    extractor(obs)
    readout = seen[0][:, 3 * hidden :]
    inputs = extractor.slot_inputs(obs)
    torch.testing.assert_close(readout[0, :width], inputs[0, 5])
    torch.testing.assert_close(readout[3, :width], inputs[3, 1])
    assert readout[:, -1].tolist() == [1.0, 0.0, 0.0, 1.0]
    assert torch.count_nonzero(readout[1:3]) == 0  # no leader: zeros, flag 0
    assert torch.count_nonzero(readout[0, width:-1]) > 0  # the embedding is there
    # a vehicle moved behind the ego changes who leads, and so the features
    moved = dict(obs, **{spec.NODES: obs[spec.NODES].clone()})
    moved[spec.NODES][0, 5, 0] = -12.0
    assert GraphPredictionExtractor.leader(moved)[0][0].item() == 2
    assert not torch.allclose(extractor(moved)[0], extractor(obs)[0])


def test_it_stays_invariant_to_slot_order() -> None:
    space, obs = _scene()
    torch.manual_seed(1)
    extractor = GraphPredictionExtractor(
        space, features_dim=32, relative_velocity=True, leader_readout=True
    )
    features = extractor(obs)
    order = np.array([4, 2, 0, 3, 1, 5])
    slots = np.concatenate([[0], order + 1])
    permuted = dict(obs)
    for key in (spec.NODES, spec.NODE_MASK):
        permuted[key] = obs[key][:, slots]
    permuted[spec.EDGES] = obs[spec.EDGES][:, slots][:, :, slots]
    for key in (spec.PREDICTIONS, spec.PREDICTION_MASK):
        permuted[key] = obs[key][:, order]
    torch.testing.assert_close(extractor(permuted), features)


def test_the_policy_kwargs_name_it_only_when_on_and_old_recipes_read_the_same() -> None:
    for obs in ("graph", "graph+predictions"):
        assert "leader_readout" not in policy_kwargs(obs)["features_extractor_kwargs"]
        on = policy_kwargs(obs, leader_readout=True)["features_extractor_kwargs"]
        assert on["leader_readout"] is True
        config = TrainAgentConfig(obs=obs, relative_velocity=True, leader_readout=True)
        assert run_policy_kwargs(config) == policy_kwargs(
            obs, relative_velocity=True, leader_readout=True
        )
    for name in ("dqn-graph-50k-g95rv", "dqn-pred-50k-g95rv", "dqn-graph-50k-g95"):
        recorded = json.loads((SHIPPED_AGENTS / name / "config.json").read_text())
        config = TrainAgentConfig.from_dict(recorded["config"])
        assert config.leader_readout is False
        assert recorded["policy_kwargs"] == json.loads(json.dumps(describe_policy_kwargs(config)))


def test_it_is_refused_where_it_means_nothing_or_is_not_a_bool() -> None:
    with pytest.raises(ValueError, match="reads the vehicle ahead at a fixed row"):
        TrainAgentConfig(obs="kinematics", leader_readout=True)
    with pytest.raises(ValueError, match="leader_readout is a graph kinds' setting"):
        policy_kwargs("kinematics", leader_readout=True)
    with pytest.raises(ValueError, match="leader_readout must be True or False"):
        TrainAgentConfig(obs="graph", leader_readout=1)
    config = TrainAgentConfig(obs="graph", leader_readout=True)
    assert TrainAgentConfig.from_dict(json.loads(json.dumps(asdict(config)))).leader_readout
    args = build_parser().parse_args(["train-agent", "--out", "o", "--leader-readout"])
    assert args.leader_readout is True


def test_the_leader_agents_are_the_closing_speed_recipe_plus_the_read_out() -> None:
    for kind in ("dqn-graph", "dqn-pred"):
        assert RL_AGENTS[f"{kind}-50k-g95rl"] == {
            **RL_AGENTS[f"{kind}-50k-g95rv"],
            "leader_readout": True,
        }
        config = rl_agent_config(f"{kind}-50k-g95rl")
        assert config.gamma == 0.95 and config.relative_velocity and config.leader_readout
    assert "dqn-kinematics-50k-g95rl" not in RL_AGENTS


@pytest.mark.slow
def test_a_trained_agent_rebuilds_its_read_out_from_the_recipe(tmp_path) -> None:
    from agents.rl import SB3Agent, train_agent

    config = TrainAgentConfig(
        algo="dqn",
        obs="graph+predictions",
        predictor="cv",
        leader_readout=True,
        total_timesteps=64,
        n_envs=1,
        eval_freq=64,
        eval_episodes=1,
        **TINY,
    )
    path = train_agent(config, tmp_path / "run", progress=False, vec_env="dummy")
    recipe = json.loads((path / "config.json").read_text())
    assert recipe["policy_kwargs"]["features_extractor_kwargs"]["leader_readout"] is True
    agent = SB3Agent(path)
    extractor = agent.model.policy.q_net.features_extractor
    assert isinstance(extractor, GraphPredictionExtractor) and extractor.leader_readout
    env = gym.make(config.env_id, **config.env_kwargs())
    agent.attach(env)
    obs, info = env.reset(seed=4)
    assert env.action_space.contains(agent.act(obs, info))
    env.close()
