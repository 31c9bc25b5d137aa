"""RL training on the fast path: batched prediction, the ablation's observations, recipes, curves.

Tiny runs on tiny episodes (3 s at a 1 Hz policy, a handful of vehicles): every test here is
seconds, the two training runs included.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents.rl import SHIPPED_AGENTS, SB3Agent, TrainAgentConfig, train_agent
from agents.rl_config import (
    ALGO_SETTINGS,
    DEFAULT_ENV_ID,
    LEGACY_FIELDS,
    RL_AGENTS,
    TRAIN_ENV_ID,
    algo_class,
    algorithm_arguments,
    policy_kwargs,
    rl_agent_config,
    shipped_agent_names,
    training_seed_of,
)
from envs import spec

TINY = {"duration": 3, "vehicles_count": (4, 6), "vehicles_density": (1.0, 1.5)}


@pytest.fixture(autouse=True)
def _state_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """This test's own resume key, never the user's."""
    monkeypatch.setenv("SCALENET_SIM_STATE_DIR", str(tmp_path / "state"))


def _assert_same(got: dict, expected: dict) -> None:
    assert got.keys() == expected.keys()
    for key in expected:
        if key == spec.PREDICTIONS:  # one batched pass against one pass per scene
            np.testing.assert_allclose(got[key], expected[key], rtol=1e-6, atol=1e-5)
        else:
            np.testing.assert_array_equal(got[key], expected[key], err_msg=key)


# ---------------------------------------------------------------------- the config


def test_the_default_run_trains_on_the_fast_interactive_family_with_batched_prediction() -> None:
    config = TrainAgentConfig()
    assert config.env_id == DEFAULT_ENV_ID == "scalenet_sim/highway-interactive-fast-v0"
    assert config.batched_prediction and config.prediction == "batched"
    assert config.env_kwargs()["inner_observation"] is False  # the graph kinds never read it
    assert "inner_observation" not in TrainAgentConfig(obs="kinematics").env_kwargs()
    assert TrainAgentConfig(obs="graph").prediction == "none"
    assert TrainAgentConfig(obs="kinematics").prediction == "none"
    assert TrainAgentConfig(predictor="oracle").prediction == "per-env"  # cannot be deferred
    for obs in ("graph", "graph+predictions"):  # the old path: each env predicts for itself
        assert TrainAgentConfig(obs=obs, batched_prediction=False).prediction == "per-env"
    with pytest.raises(ValueError, match="env_id must be a registered"):
        TrainAgentConfig(env_id="scalenet_sim/highway-v0")  # no density ranges to draw


def test_training_envs_redraw_crashed_warm_ups_and_older_runs_did_not() -> None:
    assert TrainAgentConfig().env_kwargs()["warmup_redraws"] == 10
    assert TrainAgentConfig(warmup_redraws=0).env_kwargs()["warmup_redraws"] == 0
    recorded = json.loads((SHIPPED_AGENTS / "dqn-graph" / "config.json").read_text())["config"]
    assert "warmup_redraws" not in recorded  # trained before the redraw existed
    assert TrainAgentConfig.from_dict(recorded).env_kwargs()["warmup_redraws"] == 0
    for bad in (-1, 2.0, True):
        with pytest.raises(ValueError, match="warmup_redraws must be an integer >= 0"):
            TrainAgentConfig(warmup_redraws=bad)


def test_the_highway_traffic_training_env_skips_the_inner_observation_too() -> None:
    config = TrainAgentConfig(obs="graph", env_id=TRAIN_ENV_ID, vehicles_count=(5, 6))
    kwargs = config.env_kwargs()
    assert kwargs["inner_observation"] is False  # highway-random-density-v0 takes it now
    env = gym.make(TRAIN_ENV_ID, **kwargs)
    obs, _ = env.reset(seed=0)
    assert not np.any(obs["observation"]) and obs["node_mask"][0]
    env.close()


def test_an_old_recipe_reads_with_the_old_behaviour() -> None:
    for name in ("ppo", "ppo-pred", "dqn-pred-highway"):  # shipped before the fields existed
        recorded = json.loads((SHIPPED_AGENTS / name / "config.json").read_text())["config"]
        assert not set(LEGACY_FIELDS) & set(recorded)
        config = TrainAgentConfig.from_dict(recorded)
        assert config.env_id == TRAIN_ENV_ID == "scalenet_sim/highway-random-density-v0"
        assert not config.batched_prediction and not config.skip_inner_observation
        assert config.prediction == "per-env"  # each env predicts for itself, as it did
        assert "inner_observation" not in config.env_kwargs()
        agent = SB3Agent(SHIPPED_AGENTS / name)  # and it still loads
        assert agent.run_config == config
    fresh = TrainAgentConfig.from_dict(dataclasses.asdict(TrainAgentConfig()))
    assert fresh == TrainAgentConfig()  # a record with the fields keeps them


def test_an_old_run_resumes_with_the_old_behaviour(tmp_path: Path) -> None:
    from agents.rl import _check_run_folder

    run = tmp_path / "old"
    run.mkdir()
    old = TrainAgentConfig.from_dict({"algo": "dqn", "obs": "kinematics", "n_envs": 1})
    recorded = {k: v for k, v in dataclasses.asdict(old).items() if k not in LEGACY_FIELDS}
    (run / "train_config.json").write_text(json.dumps(recorded))
    requested = TrainAgentConfig(algo="dqn", obs="kinematics", n_envs=1, total_timesteps=40_000)
    trusted, config = _check_run_folder(run, requested, resume=True)
    assert trusted is None  # no checkpoint in this folder
    assert config == dataclasses.replace(old, total_timesteps=40_000)
    other = dataclasses.replace(requested, env_id="scalenet_sim/highway-aggressive-fast-v0")
    with pytest.raises(ValueError, match="env_id"):
        _check_run_folder(run, other, resume=True)


@pytest.mark.parametrize("algo", ["dqn", "ppo"])
def test_the_recipe_records_every_constructor_argument(algo: str) -> None:
    config = TrainAgentConfig(algo=algo)
    arguments = algorithm_arguments(config, env=config.env_id, tensorboard_log=None)
    cls = algo_class(algo)
    public = {
        name for name in inspect.signature(cls.__init__).parameters if not name.startswith("_")
    }
    assert public - {"self"} <= set(arguments["algorithm"])
    for name, value in ALGO_SETTINGS[algo].items():
        assert arguments["algorithm"][name] == value
    assert arguments["algorithm"]["gamma"] == config.gamma
    # SB3's own defaults are there too, e.g. DQN's final epsilon and PPO's clip range
    assert arguments["algorithm"]["exploration_final_eps" if algo == "dqn" else "clip_range"]
    assert arguments["policy"]["activation_fn"].endswith("ReLU" if algo == "dqn" else "Tanh")
    assert json.loads(json.dumps(arguments)) == arguments


def test_every_ablation_agent_has_a_config_and_registers_once_shipped() -> None:
    for name in ("dqn-kinematics", "dqn-graph", "dqn-pred", "dqn-pred-cv", "dqn-pred-oracle",
                 "ppo-kinematics", "ppo-pred"):  # fmt: skip
        config = rl_agent_config(name, total_timesteps=50_000)
        assert config.algo == name.split("-")[0] and config.total_timesteps == 50_000
    assert rl_agent_config("dqn-graph").obs == "graph"
    assert rl_agent_config("dqn-pred-oracle").predictor == "oracle"
    with pytest.raises(KeyError, match="dqn-graph"):
        rl_agent_config("dqn-nothing")
    assert {"ppo", "ppo-pred", "dqn-pred-highway"} <= set(shipped_agent_names())
    # every shipped name is an ablation agent, or another training seed of one, trained by the
    # settings that define it
    for name in shipped_agent_names():
        base, seed = training_seed_of(name)
        assert base in RL_AGENTS and seed is not None, name
        recorded = json.loads((SHIPPED_AGENTS / name / "config.json").read_text())["config"]
        assert recorded["seed"] == seed, name
        for field, value in RL_AGENTS[base].items():
            # as JSON records it (a tuple, such as a speed band, is recorded as a list)
            expected = json.loads(json.dumps(value))
            assert recorded.get(field, LEGACY_FIELDS.get(field)) == expected, (name, field)
    assert training_seed_of("dqn-graph-s2") == ("dqn-graph", 2)
    assert training_seed_of("dqn-pred-cv-s11") == ("dqn-pred-cv", 11)
    assert training_seed_of("lattice-cv") == ("lattice-cv", None)
    # the 5·10⁴-step ablation: the same configs at their own names and budget
    assert training_seed_of("dqn-pred-50k-s1") == ("dqn-pred-50k", 1)
    long, short = rl_agent_config("dqn-pred-50k"), rl_agent_config("dqn-pred")
    assert long.total_timesteps == 50_000 and short.total_timesteps == 20_000
    assert dataclasses.replace(long, total_timesteps=20_000) == short


# ---------------------------------------------------------------------- the observations


def test_the_graph_extractor_reads_no_predictions() -> None:
    from agents.extractors import GraphPredictionExtractor

    space = spec.ObservationSpec(4, 8, 8, 50.0).space(gym.spaces.Box(-1, 1, (5, 5), np.float32))
    kwargs = policy_kwargs("graph")["features_extractor_kwargs"]
    assert policy_kwargs("graph")["features_extractor_class"] is GraphPredictionExtractor
    assert {k: v for k, v in kwargs.items() if k != "use_predictions"} == {
        k: v
        for k, v in policy_kwargs("graph+predictions")["features_extractor_kwargs"].items()
        if k != "use_predictions"
    }
    extractor = GraphPredictionExtractor(space, **kwargs)
    obs = {k: torch.as_tensor(np.stack([space[k].sample() for _ in range(3)])) for k in space}
    garbage = dict(obs, **{spec.PREDICTIONS: obs[spec.PREDICTIONS] * 7 + 3})
    assert torch.equal(extractor(obs), extractor(garbage))


@pytest.mark.parametrize("obs", ["graph", "kinematics"])
def test_the_graph_and_kinematics_observations_have_no_predictions(obs: str) -> None:
    from agents.rl import training_envs

    config = TrainAgentConfig(obs=obs, n_envs=1, **TINY)
    venv, eval_env = training_envs(config, vec_env="dummy")
    try:
        first = venv.reset()
        stepped, _, _, _ = venv.step(np.array([1]))
        evaluated, _ = eval_env.reset(seed=3)
        for o in (first, stepped, {k: v[None] for k, v in evaluated.items()}):
            assert o[spec.NODE_MASK][0, 1:].any()  # vehicles there would have predictions
            assert not o[spec.PREDICTION_MASK].any()
            assert not o[spec.PREDICTIONS].any()
            # the graph kinds skip highway-env's own observation; kinematics reads it
            assert o[spec.INNER].any() == (obs == "kinematics")
    finally:
        venv.close()
        eval_env.close()


def test_batched_and_per_env_training_envs_give_identical_observations() -> None:
    from agents.rl import training_envs

    observations = []
    for batched in (True, False):
        config = TrainAgentConfig(
            predictor="scalenet", n_envs=2, batched_prediction=batched, **TINY
        )
        assert config.prediction == ("batched" if batched else "per-env")
        venv, eval_env = training_envs(config, vec_env="dummy")
        eval_env.close()
        try:
            run = [venv.reset()]
            for action in ([1, 3], [0, 4], [2, 2]):
                run.append(venv.step(np.array(action))[0])
        finally:
            venv.close()
        observations.append(run)
    assert observations[0][0][spec.PREDICTION_MASK].any()  # predictions to compare
    for batched, per_env in zip(*observations, strict=True):
        _assert_same(batched, per_env)


# ---------------------------------------------------------------------- training


@pytest.mark.parametrize("n_envs", [1, 2])
def test_a_tiny_batched_run_writes_the_agent_the_recipe_and_the_curve(
    n_envs: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(ALGO_SETTINGS["dqn"], "learning_starts", 16)  # a few gradient steps
    config = TrainAgentConfig(
        algo="dqn",
        predictor="cv",
        total_timesteps=60,
        n_envs=n_envs,
        eval_freq=30,
        eval_episodes=2,
        **TINY,
    )
    out = train_agent(config, tmp_path / "run", progress=False, vec_env="subproc")
    recipe = json.loads((out / "config.json").read_text())
    assert recipe["prediction"] == "batched" and recipe["checkpoint"] == "final"
    assert recipe["env_id"] == config.env_id and recipe["config"]["n_envs"] == n_envs
    assert recipe["timesteps"] == 60 and recipe["wall_s"] > 0 and recipe["steps_per_s"] > 0
    assert recipe["algorithm_arguments"]["algorithm"]["learning_starts"] == 16
    assert recipe["algorithm_arguments"]["algorithm"]["seed"] == config.seed
    lines = (out / "curve.csv").read_text().splitlines()
    assert lines[0] == "steps,mean_return,collision_rate,mean_speed,wall_s,eval_s"
    assert [int(line.split(",")[0]) for line in lines[1:]] == [30, 60]
    assert (out / "curve.png").stat().st_size > 0
    best = SB3Agent(out / "best")
    assert best.recipe["checkpoint"] == "best"
    assert recipe["best"] == best.recipe["best"]
    # the evaluation episodes are a fixed set: the same policy scores the same twice
    from agents.rl import evaluate_episodes, training_envs

    agent = SB3Agent(out)
    venv, eval_env = training_envs(config, vec_env="dummy")
    venv.close()
    seeds = [config.eval_seed, config.eval_seed + 1]
    try:
        assert evaluate_episodes(agent.model, eval_env, seeds) == evaluate_episodes(
            agent.model, eval_env, seeds
        )
    finally:
        eval_env.close()
