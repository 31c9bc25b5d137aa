"""The training road and reach: ``TrainAgentConfig.lanes_count`` and ``graph_radius`` (issue 16)."""

from __future__ import annotations

import json
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents.extractors import NearestAheadExtractor
from agents.rl import SHIPPED_AGENTS, TrainAgentConfig
from agents.rl_config import (
    describe_policy_kwargs,
    policy_kwargs,
    rl_agent_config,
    run_policy_kwargs,
    training_lanes,
)
from envs import spec
from scalenet_sim.cli import build_parser

TINY = {"duration": 3, "vehicles_count": (4, 6), "vehicles_density": (1.0, 1.5)}


def test_the_training_road_has_the_lanes_asked_for() -> None:
    default = TrainAgentConfig(algo="dqn", obs="kinematics", **TINY)
    assert "lanes_count" not in default.env_kwargs()["config"]
    assert training_lanes(default) == 3  # highway-interactive-fast-v0: highway-fast-v0's road
    four = TrainAgentConfig(algo="dqn", obs="kinematics", lanes_count=4, **TINY)
    assert four.env_kwargs()["config"]["lanes_count"] == 4 and training_lanes(four) == 4
    env = gym.make(four.env_id, **four.env_kwargs())
    try:
        env.reset(seed=0)
        lanes = {round(v.lane_index[2]) for v in env.unwrapped.road.vehicles}
        assert len(env.unwrapped.road.network.lanes_list()) == 4
        assert lanes <= {0, 1, 2, 3}
    finally:
        env.close()
    study = TrainAgentConfig(
        algo="dqn", obs="kinematics", env_id="scalenet_sim/highway-interactive-v0"
    )
    assert training_lanes(study) == 4  # highway-v0's own road


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "4"])
def test_a_lane_count_that_is_not_a_positive_integer_is_refused(bad) -> None:
    with pytest.raises(ValueError, match="lanes_count must be a positive integer or None"):
        TrainAgentConfig(algo="dqn", obs="kinematics", lanes_count=bad)
    with pytest.raises(ValueError, match="lanes must be a positive integer"):
        NearestAheadExtractor(_space(), scaling="kinematics", lanes=bad)


def _space() -> gym.spaces.Dict:
    return spec.ObservationSpec(6, 8, 8, 50.0).space(gym.spaces.Box(-1, 1, (5, 5), np.float32))


def test_the_kinematics_scaling_follows_the_road_and_old_recipes_read_the_same() -> None:
    rows = policy_kwargs("graph", nearest_ahead=4, nearest_ahead_scaling="kinematics", lanes=4)
    assert rows["features_extractor_kwargs"]["lanes"] == 4
    three = policy_kwargs("graph", nearest_ahead=4, nearest_ahead_scaling="kinematics")
    assert "lanes" not in three["features_extractor_kwargs"]  # highway-fast's 3: not stated
    assert (
        "lanes" not in policy_kwargs("graph", nearest_ahead=4, lanes=4)["features_extractor_kwargs"]
    )
    config = TrainAgentConfig(
        algo="dqn", obs="graph", nearest_ahead=4, nearest_ahead_scaling="kinematics", lanes_count=4
    )
    assert run_policy_kwargs(config)["features_extractor_kwargs"]["lanes"] == 4
    # the scaling diagnostic's recipe, recorded before the field, reads the same
    recorded = json.loads((SHIPPED_AGENTS / "dqn-graph-50k-g95nk" / "config.json").read_text())
    old = TrainAgentConfig.from_dict(recorded["config"])
    assert old.lanes_count is None
    assert recorded["policy_kwargs"] == json.loads(json.dumps(describe_policy_kwargs(old)))
    assert rl_agent_config("dqn-graph-50k-g95nk").lanes_count is None
    args = build_parser().parse_args(["train-agent", "--out", "o", "--lanes-count", "4"])
    assert args.lanes_count == 4


def test_on_four_lanes_the_kinematics_rows_are_kinematics_own() -> None:
    """With ``lanes_count`` 4 the rows' y column is Kinematics' on the 4-lane road (y / 16 m)."""
    config = TrainAgentConfig(
        algo="dqn",
        obs="graph",
        nearest_ahead=4,
        nearest_ahead_scaling="kinematics",
        lanes_count=4,
        vehicles_count=(30, 30),
        vehicles_density=(2.0, 2.0),
    )
    kwargs = {**config.env_kwargs(), "inner_observation": True, "predictor": "cv"}
    env = gym.make(config.env_id, **kwargs)
    obs, _ = env.reset(seed=5)
    inner = env.unwrapped.observation_type
    assert inner.features_range["y"][1] == 16.0
    extractor = NearestAheadExtractor(
        env.observation_space, vehicles=inner.vehicles_count - 1, scaling="kinematics", lanes=4
    )
    compared = beside = 0
    for step in range(24):
        table = extractor({k: torch.as_tensor(v)[None] for k, v in obs.items()})
        table = table.reshape(inner.vehicles_count, -1)[:, :5].numpy()
        kin = obs[spec.INNER]
        np.testing.assert_allclose(table[0], kin[0], atol=1e-4)
        for ours, theirs in zip(table[1:], kin[1:], strict=True):
            if not theirs[0] or abs(theirs[1] * inner.features_range["x"][1]) > 45.0:
                break
            np.testing.assert_allclose(ours, theirs, atol=1e-4)
            compared += 1
            beside += abs(theirs[2]) > 0.2  # a lane or more over: where y / 12 would differ
        obs, _, terminated, truncated, _ = env.step(0 if step % 4 == 1 else 1)
        if terminated or truncated:
            break
    env.close()
    assert compared >= 12 and beside >= 3


def test_the_graph_radius_reaches_the_training_env_and_is_refused_where_it_means_nothing() -> None:
    config = TrainAgentConfig(algo="dqn", obs="graph", graph_radius=200, **TINY)
    assert config.env_kwargs()["radius"] == 200.0
    env = gym.make(config.env_id, **config.env_kwargs())
    try:
        assert env.get_wrapper_attr("radius") == 200.0
    finally:
        env.close()
    assert "radius" not in TrainAgentConfig(algo="dqn", obs="graph").env_kwargs()
    with pytest.raises(ValueError, match="graph_radius is the graph kinds' sensing radius"):
        TrainAgentConfig(algo="dqn", obs="kinematics", graph_radius=200)
    for bad in (0, -5.0, float("inf"), True, "200"):
        with pytest.raises(ValueError, match="graph_radius must be a"):
            TrainAgentConfig(algo="dqn", obs="graph", graph_radius=bad)
    reach = rl_agent_config("dqn-graph-50k-g95nk200")
    assert reach.graph_radius == 200.0 and reach.nearest_ahead_scaling == "kinematics"
    assert rl_agent_config("dqn-graph-50k-g95nk").graph_radius is None
    args = build_parser().parse_args(["train-agent", "--out", "o", "--graph-radius", "200"])
    assert args.graph_radius == 200.0


def test_an_agent_trained_on_a_wider_graph_refuses_an_env_that_senses_less() -> None:
    from agents.rl import load_shipped

    agent = load_shipped("dqn-graph-50k-g95nk")
    env = gym.make("scalenet_sim/highway-interactive-v0", predictor="cv")
    try:
        agent.attach(env)  # trained at the wrapper's 50 m, and this env senses 50 m
        agent.run_config = replace(agent.run_config, graph_radius=200.0)
        with pytest.raises(ValueError, match="this env senses 50 m: give the sweep radius = 200"):
            agent.attach(env)
    finally:
        env.close()


def test_at_200_m_the_rows_are_kinematics_rows_at_every_distance() -> None:
    """The reach diagnostic's premise: with ``graph_radius`` 200 the rows hold every vehicle
    Kinematics lists, in its order and with its numbers, however far (no 45 m cut-off)."""
    config = rl_agent_config("dqn-graph-50k-g95nk200")
    config = replace(config, vehicles_count=(10, 10), vehicles_density=(0.5, 0.5))
    kwargs = {**config.env_kwargs(), "inner_observation": True, "predictor": "cv"}
    env = gym.make(config.env_id, **kwargs)
    obs, _ = env.reset(seed=2)
    inner = env.unwrapped.observation_type
    extractor = NearestAheadExtractor(
        env.observation_space, vehicles=inner.vehicles_count - 1, scaling="kinematics"
    )
    compared = far = 0
    for step in range(16):
        table = extractor({k: torch.as_tensor(v)[None] for k, v in obs.items()})
        table = table.reshape(inner.vehicles_count, -1)[:, :5].numpy()
        np.testing.assert_allclose(table, obs[spec.INNER], atol=1e-4)  # every row, empty ones too
        listed = obs[spec.INNER][1:]
        compared += int(listed[:, 0].sum())
        far += int(((np.abs(listed[:, 1]) * 200.0 > 50.0) & (listed[:, 0] > 0)).sum())
        obs, _, terminated, truncated, _ = env.step(0 if step % 5 == 2 else 1)
        if terminated or truncated:
            break
    env.close()
    assert compared >= 20 and far >= 5  # vehicles past the 50 m the study's graph senses
