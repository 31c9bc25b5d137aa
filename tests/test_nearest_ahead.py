"""The field-of-view lever of the RL ablation: ``TrainAgentConfig.nearest_ahead``."""

from __future__ import annotations

import json
from dataclasses import asdict

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents.extractors import KINEMATICS_RANGE, NearestAheadExtractor
from agents.rl import SHIPPED_AGENTS, TrainAgentConfig
from agents.rl_config import (
    NEAREST_AHEAD,
    RL_AGENTS,
    describe_policy_kwargs,
    policy_kwargs,
    rl_agent_config,
    run_policy_kwargs,
)
from envs import spec
from scalenet_sim.cli import build_parser

TINY = {"duration": 3, "vehicles_count": (4, 6), "vehicles_density": (1.0, 1.5)}
FUTURE = 8


def _scene() -> tuple[gym.spaces.Dict, dict[str, torch.Tensor]]:
    """Three scenes of 6 slots whose nearest vehicles ahead are known by construction."""
    space = spec.ObservationSpec(6, 8, FUTURE, 50.0).space(
        gym.spaces.Box(-1, 1, (5, 5), np.float32)
    )
    space.seed(0)
    obs = {k: np.stack([space[k].sample() for _ in range(3)]) for k in space}
    nodes = np.zeros((3, 7, 5), np.float32)
    nodes[:, 0, 2] = 25.0  # the ego at 25 m/s
    nodes[:, 1:, 2] = 20.0 + np.arange(6)
    mask = np.ones((3, 7), np.int8)
    # scene 0: slot 1 8 m behind (in view: < 10 m), slot 2 behind out of view, slot 6 an
    # empty slot nearer than all; in view by |x|: 5 (3 m), 1 (8 m), 3 (20 m), 4 (35 m)
    nodes[0, 1:, :2] = [(-8.0, 0.0), (-15.0, 4.0), (20.0, -4.0), (35.0, 0.0), (3.0, 4.0), (1, 0)]
    mask[0, 6] = 0
    # scene 1: two vehicles in view (slots 4, 2), the rest behind
    nodes[1, 1:, :2] = [(-30.0, 0.0), (12.0, 4.0), (-20.0, -4.0), (6.0, 0.0), (-40, 0), (-11, 4)]
    # scene 2: nobody
    mask[2, 1:] = 0
    obs[spec.NODES], obs[spec.NODE_MASK] = nodes, mask
    return space, {k: torch.as_tensor(v) for k, v in obs.items()}


def test_it_takes_kinematics_field_of_view_nearest_first() -> None:
    space, obs = _scene()
    index, has = NearestAheadExtractor(space, vehicles=4).nearest(obs)
    assert has.tolist() == [[True] * 4, [True, True, False, False], [False] * 4]
    assert index[0].tolist() == [4, 0, 2, 3]  # slots 5, 1, 3, 4 (0-based among 1..M)
    assert index[1, :2].tolist() == [3, 1]


@pytest.mark.parametrize("use_predictions", [True, False])
def test_its_rows_are_ego_relative_and_zero_where_nobody_is(use_predictions: bool) -> None:
    space, obs = _scene()
    extractor = NearestAheadExtractor(space, vehicles=4, use_predictions=use_predictions)
    width = 7 + (2 * FUTURE + 1 if use_predictions else 0)
    assert extractor.row_width == width and extractor.features_dim == 5 * width
    table = extractor(obs).reshape(3, 5, width)
    # the ego row: presence and its own velocity only
    torch.testing.assert_close(table[0, 0, :7], torch.tensor([1, 0, 0, 0, 0, 25 / 30, 0.0]))
    # the first row of scene 0 is slot 5: 3 m ahead, one lane left, 24 m/s
    expected = torch.tensor([1, 3 / 50, 4 / 10, -1 / 30, 0, 24 / 30, 0.0])
    torch.testing.assert_close(table[0, 1, :7], expected)
    assert torch.count_nonzero(table[1, 3:]) == 0 and torch.count_nonzero(table[2, 1:]) == 0
    if use_predictions:
        future = obs[spec.PREDICTIONS][0, 4].float()
        known = obs[spec.PREDICTION_MASK][0, 4].float()
        motion = ((future - obs[spec.NODES][0, 5, :2]) / 50).flatten() * known
        torch.testing.assert_close(table[0, 1, 7:-1], motion)
        assert table[0, 1, -1] == known
        assert torch.count_nonzero(table[:, 0, 7:]) == 0  # the ego has no prediction


def test_the_two_graph_kinds_differ_only_in_the_prediction_columns() -> None:
    space, obs = _scene()
    graph = NearestAheadExtractor(space, use_predictions=False)(obs).reshape(3, 5, 7)
    pred = NearestAheadExtractor(space, use_predictions=True)(obs).reshape(3, 5, -1)
    torch.testing.assert_close(pred[..., :7], graph)
    # and the predictions reach the features: another future, other features
    moved = dict(obs, **{spec.PREDICTIONS: obs[spec.PREDICTIONS] + 1.0})
    extractor = NearestAheadExtractor(space)
    changed = extractor(moved) != extractor(obs)
    assert changed.any() and not changed.reshape(3, 5, -1)[..., :7].any()


def test_it_is_invariant_to_slot_order() -> None:
    space, obs = _scene()
    extractor = NearestAheadExtractor(space)
    order = np.array([4, 2, 0, 3, 1, 5])
    slots = np.concatenate([[0], order + 1])
    permuted = dict(obs)
    for key in (spec.NODES, spec.NODE_MASK):
        permuted[key] = obs[key][:, slots]
    permuted[spec.EDGES] = obs[spec.EDGES][:, slots][:, :, slots]
    for key in (spec.PREDICTIONS, spec.PREDICTION_MASK):
        permuted[key] = obs[key][:, order]
    torch.testing.assert_close(extractor(permuted), extractor(obs))


def test_more_rows_than_slots_pad_with_nobody() -> None:
    space, obs = _scene()
    extractor = NearestAheadExtractor(space, vehicles=9)
    index, has = extractor.nearest(obs)
    assert index.shape == (3, 9) and has[0].tolist() == [True] * 4 + [False] * 5
    assert extractor(obs).shape == (3, 10 * extractor.row_width)


def test_the_policy_kwargs_select_it_with_the_kinematics_mlp() -> None:
    for obs in ("graph", "graph+predictions"):
        kwargs = policy_kwargs(obs, nearest_ahead=4)
        assert kwargs["features_extractor_class"] is NearestAheadExtractor
        assert kwargs["features_extractor_kwargs"] == {
            "vehicles": 4,
            "use_predictions": obs == "graph+predictions",
        }
        assert kwargs["net_arch"] == policy_kwargs("kinematics")["net_arch"]
        config = TrainAgentConfig(obs=obs, nearest_ahead=4)
        assert run_policy_kwargs(config) == kwargs
    # the recipes recorded before the field read the same
    for name in ("dqn-graph-50k-g95rv", "dqn-pred-50k-g95", "dqn-kinematics-50k-g95"):
        recorded = json.loads((SHIPPED_AGENTS / name / "config.json").read_text())
        config = TrainAgentConfig.from_dict(recorded["config"])
        assert config.nearest_ahead is None
        assert recorded["policy_kwargs"] == json.loads(json.dumps(describe_policy_kwargs(config)))


def test_it_is_refused_where_it_means_nothing() -> None:
    with pytest.raises(ValueError, match="kinematics agent reads highway-env's own rows"):
        TrainAgentConfig(obs="kinematics", nearest_ahead=4)
    with pytest.raises(ValueError, match="nearest_ahead is a graph kinds' setting"):
        policy_kwargs("kinematics", nearest_ahead=4)
    for bad in (0, -1, True, 2.5):
        with pytest.raises(ValueError, match="nearest_ahead must be a positive integer or None"):
            TrainAgentConfig(obs="graph", nearest_ahead=bad)
    for other in ("relative_velocity", "leader_readout"):
        with pytest.raises(ValueError, match=f"{other} is a setting of the graph extractor"):
            TrainAgentConfig(obs="graph", nearest_ahead=4, **{other: True})
    with pytest.raises(ValueError, match="vehicles must be a positive integer"):
        NearestAheadExtractor(_scene()[0], vehicles=0)
    with pytest.raises(ValueError, match="key 'nodes' is missing"):
        NearestAheadExtractor(gym.spaces.Dict({"observation": gym.spaces.Box(0, 1, (2,))}))
    config = TrainAgentConfig(obs="graph", nearest_ahead=3)
    assert TrainAgentConfig.from_dict(json.loads(json.dumps(asdict(config)))).nearest_ahead == 3
    args = build_parser().parse_args(["train-agent", "--out", "o", "--nearest-ahead", "4"])
    assert args.nearest_ahead == 4


def test_the_field_of_view_agents_are_the_g95_recipe_plus_the_rows() -> None:
    for kind in ("dqn-graph", "dqn-pred"):
        assert RL_AGENTS[f"{kind}-50k-g95n"] == {
            **RL_AGENTS[f"{kind}-50k-g95"],
            "nearest_ahead": NEAREST_AHEAD,
        }
        config = rl_agent_config(f"{kind}-50k-g95n")
        assert config.gamma == 0.95 and config.nearest_ahead == 4
        assert not config.relative_velocity and not config.leader_readout
    assert "dqn-kinematics-50k-g95n" not in RL_AGENTS


@pytest.mark.slow
def test_a_trained_agent_rebuilds_its_rows_from_the_recipe(tmp_path) -> None:
    from agents.rl import SB3Agent, train_agent

    config = TrainAgentConfig(
        algo="dqn",
        obs="graph+predictions",
        predictor="cv",
        nearest_ahead=4,
        total_timesteps=64,
        n_envs=1,
        eval_freq=64,
        eval_episodes=1,
        **TINY,
    )
    path = train_agent(config, tmp_path / "run", progress=False, vec_env="dummy")
    recipe = json.loads((path / "config.json").read_text())
    assert recipe["policy_kwargs"]["features_extractor_class"] == "NearestAheadExtractor"
    agent = SB3Agent(path)
    extractor = agent.model.policy.q_net.features_extractor
    assert isinstance(extractor, NearestAheadExtractor) and extractor.vehicles == 4
    env = gym.make(config.env_id, **config.env_kwargs())
    agent.attach(env)
    obs, info = env.reset(seed=4)
    assert env.action_space.contains(agent.act(obs, info))
    env.close()


def test_its_rows_are_kinematics_own_vehicles_within_the_graph_radius() -> None:
    """On the training env, the rows list the vehicles highway-env's Kinematics lists, nearest
    first, as far as the graph's 50 m sensing radius reaches (Kinematics sees up to 200 m)."""
    config = rl_agent_config("dqn-graph-50k-g95n")
    kwargs = {**config.env_kwargs(), "inner_observation": True, "predictor": "cv"}
    env = gym.make(config.env_id, **kwargs)
    obs, _ = env.reset(seed=3)
    inner = env.unwrapped.observation_type  # the reset's own
    assert (inner.see_behind, inner.order, inner.absolute) == (False, "sorted", False)
    x_range = inner.features_range["x"][1]  # set by the first observation: 200 m
    extractor = NearestAheadExtractor(env.observation_space, vehicles=inner.vehicles_count - 1)
    compared = 0
    for _ in range(12):
        rows = extractor({k: torch.as_tensor(v)[None] for k, v in obs.items()})
        rows = rows.reshape(inner.vehicles_count, -1).numpy()
        kin = obs[spec.INNER]
        for ours, theirs in zip(rows[1:], kin[1:], strict=True):
            if not theirs[0] or abs(theirs[1] * x_range) > 45.0:
                break  # past Kinematics' last vehicle, or near the graph's radius
            assert ours[0] == 1.0
            assert ours[1] * 50.0 == pytest.approx(theirs[1] * x_range, abs=0.5)
            compared += 1
        obs, _, terminated, truncated, _ = env.step(1)  # IDLE: the ego's heading along its lane
        if terminated or truncated:
            break
    env.close()
    assert compared >= 12


def test_kinematics_scaling_gives_kinematics_own_numbers_within_the_graph_radius() -> None:
    """``nearest_ahead_scaling="kinematics"``: on the training env every column of the rows is
    the number highway-env's Kinematics computes — the ego row too — for the vehicles it lists
    within 45 m (the graph's 50 m radius bounds what the rows can hold)."""
    config = rl_agent_config("dqn-graph-50k-g95nk")
    kwargs = {**config.env_kwargs(), "inner_observation": True, "predictor": "cv"}
    env = gym.make(config.env_id, **kwargs)
    obs, _ = env.reset(seed=3)
    inner = env.unwrapped.observation_type
    ranges = inner.features_range  # set by the first observation
    assert ranges["x"][1] == KINEMATICS_RANGE["x"] and ranges["y"][1] == KINEMATICS_RANGE["y"]
    assert ranges["vx"][1] == KINEMATICS_RANGE["v"] == ranges["vy"][1]
    extractor = NearestAheadExtractor(
        env.observation_space, vehicles=inner.vehicles_count - 1, scaling="kinematics"
    )
    assert (
        extractor.row_width == 5 + 2 * extractor._observation_space[spec.PREDICTIONS].shape[1] + 1
    )
    compared = 0
    for step in range(14):
        rows = extractor({k: torch.as_tensor(v)[None] for k, v in obs.items()})
        rows = rows.reshape(inner.vehicles_count, -1)[:, :5].numpy()
        kin = obs[spec.INNER]
        np.testing.assert_allclose(rows[0], kin[0], atol=1e-4)  # the ego row
        for ours, theirs in zip(rows[1:], kin[1:], strict=True):
            if not theirs[0] or abs(theirs[1] * ranges["x"][1]) > 45.0:
                break  # past Kinematics' last vehicle, or near the graph's radius
            np.testing.assert_allclose(ours, theirs, atol=1e-4)
            compared += 1
        # lane changes now and then: the world and ego frames then differ by the heading
        obs, _, terminated, truncated, _ = env.step(0 if step % 5 == 2 else 1)
        if terminated or truncated:
            break
    env.close()
    assert compared >= 12


def test_kinematics_scaling_rows_are_clipped_world_frame_offsets() -> None:
    space, obs = _scene()
    heading = 0.1
    obs = dict(obs)
    pose = torch.tensor([[350.0, 8.0, heading]] * 3, dtype=torch.float64)
    obs[spec.EGO_POSE] = pose
    rows = NearestAheadExtractor(space, scaling="kinematics", use_predictions=False)(obs)
    rows = rows.reshape(3, 5, 5)
    c, s = np.cos(heading), np.sin(heading)
    # the ego row: presence, world x / 200 clipped to 1, y / 12, velocity (25, 0) turned / 80
    expected = [1.0, 1.0, 8.0 / 12, 25 * c / 80, 25 * s / 80]
    np.testing.assert_allclose(rows[0, 0].numpy(), expected, rtol=1e-5)
    # scene 0's first row, slot 5: 3 m ahead and 4 m left in the ego frame, 24 m/s
    dx, dy, dvx = 3 * c - 4 * s, 3 * s + 4 * c, -1.0
    expected = [1.0, dx / 200, dy / 12, dvx * c / 80, dvx * s / 80]
    np.testing.assert_allclose(rows[0, 1].numpy(), expected, rtol=1e-5)
    assert torch.count_nonzero(rows[2, 1:]) == 0  # nobody in view
    far = dict(obs, **{spec.NODES: obs[spec.NODES] * 100.0})
    table = NearestAheadExtractor(space, scaling="kinematics", use_predictions=False)(far)
    assert table.abs().max() <= 1.0  # Kinematics clips: scene 0, row 1 closes at 100 m/s
    assert table.reshape(3, 5, 5)[0, 1, 3] == -1.0 and table.reshape(3, 5, 5)[0, 0, 3] == 1.0


def test_kinematics_scaling_is_a_setting_of_the_rows_only() -> None:
    kwargs = policy_kwargs("graph", nearest_ahead=4, nearest_ahead_scaling="kinematics")
    assert kwargs["features_extractor_kwargs"]["scaling"] == "kinematics"
    assert "scaling" not in policy_kwargs("graph", nearest_ahead=4)["features_extractor_kwargs"]
    for kind in ("dqn-graph", "dqn-pred"):
        assert RL_AGENTS[f"{kind}-50k-g95nk"] == {
            **RL_AGENTS[f"{kind}-50k-g95n"],
            "nearest_ahead_scaling": "kinematics",
        }
    config = rl_agent_config("dqn-pred-50k-g95nk")
    assert run_policy_kwargs(config)["features_extractor_kwargs"] == {
        "vehicles": 4,
        "use_predictions": True,
        "scaling": "kinematics",
    }
    with pytest.raises(ValueError, match="nearest_ahead_scaling is a setting of nearest_ahead"):
        TrainAgentConfig(obs="graph", nearest_ahead_scaling="kinematics")
    with pytest.raises(ValueError, match="nearest_ahead_scaling must be 'graph' or 'kinematics'"):
        TrainAgentConfig(obs="graph", nearest_ahead=4, nearest_ahead_scaling="raw")
    with pytest.raises(ValueError, match="nearest_ahead is a setting of the graph kinds"):
        TrainAgentConfig(obs="kinematics", nearest_ahead=4, nearest_ahead_scaling="kinematics")
    with pytest.raises(ValueError, match="nearest_ahead_scaling is a graph kinds' setting"):
        policy_kwargs("kinematics", nearest_ahead_scaling="kinematics")
    with pytest.raises(ValueError, match="nearest_ahead_scaling is a setting of nearest_ahead"):
        policy_kwargs("graph", nearest_ahead_scaling="kinematics")
    with pytest.raises(ValueError, match="scaling must be one of"):
        NearestAheadExtractor(_scene()[0], scaling="raw")
    args = build_parser().parse_args(
        [
            "train-agent",
            "--out",
            "o",
            "--nearest-ahead",
            "4",
            "--nearest-ahead-scaling",
            "kinematics",
        ]
    )
    assert args.nearest_ahead_scaling == "kinematics"
    # the recipes recorded before the field read the same
    recorded = json.loads((SHIPPED_AGENTS / "dqn-pred-50k-g95n" / "config.json").read_text())
    config = TrainAgentConfig.from_dict(recorded["config"])
    assert config.nearest_ahead_scaling == "graph"
    assert recorded["policy_kwargs"] == json.loads(json.dumps(describe_policy_kwargs(config)))


@pytest.mark.slow
def test_the_slot_limit_leaves_no_vehicle_kinematics_lists_out_of_the_rows() -> None:
    """At the training env's densest draw (30 vehicles, density 2.5) the graph's 16 slots still
    hold every vehicle Kinematics lists within 45 m: the rows lose none of them to the slot
    limit (Kinematics' reach beyond the graph's radius is the difference left)."""
    config = rl_agent_config("dqn-graph-50k-g95n")
    kwargs = {
        **config.env_kwargs(),
        "inner_observation": True,
        "predictor": "cv",
        "vehicles_count": (30, 30),
        "vehicles_density": (2.5, 2.5),
    }
    env = gym.make(config.env_id, **kwargs)
    extractor = NearestAheadExtractor(env.observation_space, vehicles=4)
    listed = missing = 0
    for episode in range(2):
        obs, _ = env.reset(seed=100 + episode)
        x_range = env.unwrapped.observation_type.features_range["x"][1]
        for _ in range(30):
            rows = extractor({k: torch.as_tensor(v)[None] for k, v in obs.items()})
            rows = rows.reshape(5, -1).numpy()
            ours = [row[1] * 50.0 for row in rows[1:] if row[0]]
            for theirs in obs[spec.INNER][1:]:
                if theirs[0] and abs(theirs[1] * x_range) <= 45.0:
                    listed += 1
                    missing += not any(abs(theirs[1] * x_range - x) <= 0.5 for x in ours)
            obs, _, terminated, truncated, _ = env.step(1)
            if terminated or truncated:
                break
    env.close()
    assert listed >= 100 and missing == 0
