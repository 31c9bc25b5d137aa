"""agents: the protocol and registry, IDM/MOBIL, the predictive planner, the SB3 extractor."""

from __future__ import annotations

import copy
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
import scalenet_sim  # noqa: F401  (registers the ids)
from agents.rule import IDMAgent, PlannerConfig, PredictivePlanner
from envs.wrapper import find_wrapper

SMALL = {"vehicles_count": 8, "duration": 4}


def _env(agent: agents.Agent, env_id: str = "scalenet_sim/highway-v0", **config) -> gym.Env:
    # an agent trained on a wider graph (graph_radius) needs an env that senses as far
    sensing = {"radius": agent.radius} if getattr(agent, "radius", None) else {}
    env = gym.make(
        env_id, predictor=agent.predictor or "cv", config={**agent.env_config, **config}, **sensing
    )
    agent.attach(env)
    return env


def _run(agent: agents.Agent, env: gym.Env, seed: int, max_steps: int = 12) -> int:
    obs, info = env.reset(seed=seed)
    agent.reset(seed)
    steps = 0
    for _ in range(max_steps):
        action = agent.act(obs, info)
        assert env.action_space.contains(action), (agent.name, action)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if terminated or truncated:
            break
    return steps


# ---------------------------------------------------------------------- registry


def test_registry_lists_the_agents_the_issue_names_and_rejects_unknown_names() -> None:
    names = agents.agent_names()
    for name in (
        "idm",
        "planner-cv",
        "planner-vlstm",
        "planner-scalenet",
        "planner-oracle",
        "ppo",
        "ppo-pred",
        "dqn-pred",
    ):
        assert name in names
    with pytest.raises(KeyError, match=r"no agent named 'nope'.*idm"):
        agents.load("nope")
    with pytest.raises(ValueError, match="registered already"):
        agents.register_agent("idm", IDMAgent)
    with pytest.raises(TypeError, match="agent name"):
        agents.load(3)  # type: ignore[arg-type]


def test_agents_declare_the_predictions_they_need() -> None:
    assert agents.load("idm").predictor is None
    for predictor in ("cv", "vlstm", "scalenet", "oracle"):
        planner = agents.load(f"planner-{predictor}")
        assert planner.predictor == predictor and planner.name == f"planner-{predictor}"
    # set-points low enough to stop in a jam
    assert agents.load("idm").env_config["action"]["target_speeds"][0] == 0.0


def test_agents_that_read_the_simulator_need_attach() -> None:
    with pytest.raises(RuntimeError, match=r"attach\(env\)"):
        IDMAgent().act(None, {})
    env = gym.make(
        "scalenet_sim/highway-v0", predictor="cv", config={"action": {"type": "ContinuousAction"}}
    )
    with pytest.raises(TypeError, match="DiscreteMetaAction"):
        IDMAgent().attach(env)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["scalenet_sim/highway-v0", "scalenet_sim/merge-v1"])
def test_every_registered_agent_drives_full_episodes(env_id: str) -> None:
    for name in agents.agent_names():
        agent = agents.load(name)
        env = _env(agent, env_id, **(SMALL if "highway" in env_id else {}))
        # highway: the episode ends (4 s at 1 Hz); merge: until the merge is passed or 12 steps
        steps = _run(agent, env, seed=3)
        assert steps >= 1
        if "highway" in env_id:
            assert steps <= 4
        env.close()


# ---------------------------------------------------------------------- scenes


def _stopped_ahead(agent: agents.Agent, gap: float | None) -> tuple[gym.Env, dict, dict]:
    """The ego alone on highway-v0 at 25 m/s, optionally a stopped car ``gap`` m ahead in lane."""
    from highway_env.vehicle.kinematics import Vehicle

    env = _env(agent, vehicles_count=1, duration=20)
    env.reset(seed=0)
    base = env.unwrapped
    ego = base.vehicle
    road = base.road
    road.vehicles[:] = [ego]
    lane = road.network.get_lane(ego.lane_index)
    ego.position = lane.position(100.0, 0.0)
    ego.heading = lane.heading_at(100.0)
    ego.speed = ego.target_speed = 25.0
    if gap is not None:
        road.vehicles.append(
            Vehicle(road, lane.position(100.0 + gap, 0.0), lane.heading_at(100.0 + gap), 0.0)
        )
    # observe again, so the wrapper sees the constructed scene
    obs, info = find_wrapper(env).resync()
    return env, obs, info


@pytest.mark.parametrize("name", ["planner-cv", "planner-oracle", "idm"])
def test_agent_brakes_or_changes_lane_for_a_stopped_car_ahead(name: str) -> None:
    agent = agents.load(name)
    env, obs, info = _stopped_ahead(agent, gap=45.0)
    action = agents.load(name, env=env).act(obs, info)
    labels = env.unwrapped.action_type.actions
    assert labels[action] in ("SLOWER", "LANE_LEFT", "LANE_RIGHT"), labels[action]


@pytest.mark.parametrize("name", ["planner-cv", "idm"])
def test_agent_keeps_its_lane_at_speed_on_an_empty_road(name: str) -> None:
    agent = agents.load(name)
    env, obs, info = _stopped_ahead(agent, gap=None)
    agent.attach(env)
    labels = env.unwrapped.action_type.actions
    assert labels[agent.act(obs, info)] in ("IDLE", "FASTER")


def test_planner_leaves_the_simulator_untouched() -> None:
    agent = agents.load("planner-cv")
    env = _env(agent, **SMALL)
    obs, info = env.reset(seed=1)
    base = env.unwrapped
    rng_state = copy.deepcopy(base.road.np_random.bit_generator.state)
    before = [(id(v), tuple(v.position), v.speed) for v in base.road.vehicles]
    agent.act(obs, info)
    idm = agents.load("idm", env=env)
    idm.act(obs, info)
    assert [(id(v), tuple(v.position), v.speed) for v in base.road.vehicles] == before
    assert base.road.np_random.bit_generator.state == rng_state


def test_planner_refuses_a_horizon_beyond_the_predictions() -> None:
    planner = PredictivePlanner(predictor="cv", config=PlannerConfig(horizon=5.0))
    env = gym.make("scalenet_sim/highway-v0", predictor="cv", config=planner.env_config)
    with pytest.raises(ValueError, match=r"horizon is 5\.0 s but the predictions reach 4\.0 s"):
        planner.attach(env)


def test_planner_reads_the_predictions_and_extrapolates_slots_without_one() -> None:
    planner = PredictivePlanner(predictor="cv", config=PlannerConfig(horizon=4.0, resolution=0.1))
    m, f = 3, 8
    obs = {
        "nodes": np.zeros((m + 1, 5), np.float32),
        "node_mask": np.array([1, 1, 1, 0], np.int8),
        "predictions": np.zeros((m, f, 2), np.float32),
        "prediction_mask": np.array([1, 0, 0], np.int8),
    }
    obs["nodes"][1] = [10.0, 0.0, 5.0, 0.0, 0.0]
    obs["nodes"][2] = [-20.0, 4.0, 2.0, 1.0, 0.0]
    obs["predictions"][0] = np.stack([10.0 + 3.0 * np.arange(1, f + 1), np.zeros(f)], -1)
    tracks = planner.others(obs)
    assert tracks.shape == (2, 41, 2)
    np.testing.assert_allclose(
        tracks[0, ::5], np.concatenate([[[10.0, 0.0]], obs["predictions"][0]])
    )
    np.testing.assert_allclose(tracks[0, 1], [10.0 + 0.6, 0.0])  # linear between knots
    np.testing.assert_allclose(tracks[1, -1], [-20.0 + 8.0, 4.0 + 4.0])  # constant velocity


def test_planner_with_oracle_predictions_sees_the_true_future() -> None:
    agent = agents.load("planner-oracle")
    env = _env(agent, vehicles_count=6, duration=20)
    obs, info = env.reset(seed=2)
    idle = env.unwrapped.action_type.actions_indexes["IDLE"]
    obs, _, _, _, info = env.step(idle)  # the oracle holds IDLE, as the ego will
    tracks = agent.others(obs)
    slots = np.flatnonzero(obs["prediction_mask"])
    ids = info["slot_vehicle_ids"][slots + 1]
    ego = env.unwrapped.vehicle
    pose = np.array([*ego.position, ego.heading])
    for _ in range(4):
        env.step(idle)
    wrapper = env
    while not hasattr(wrapper, "history"):
        wrapper = wrapper.env
    states, valid = wrapper.history.grid(list(ids))
    from scalenet_sim.graph import positions_to_frame

    truth = positions_to_frame(states[:, :, :2].transpose(1, 0, 2), pose)  # [J, 8, 2]
    present = valid.T.all(axis=1)
    assert present.any()
    predicted = tracks[np.searchsorted(np.flatnonzero(obs["node_mask"][1:]), slots)][:, 5::5]
    np.testing.assert_allclose(predicted[present], truth[present], atol=1e-3)


def test_idm_agent_follows_mobil_to_pass_a_slow_leader() -> None:
    agent = agents.load("idm")
    env, _, _ = _stopped_ahead(agent, gap=30.0)
    agent.attach(env)
    lane, acceleration = agent.decide()
    assert acceleration < 0  # IDM brakes for the stopped car
    assert lane in ("LEFT", "RIGHT")  # and MOBIL finds the free lane next to it


# ---------------------------------------------------------------------- RL extractor


def _graph_batch(m: int = 5, seed: int = 0) -> tuple[gym.spaces.Dict, dict[str, torch.Tensor]]:
    env = gym.make(
        "scalenet_sim/highway-v0",
        predictor="cv",
        max_vehicles=m,
        config={"vehicles_count": 20, "vehicles_density": 2.0},
    )
    obs, _ = env.reset(seed=seed)
    space = env.observation_space
    env.close()
    batch = {k: torch.as_tensor(np.asarray(v))[None] for k, v in obs.items()}
    return space, batch


def _permute(batch: dict[str, torch.Tensor], order: np.ndarray) -> dict[str, torch.Tensor]:
    full = np.concatenate([[0], order + 1])  # the ego stays in slot 0
    out = dict(batch)
    out["nodes"] = batch["nodes"][:, full]
    out["node_mask"] = batch["node_mask"][:, full]
    out["edges"] = batch["edges"][:, full][:, :, full]
    out["history"] = batch["history"][:, :, full]
    out["history_mask"] = batch["history_mask"][:, :, full]
    out["predictions"] = batch["predictions"][:, order]
    out["prediction_mask"] = batch["prediction_mask"][:, order]
    return out


@pytest.mark.parametrize("use_predictions", [True, False])
def test_extractor_is_invariant_to_slot_order_and_has_features_dim(use_predictions: bool) -> None:
    from agents.rl import GraphPredictionExtractor

    space, batch = _graph_batch()
    assert batch["node_mask"].sum() >= 3
    torch.manual_seed(0)
    extractor = GraphPredictionExtractor(space, features_dim=48, use_predictions=use_predictions)
    features = extractor(batch)
    assert features.shape == (1, 48) == (1, extractor.features_dim)
    order = np.random.default_rng(0).permutation(batch["predictions"].shape[1])
    torch.testing.assert_close(extractor(_permute(batch, order)), features)


def test_extractor_ignores_what_lies_in_masked_slots() -> None:
    from agents.rl import GraphPredictionExtractor

    space, batch = _graph_batch()
    empty = np.flatnonzero(batch["node_mask"][0].numpy() == 0)
    assert empty.size, "the scene should leave a slot empty"
    torch.manual_seed(0)
    extractor = GraphPredictionExtractor(space, features_dim=32)
    features = extractor(batch)
    noisy = {k: v.clone() for k, v in batch.items()}
    noisy["nodes"][0, empty] = 7.0
    noisy["edges"][0, empty] = 0.3
    noisy["edges"][0, :, empty] = 0.3
    noisy["predictions"][0, empty - 1] = 11.0
    torch.testing.assert_close(extractor(noisy), features)
    # and a vehicle that is there does change the features
    present = np.flatnonzero(batch["node_mask"][0].numpy())[1]
    moved = {k: v.clone() for k, v in batch.items()}
    moved["nodes"][0, present, 0] += 5.0
    assert not torch.allclose(extractor(moved), features)


def test_extractor_refuses_an_observation_without_the_graph() -> None:
    from agents.rl import GraphPredictionExtractor

    space = gym.spaces.Dict({"observation": gym.spaces.Box(-1, 1, (5, 5))})
    with pytest.raises(ValueError, match="'nodes' is missing"):
        GraphPredictionExtractor(space)


# ---------------------------------------------------------------------- SB3


@pytest.mark.slow
@pytest.mark.parametrize(
    ("algo", "obs"),
    [
        ("ppo", "kinematics"),
        ("ppo", "graph"),
        ("ppo", "graph+predictions"),
        ("dqn", "graph+predictions"),
    ],
)
def test_sb3_trains_saves_and_reloads_to_identical_actions(
    algo, obs, tmp_path, monkeypatch
) -> None:
    from agents.rl import SB3Agent, TrainAgentConfig, train_agent

    monkeypatch.setenv("SCALENET_SIM_STATE_DIR", str(tmp_path / "state"))  # the resume key

    config = TrainAgentConfig(
        algo=algo,
        obs=obs,
        predictor="cv",
        total_timesteps=160,
        n_envs=1,
        duration=4,
        vehicles_count=(5, 10),
        eval_freq=80,
        eval_episodes=1,
    )
    path = train_agent(config, tmp_path / "run", progress=False, vec_env="dummy")
    assert (tmp_path / "run" / "config.json").exists()
    assert (tmp_path / "run" / "training_curve.png").exists()
    # the agent and the best evaluation are safetensors + JSON; no pickled model is left for users
    assert (tmp_path / "run" / "policy.safetensors").exists()
    assert not (tmp_path / "run" / "model.zip").exists()
    assert not (tmp_path / "run" / "best_model.zip").exists()
    assert SB3Agent(tmp_path / "run" / "best").recipe["best"]["timesteps"] > 0
    with pytest.raises(FileExistsError, match=r"policy\.safetensors exists"):
        train_agent(config, tmp_path / "run", progress=False, vec_env="dummy")
    first, second = SB3Agent(path), SB3Agent(path)
    env = _env(first, **SMALL)
    second.attach(env)
    obs_, info = env.reset(seed=5)
    for _ in range(3):
        action = first.act(obs_, info)
        assert action == second.act(obs_, info)
        assert env.action_space.contains(action)
        obs_, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break


@pytest.mark.slow
def test_sb3_training_resumes_from_its_checkpoint(tmp_path, monkeypatch) -> None:
    from agents.rl import TrainAgentConfig, finalize_agent, train_agent, training_curve

    monkeypatch.setenv("SCALENET_SIM_STATE_DIR", str(tmp_path / "state"))  # the resume key

    config = TrainAgentConfig(
        algo="dqn",
        obs="kinematics",
        total_timesteps=96,
        n_envs=1,
        duration=4,
        vehicles_count=(5, 10),
        eval_freq=48,
        eval_episodes=1,
    )
    train_agent(config, tmp_path / "a", progress=False, vec_env="dummy")
    for name in ("policy.safetensors", "config.json"):  # as if stopped after 96 steps
        (tmp_path / "a" / name).unlink()
    longer = TrainAgentConfig(**{**config.__dict__, "total_timesteps": 192})
    with pytest.raises(FileExistsError, match="--resume"):
        train_agent(longer, tmp_path / "a", progress=False, vec_env="dummy")
    other = TrainAgentConfig(**{**config.__dict__, "gamma": 0.9})
    with pytest.raises(ValueError, match="gamma"):
        train_agent(other, tmp_path / "a", progress=False, vec_env="dummy", resume=True)
    train_agent(longer, tmp_path / "a", progress=False, vec_env="dummy", resume=True)
    recipe = json.loads((tmp_path / "a" / "config.json").read_text())
    assert recipe["timesteps"] == 192  # went on from 96, not from zero
    curve = training_curve(tmp_path / "a")
    assert list(curve["eval_steps"]) == [48, 96, 144, 192]  # earlier evaluations kept
    # the resumed run rewrote curve.csv from its floats; the step counts stay integers
    lines = (tmp_path / "a" / "curve.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in lines] == ["steps", "48", "96", "144", "192"]
    # a run stopped early is finalised from its checkpoint
    train_agent(config, tmp_path / "b", progress=False, vec_env="dummy")
    for name in ("policy.safetensors", "config.json"):
        (tmp_path / "b" / name).unlink()
    finalize_agent(tmp_path / "b")
    recipe = json.loads((tmp_path / "b" / "config.json").read_text())
    assert recipe["stopped_early"] and recipe["timesteps"] == 96
    with pytest.raises(FileExistsError, match="finished already"):
        finalize_agent(tmp_path / "b")


def test_shipped_agents_load_and_act() -> None:
    for name in ("ppo", "ppo-pred", "dqn-pred"):
        agent = agents.load(name)
        env = _env(agent, **SMALL)
        obs, info = env.reset(seed=0)
        assert env.action_space.contains(agent.act(obs, info))
        assert agent.recipe["timesteps"] > 0 and agent.recipe["wall_s"] > 0
        env.close()
