"""The DQN learner's settings (issue 16's learner levers) and model selection on validation.

Double DQN's target, the target network's update (interval, τ), a linearly decaying learning
rate, the ``dqn-*-50k-st`` agents that combine them, ``train-agent --snapshots`` and
``benchmarks/rl_validate.py``'s choice.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents.dqn import DoubleDQN, double_q_target
from agents.rl import SB3Agent, TrainAgentConfig, snapshot_dir, train_agent
from agents.rl_config import (
    ALGO_SETTINGS,
    LEGACY_FIELDS,
    RL_AGENTS,
    STABLE_LEARNER,
    LinearRate,
    algorithm_arguments,
    hyperparameters,
    learning_rate_argument,
    model_class,
    rl_agent_config,
)

TINY = {"duration": 3, "vehicles_count": (4, 6), "vehicles_density": (1.0, 1.5)}
ROOT = Path(__file__).resolve().parents[1]


def _validate_module():
    spec = importlib.util.spec_from_file_location("rl_validate", ROOT / "benchmarks/rl_validate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _Box(gym.Env):
    """Observation uniform in [-1, 1]², reward = obs[0]·(action − 1); 10 steps an episode."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self.obs, {}

    def step(self, action):
        self.t += 1
        reward = float(self.obs[0]) * (int(action) - 1)
        self.obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self.obs, reward, False, self.t >= 10, {}


def test_the_double_q_target_takes_the_online_argmax_valued_by_the_target_network() -> None:
    online = torch.tensor([[1.0, 5.0, 2.0], [3.0, 0.0, 1.0]])
    target = torch.tensor([[9.0, 4.0, 0.0], [2.0, 7.0, 6.0]])
    rewards = torch.tensor([[1.0], [0.5]])
    dones = torch.tensor([[0.0], [1.0]])
    got = double_q_target(online, target, rewards, dones, 0.8)
    # row 0: online picks action 1, the target values it 4 (its own max would be 9)
    # row 1: terminal, the reward alone
    assert torch.allclose(got, torch.tensor([[1.0 + 0.8 * 4.0], [0.5]]))


def test_a_double_dqn_gradient_step_regresses_on_the_double_q_target() -> None:
    model = DoubleDQN(
        "MlpPolicy", _Box(), learning_starts=0, buffer_size=500, batch_size=16, seed=3,
        gamma=0.9, policy_kwargs={"net_arch": [8]},
    )  # fmt: skip
    model.learn(64)  # fills the buffer and trains
    batch = model.replay_buffer.sample(16)
    online, target_net = copy.deepcopy(model.q_net), copy.deepcopy(model.q_net_target)
    with torch.no_grad():
        # make the online and target networks disagree, so the two targets differ
        for p in target_net.parameters():
            p.add_(torch.randn_like(p))
        # and the target network's max an action the online network does not pick
        picked = online(batch.next_observations).argmax(1)
        list(target_net.parameters())[-1][(int(picked[0]) + 1) % 3] += 10.0
        model.q_net_target.load_state_dict(target_net.state_dict())
        expected_target = double_q_target(
            online(batch.next_observations), target_net(batch.next_observations),
            batch.rewards, batch.dones, 0.9,
        )  # fmt: skip
        dqn_target = (
            batch.rewards
            + (1 - batch.dones)
            * 0.9
            * target_net(batch.next_observations).max(1, keepdim=True).values
        )
        current = online(batch.observations).gather(1, batch.actions.long())
        expected = torch.nn.functional.smooth_l1_loss(current, expected_target).item()
        plain = torch.nn.functional.smooth_l1_loss(current, dqn_target).item()
    assert abs(expected - plain) > 1e-4  # the test can tell the two targets apart
    model.replay_buffer.sample = lambda *args, **kwargs: batch
    before = [p.detach().clone() for p in model.q_net.parameters()]
    model.train(gradient_steps=1, batch_size=16)
    assert model.logger.name_to_value["train/loss"] == pytest.approx(expected, rel=1e-5)
    assert any(not torch.equal(a, b) for a, b in zip(before, model.q_net.parameters(), strict=True))


def test_a_linear_rate_reaches_its_end_and_the_run_config_selects_it() -> None:
    rate = LinearRate(5e-4, 5e-5)
    assert rate(1.0) == pytest.approx(5e-4) and rate(0.0) == pytest.approx(5e-5)
    assert rate(0.5) == pytest.approx(2.75e-4)
    assert learning_rate_argument(TrainAgentConfig()) == 5e-4  # constant by default
    config = TrainAgentConfig(algo="dqn", learning_rate_final=1e-5)
    assert isinstance(learning_rate_argument(config), LinearRate)
    model = DoubleDQN("MlpPolicy", _Box(), learning_rate=LinearRate(1e-3, 1e-4), learning_starts=0)
    model.learn(100)
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(1e-4, rel=0.02)


def test_bad_learner_settings_are_refused_with_what_was_expected() -> None:
    for field, bad, message in (
        ("tau", 0.0, "tau must be a number in"),
        ("tau", 1.5, "tau must be a number in"),
        ("tau", True, "tau must be a number in"),
        ("target_update_interval", 0, "target_update_interval must be a positive integer"),
        ("target_update_interval", 2.5, "target_update_interval must be a positive integer"),
        ("learning_rate_final", -1e-4, "learning_rate_final must be a finite number > 0"),
        ("learning_rate_final", float("nan"), "learning_rate_final must be a finite number > 0"),
        ("learning_rate_final", "1e-4", "learning_rate_final must be a number"),
        ("double_q", 1, "double_q must be True or False"),
    ):
        with pytest.raises(ValueError, match=message):
            TrainAgentConfig(algo="dqn", **{field: bad})
    with pytest.raises(ValueError, match="double_q, tau: DQN settings, but algo is 'ppo'"):
        TrainAgentConfig(algo="ppo", double_q=True, tau=0.5)
    TrainAgentConfig(algo="ppo", learning_rate_final=1e-5)  # a schedule is any algorithm's


def test_the_settings_reach_the_algorithm_and_the_recipe() -> None:
    config = rl_agent_config("dqn-graph-50k-st")
    assert model_class(config) is DoubleDQN
    settings = hyperparameters(config)
    assert settings["tau"] == 0.005 and settings["target_update_interval"] == 1
    arguments = algorithm_arguments(config)["algorithm"]
    assert arguments["class"] == "agents.dqn.DoubleDQN"
    assert arguments["tau"] == 0.005 and arguments["target_update_interval"] == 1
    assert arguments["learning_rate"] == "agents.rl_config.LinearRate(0.0005, 5e-05)"
    # a run without them records what it always did: no tau key, SB3's DQN, a constant rate
    plain = rl_agent_config("dqn-graph-50k")
    assert "tau" not in hyperparameters(plain)
    assert (
        hyperparameters(plain)["target_update_interval"]
        == ALGO_SETTINGS["dqn"]["target_update_interval"]
    )
    assert algorithm_arguments(plain)["algorithm"]["class"].endswith("dqn.dqn.DQN")
    old = {k: v for k, v in dataclasses.asdict(plain).items() if k not in LEGACY_FIELDS}
    assert TrainAgentConfig.from_dict(old) == dataclasses.replace(
        plain, env_id=LEGACY_FIELDS["env_id"], batched_prediction=False,
        skip_inner_observation=False, warmup_redraws=0,
    )  # fmt: skip


def test_the_stable_agents_are_the_50k_recipe_plus_the_learner_settings() -> None:
    for kind in ("dqn-kinematics", "dqn-graph", "dqn-pred"):
        assert RL_AGENTS[f"{kind}-50k-st"] == {**RL_AGENTS[f"{kind}-50k"], **STABLE_LEARNER}
        assert RL_AGENTS[f"{kind}-50k-stv"] == RL_AGENTS[f"{kind}-50k-st"]  # another checkpoint
        config = rl_agent_config(f"{kind}-50k-st")
        assert config.total_timesteps == 50_000 and config.collision_penalty == 0.0


def test_the_validated_discount_agents_are_the_discount_recipe() -> None:
    for kind in ("dqn-kinematics", "dqn-graph", "dqn-pred"):
        assert RL_AGENTS[f"{kind}-50k-g95v"] == RL_AGENTS[f"{kind}-50k-g95"]  # another checkpoint
        config = rl_agent_config(f"{kind}-50k-g95v")
        assert config.gamma == 0.95 and config.total_timesteps == 50_000


def test_a_tiny_stable_run_keeps_snapshots_that_load_as_agents(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(ALGO_SETTINGS["dqn"], "learning_starts", 16)
    config = TrainAgentConfig(
        algo="dqn", obs="graph", total_timesteps=60, n_envs=1, eval_freq=30, eval_episodes=1,
        **{**STABLE_LEARNER, "learning_rate_final": 1e-4}, **TINY,
    )  # fmt: skip
    out = train_agent(config, tmp_path / "run", progress=False, vec_env="dummy", snapshots=True)
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == ["000030", "000060"]
    snapshot = SB3Agent(snapshot_dir(out, 30))
    assert snapshot.recipe["checkpoint"] == "snapshot" and snapshot.recipe["timesteps"] == 30
    assert isinstance(snapshot.model, DoubleDQN) and snapshot.run_config == config
    final = SB3Agent(out)
    assert final.recipe["algorithm_arguments"]["algorithm"]["class"] == "agents.dqn.DoubleDQN"
    # one snapshot per curve row, each the model that row evaluated (the last one is taken
    # before SB3's last gradient step of the run, so it is not bit-identical to the final model)
    rows = (out / "curve.csv").read_text().splitlines()[1:]
    assert [int(row.split(",")[0]) for row in rows] == [30, 60]
    later = SB3Agent(snapshot_dir(out, 60)).model.policy.parameters()
    assert any(
        not torch.equal(a, b)
        for a, b in zip(snapshot.model.policy.parameters(), later, strict=True)
    )  # it learned in between
    # a run without --snapshots keeps none
    plain = dataclasses.replace(config, double_q=False)
    train_agent(plain, tmp_path / "plain", progress=False, vec_env="dummy")
    assert not (tmp_path / "plain" / "snapshots").exists()


def test_validation_chooses_by_return_then_collisions_then_the_later_snapshot() -> None:
    validate = _validate_module()
    row = {"mean_return": 20.0, "collision_rate": 0.3}
    assert validate.choose({10: {**row, "mean_return": 21.0}, 20: row}) == 10
    assert validate.choose({10: row, 20: {**row, "collision_rate": 0.1}}) == 20
    assert validate.choose({10: row, 20: dict(row)}) == 20
    with pytest.raises(ValueError, match="no validated snapshot"):
        validate.choose({})


def test_validation_summarises_rows_and_names_snapshots_by_path(tmp_path: Path) -> None:
    validate = _validate_module()

    def row(agent, episode, status="ok", ret=10.0, collided=False, near=1.0, speed=20.0):
        return {"agent": agent, "env": "e", "density": 2.0, "episode": episode, "status": status,
                "episode_return": ret, "collided": collided, "near_misses_per_km": near,
                "mean_speed": speed}  # fmt: skip

    rows = [
        row("a", 0, ret=10.0, collided=True), row("a", 1, ret=20.0, near=3.0, speed=24.0),
        row("a", 2, status="failed"), row("b", 0), row("b", 1), row("b", 2, ret=99.0),
    ]  # fmt: skip
    summary = validate.summarise(rows)
    assert summary["a"] == {
        "episodes": 2, "failed": 1, "mean_return": 15.0, "collision_rate": 0.5,
        "near_misses_per_km": 2.0, "mean_speed": 22.0,
    }  # fmt: skip
    # episode 2 failed for a: b is ranked without it too
    assert summary["b"]["episodes"] == 2 and summary["b"]["mean_return"] == 10.0
    with pytest.raises(FileNotFoundError, match="train the run with `train-agent --snapshots`"):
        validate.agent_spec(tmp_path, 10_000)
    (snapshot_dir(tmp_path, 10_000)).mkdir(parents=True)
    (snapshot_dir(tmp_path, 10_000) / "config.json").write_text("{}")
    spec = validate.agent_spec(tmp_path, 10_000)
    assert spec.startswith("agents.rl:SB3Agent?path=") and spec.endswith("snapshots/010000")


def test_a_different_validated_choice_is_not_overwritten_silently(tmp_path: Path) -> None:
    validate = _validate_module()
    for steps in (10_000, 18_000):
        directory = snapshot_dir(tmp_path, steps)
        directory.mkdir(parents=True)
        (directory / "config.json").write_text(json.dumps({"timesteps": steps}))
        (directory / "policy.safetensors").write_bytes(str(steps).encode())
    target = validate.copy_validated(tmp_path, 10_000)
    assert json.loads((target / "config.json").read_text())["timesteps"] == 10_000
    assert validate.copy_validated(tmp_path, 10_000) == target  # the same choice: a no-op
    with pytest.raises(FileExistsError, match="pass --replace"):
        validate.copy_validated(tmp_path, 18_000)
    validate.copy_validated(tmp_path, 18_000, replace=True)
    assert (target / "policy.safetensors").read_bytes() == b"18000"


def test_the_monitor_logs_whether_each_training_episode_crashed(tmp_path: Path) -> None:
    from agents.rl import training_curve, training_envs

    config = TrainAgentConfig(algo="dqn", obs="kinematics", n_envs=1, **TINY)
    venv, eval_env = training_envs(config, tmp_path, vec_env="dummy")
    eval_env.close()
    crashes = []
    try:
        venv.reset()
        while len(crashes) < 3:
            _, _, dones, infos = venv.step(np.array([3]))  # FASTER, always
            if dones[0]:
                crashes.append(bool(infos[0]["crashed"]))
    finally:
        venv.close()
    log = tmp_path / "monitor" / "env0.monitor.csv"
    assert log.read_text().splitlines()[1] == "r,l,t,crashed"
    curve = training_curve(tmp_path)
    assert list(curve["train_crashed"]) == [float(c) for c in crashes]
    # a log written before the column: read without it, and a resumed run appends in its format
    lines = log.read_text().splitlines()
    old = [lines[0], "r,l,t"] + [line.rsplit(",", 1)[0] for line in lines[2:]]
    log.write_text("\n".join(old) + "\n")
    assert "train_crashed" not in training_curve(tmp_path)
    assert len(training_curve(tmp_path)["train_return"]) == 3
    venv, eval_env = training_envs(config, tmp_path, vec_env="dummy", append=True)
    venv.close()
    eval_env.close()
    assert log.read_text().splitlines()[1] == "r,l,t"


def test_a_model_is_saved_only_under_a_recipe_that_rebuilds_its_own_class(tmp_path: Path) -> None:
    from stable_baselines3 import DQN

    from agents.agent_files import save_agent

    kwargs = {"learning_starts": 0, "buffer_size": 100, "policy_kwargs": {"net_arch": [8]}}
    plain = dataclasses.asdict(TrainAgentConfig(algo="dqn"))
    double = {**plain, "double_q": True}
    cases = (
        (DoubleDQN("MlpPolicy", _Box(), **kwargs), plain, "trains a DQN; got a DoubleDQN"),
        (DQN("MlpPolicy", _Box(), **kwargs), double, "trains a DoubleDQN; got a DQN"),
    )
    for model, config, message in cases:
        with pytest.raises(TypeError, match=message):
            save_agent(model, tmp_path / "agent", {"config": config})
        assert not (tmp_path / "agent").exists()
