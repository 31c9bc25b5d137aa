"""Agent files never execute code: SB3Agent, resume checkpoints, the shipped agents (issue #12).

Every fault here is a real file: a pickle whose unpickling would create a marker file, a
safetensors file with a byte changed, a NaN, a wrong shape, a checkpoint signed with another
user's key. Each test is seconds: tiny models on stand-in envs, no highway-env episode.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import io
import json
import pathlib
import pickle
import shutil
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from safetensors.torch import load_file, save_file

import agents
from agents.rl import (
    SHIPPED_AGENTS,
    AgentFileError,
    SB3Agent,
    TrainAgentConfig,
    _make_model,
    convert_sb3_zip,
    finalize_agent,
    resume_key_path,
    save_agent,
    save_checkpoint,
    space_from_json,
    space_to_json,
    train_agent,
    trust_checkpoint,
    verify_checkpoint,
)


@pytest.fixture(autouse=True)
def _state_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """This test's own resume key, never the user's."""
    state = tmp_path / "state"
    monkeypatch.setenv("SCALENET_SIM_STATE_DIR", str(state))
    return state


# ---------------------------------------------------------------------- crafted files


class _Touch:
    """Unpickling this creates ``marker``: what a malicious pickle would do, harmlessly."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def _evil_pickle(marker: Path) -> bytes:
    return pickle.dumps(_Touch(marker))


def _evil_sb3_zip(path: Path, marker: Path) -> Path:
    """An SB3-shaped zip: a cloudpickled payload in ``data``, a pickle as ``policy.pth``."""
    payload = base64.b64encode(_evil_pickle(marker)).decode()
    data = {"policy_class": {":type:": "<class 'type'>", ":serialized:": payload}}
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps(data))
        archive.writestr("policy.pth", _evil_pickle(marker))
        archive.writestr("_stable_baselines3_version", "2.9.2")
    return path


def test_the_crafted_files_really_run_code_when_unpickled(tmp_path: Path) -> None:
    """The payloads are live: SB3's own load and pickle run them (so refusing them matters)."""
    from stable_baselines3 import PPO

    marker = tmp_path / "ran"
    pickle.loads(_evil_pickle(marker))
    assert marker.exists()
    marker.unlink()
    with pytest.raises(Exception):  # noqa: B017 (any failure after the payload ran)
        PPO.load(_evil_sb3_zip(tmp_path / "model.zip", marker), device="cpu")
    assert marker.exists(), "PPO.load unpickles the zip's data"


def _old_style_recipe() -> dict[str, Any]:
    """A recipe as train_agent wrote it before policy.safetensors (no format fields)."""
    recipe = json.loads((SHIPPED_AGENTS / "ppo" / "config.json").read_text())
    keep = ("config", "env_id", "env_kwargs", "wall_s", "timesteps", "machine", "versions")
    return {k: recipe[k] for k in keep}


def test_sb3agent_refuses_a_pickled_model_zip_and_runs_none_of_it(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    run = tmp_path / "run"
    run.mkdir()
    _evil_sb3_zip(run / "model.zip", marker)
    # a zip alone, a zip with the old recipe, and the zip named directly
    with pytest.raises(AgentFileError, match=r"model\.zip: a Stable-Baselines3 zip.*pickled"):
        SB3Agent(run)
    (run / "config.json").write_text(json.dumps(_old_style_recipe()))
    for path in (run, run / "model.zip", run / "config.json"):
        with pytest.raises(AgentFileError, match=r"convert_sb3_zip\(.*trust=True\)"):
            SB3Agent(path)
    # the documented conversion needs an explicit trust=True, and never unpickles data
    with pytest.raises(AgentFileError, match="trust=True"):
        convert_sb3_zip(run)
    with pytest.raises(AgentFileError, match=r"policy\.pth holds only tensors.*Unpickling"):
        convert_sb3_zip(run, trust=True)
    assert not marker.exists()


@pytest.fixture
def agent_dir(tmp_path: Path) -> Path:
    """A copy of the shipped ``ppo`` agent to break."""
    target = tmp_path / "agent"
    target.mkdir()
    for name in ("config.json", "policy.safetensors"):
        shutil.copy(SHIPPED_AGENTS / "ppo" / name, target / name)
    return target


def _edit(directory: Path, **fields: Any) -> None:
    path = directory / "config.json"
    document = json.loads(path.read_text())
    document.update(fields)
    path.write_text(json.dumps(document))


def _rewrite_weights(directory: Path, tensors: dict[str, torch.Tensor]) -> None:
    """New weights with a matching SHA-256, so that the tensor checks are what is tested."""
    save_file(tensors, str(directory / "policy.safetensors"))
    digest = hashlib.sha256((directory / "policy.safetensors").read_bytes()).hexdigest()
    _edit(directory, weights_sha256=digest)


def test_a_pickle_in_place_of_the_weights_is_refused_and_not_run(agent_dir: Path) -> None:
    marker = agent_dir / "ran"
    (agent_dir / "policy.safetensors").write_bytes(_evil_pickle(marker))
    with pytest.raises(AgentFileError, match="weights_sha256"):
        SB3Agent(agent_dir)
    _edit(agent_dir, weights_sha256=hashlib.sha256(_evil_pickle(marker)).hexdigest())
    with pytest.raises(AgentFileError, match="not a readable safetensors file"):
        SB3Agent(agent_dir)
    assert not marker.exists()


def test_a_changed_byte_in_the_weights_fails_the_digest(agent_dir: Path) -> None:
    SB3Agent(agent_dir)  # intact: loads
    weights = agent_dir / "policy.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0x01
    weights.write_bytes(bytes(data))
    with pytest.raises(
        AgentFileError, match=r"policy\.safetensors: SHA-256 does not match field 'weights_sha256'"
    ):
        SB3Agent(agent_dir)


def test_a_nan_weight_is_refused_naming_the_tensor(agent_dir: Path) -> None:
    tensors = load_file(str(agent_dir / "policy.safetensors"))
    tensors["action_net.weight"][2, 7] = float("nan")
    _rewrite_weights(agent_dir, tensors)
    nan = r"tensor 'action_net\.weight' holds 1 non-finite value\(s\) \(NaN or ±inf\)"
    with pytest.raises(AgentFileError, match=nan):
        SB3Agent(agent_dir)


def test_a_wrong_shape_or_a_missing_tensor_is_refused(agent_dir: Path) -> None:
    tensors = load_file(str(agent_dir / "policy.safetensors"))
    good = dict(tensors)
    tensors["action_net.weight"] = tensors["action_net.weight"][:4].clone()
    _rewrite_weights(agent_dir, tensors)
    with pytest.raises(
        AgentFileError,
        match=r"tensor 'action_net\.weight' has shape \(4, 256\).*policy has \(5, 256\)",
    ):
        SB3Agent(agent_dir)
    del good["value_net.bias"]
    _rewrite_weights(agent_dir, good)
    with pytest.raises(AgentFileError, match=r"missing \['value_net\.bias'\]"):
        SB3Agent(agent_dir)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"format": "something-else"}, "field 'format' is 'something-else'"),
        ({"format_version": 2}, "field 'format_version' is 2"),
        ({"config": {"algo": "sac"}}, "field 'config'.*algo must be one of"),
        ({"config": {"obs": "pixels"}}, "field 'config'.*obs must be one of"),
        ({"policy": "CnnPolicy"}, "field 'policy' is 'CnnPolicy'"),
        ({"policy_kwargs": {"net_arch": [8]}}, "field 'policy_kwargs'"),
        ({"hyperparameters": {"learning_rate": 1e-3}}, "field 'hyperparameters'"),
        ({"weights_file": "../model.zip"}, "field 'weights_file'"),
        ({"weights_sha256": None}, "field 'weights_sha256'"),
        ({"action_space": {"type": "Box"}}, "field 'action_space.shape'"),
        ({"observation_space": {"type": "Discrete", "n": 5}}, "'observation_space' must be a Dict"),
    ],
)
def test_every_recipe_field_is_checked(agent_dir: Path, fields: dict, message: str) -> None:
    document = json.loads((agent_dir / "config.json").read_text())
    if "config" in fields:
        fields = {"config": {**document["config"], **fields["config"]}}
    if "hyperparameters" in fields:  # an argument the recipe has no business passing
        fields = {"hyperparameters": {**document["hyperparameters"], "device": "cuda"}}
    _edit(agent_dir, **fields)
    with pytest.raises(AgentFileError, match=message):
        SB3Agent(agent_dir)


def test_a_corrupt_recipe_or_space_is_refused_naming_the_field(agent_dir: Path) -> None:
    path = agent_dir / "config.json"
    document = json.loads(path.read_text())
    path.write_text(path.read_text()[:-20])
    with pytest.raises(AgentFileError, match=r"config\.json: not valid JSON"):
        SB3Agent(agent_dir)
    nodes = document["observation_space"]["spaces"]["nodes"]
    for key, value, message in [
        ("dtype", "object", r"observation_space\.spaces\.nodes\.dtype"),
        ("low", [1.0, 2.0, 3.0], r"observation_space\.spaces\.nodes\.low.*does not broadcast"),
        ("high", "__import__('os')", r"observation_space\.spaces\.nodes\.high.*holds"),
        ("shape", [10**9], r"observation_space\.spaces\.nodes\.shape.*over"),
    ]:
        broken = json.loads(json.dumps(document))
        broken["observation_space"]["spaces"]["nodes"] = {**nodes, key: value}
        path.write_text(json.dumps(broken))
        with pytest.raises(AgentFileError, match=message):
            SB3Agent(agent_dir)


def test_spaces_round_trip_through_json() -> None:
    space = spaces.Dict(
        {
            "a": spaces.Box(-np.inf, np.inf, (2, 3), np.float32),
            "b": spaces.Box(np.array([0.0, -1.0]), np.array([1.0, 5.5]), (2,), np.float64),
            "c": spaces.MultiBinary((2, 4)),
            "d": spaces.Box(0, 255, (4, 4), np.uint8),
        }
    )
    data = json.loads(json.dumps(space_to_json(space)))
    assert space_from_json(data, "x", "space") == space
    action = spaces.Discrete(5, start=1)
    assert space_from_json(space_to_json(action), "x", "action") == action


# ---------------------------------------------------------------------- resume checkpoints


def _tiny_dqn() -> Any:
    from stable_baselines3 import DQN

    model = DQN("MlpPolicy", "CartPole-v1", buffer_size=64, learning_starts=0, seed=0, device="cpu")
    model.learn(32)
    return model


def test_a_checkpoint_this_user_wrote_verifies_and_loads(tmp_path: Path, _state_dir: Path) -> None:
    from stable_baselines3 import DQN

    model = _tiny_dqn()
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint(model, run / "checkpoint.zip")
    key = resume_key_path()
    assert key.parent == _state_dir and key.stat().st_mode & 0o777 == 0o600
    assert sorted(p.name for p in run.iterdir()) == [
        "checkpoint.json",
        "checkpoint.zip",
        "replay_buffer.pkl",
    ]
    trusted = verify_checkpoint(run)
    loaded = DQN.load(io.BytesIO(trusted["checkpoint.zip"]), device="cpu")
    loaded.load_replay_buffer(io.BytesIO(trusted["replay_buffer.pkl"]))
    assert loaded.num_timesteps == model.num_timesteps == 32
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    save_checkpoint(model, run / "checkpoint.zip")  # a second save, same key, still verifies
    verify_checkpoint(run)


def test_a_pickle_changed_after_it_was_written_is_refused_unrun(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint(_tiny_dqn(), run / "checkpoint.zip")
    (run / "replay_buffer.pkl").write_bytes(_evil_pickle(marker))
    with pytest.raises(AgentFileError, match=r"does not match field 'files\.replay_buffer\.pkl'"):
        verify_checkpoint(run)
    # an edited record (the digest of the new file put in) fails the MAC
    record = json.loads((run / "checkpoint.json").read_text())
    record["files"]["replay_buffer.pkl"] = hashlib.sha256(_evil_pickle(marker)).hexdigest()
    (run / "checkpoint.json").write_text(json.dumps(record))
    with pytest.raises(AgentFileError, match="field 'mac' does not verify"):
        verify_checkpoint(run)
    assert not marker.exists()


def _crafted_run(tmp_path: Path, marker: Path) -> tuple[Path, TrainAgentConfig]:
    """A run folder with a crafted checkpoint.zip + replay_buffer.pkl, as if to be resumed."""
    config = TrainAgentConfig(algo="dqn", obs="kinematics", total_timesteps=96, n_envs=1)
    run = tmp_path / "run"
    run.mkdir()
    _evil_sb3_zip(run / "checkpoint.zip", marker)
    (run / "replay_buffer.pkl").write_bytes(_evil_pickle(marker))
    (run / "train_config.json").write_text(json.dumps(dataclasses.asdict(config)))
    return run, config


def _refused_everywhere(run: Path, config: TrainAgentConfig, message: str) -> None:
    with pytest.raises(AgentFileError, match=message):
        train_agent(config, run, progress=False, vec_env="dummy", resume=True)
    with pytest.raises(AgentFileError, match=message):
        finalize_agent(run)
    assert not (run / "monitor").exists()  # refused before anything was written or started


def test_resume_refuses_an_unsigned_checkpoint(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    run, config = _crafted_run(tmp_path, marker)
    _refused_everywhere(run, config, r"checkpoint\.json: missing.*trust_checkpoint")
    assert not marker.exists()


def test_resume_refuses_a_checkpoint_signed_with_another_users_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, _state_dir: Path
) -> None:
    marker = tmp_path / "ran"
    run, config = _crafted_run(tmp_path, marker)
    monkeypatch.setenv("SCALENET_SIM_STATE_DIR", str(tmp_path / "someone-else"))
    trust_checkpoint(run)  # the author signs the crafted files with their own key
    monkeypatch.setenv("SCALENET_SIM_STATE_DIR", str(_state_dir))
    # this user has never written a checkpoint: no key at all
    _refused_everywhere(run, config, r"resume\.key: missing")
    # this user has a key of their own: the MAC does not verify under it
    (tmp_path / "mine").mkdir()
    save_checkpoint(_tiny_dqn(), tmp_path / "mine" / "checkpoint.zip")
    _refused_everywhere(run, config, "field 'mac' does not verify")
    assert not marker.exists()


def test_a_key_others_can_read_is_refused(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint(_tiny_dqn(), run / "checkpoint.zip")
    resume_key_path().chmod(0o644)
    with pytest.raises(AgentFileError, match=r"resume\.key: .*mode 0600.*0644"):
        verify_checkpoint(run)


# ---------------------------------------------------------------------- shipped agents


def _observations(space: spaces.Dict, n: int, seed: int) -> list[dict[str, np.ndarray]]:
    """``n`` observations drawn from ``space`` (unbounded entries in [-1, 1]), reproducibly."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs = {}
        for key, sub in space.spaces.items():
            if isinstance(sub, spaces.MultiBinary):
                obs[key] = rng.integers(0, 2, sub.shape).astype(sub.dtype)
            else:
                low = np.where(np.isfinite(sub.low), sub.low, -1.0)
                high = np.where(np.isfinite(sub.high), sub.high, 1.0)
                obs[key] = rng.uniform(low, high).astype(sub.dtype)
        out.append(obs)
    return out


#: The deterministic actions of the pickled model.zip each agent was converted from, on
#: ``_observations(space, 300, seed=0)`` (recorded once by hand, before model.zip was deleted).
OLD_MODEL_ACTIONS = {
    "ppo": (
        "4303434433343344443224444433423343244444343342324334434434342404333442442243344042234424"
        "4343430434334043234344042443434344402422234244433223444333244444340224442324024440444424"
        "3324243243443424304444433323403244232434434434333332320443443232444434433333443242444333"
        "222342334444342334442343420334434443"
    ),
    "ppo-pred": (
        "4444444444444444444444444444444444444444444444444444444444443434444444434444444444344344"
        "4444444434444444444344344444444444444344444443444444444444444444444444444444444444444344"
        "4443444434444444443444443443444444444344444344443444344444444343444443434444444444444434"
        "443414444444434444444444444444444444"
    ),
    "dqn-pred-highway": (
        "2333322323232222322323323233222232222232322233432232232423333333322323223332232223223422"
        "2234323332332222222222233233324322223232343222343223242323322342222324223323422223332232"
        "2333324223232233224223324323323322333233232422322424333333333333232334223233222322233323"
        "443222433223422422243232323242242342"
    ),
}


@pytest.mark.parametrize("name", ["ppo", "ppo-pred", "dqn-pred-highway"])
def test_shipped_agent_loads_safely_and_acts_as_its_pickled_original(name: str) -> None:
    directory = SHIPPED_AGENTS / name
    assert not (directory / "model.zip").exists()
    assert not list(directory.glob("*.pkl")) and not list(directory.glob("*.zip"))
    agent = agents.load(name)
    assert isinstance(agent, SB3Agent) and agent.name == name
    assert agent.recipe["timesteps"] > 0 and agent.recipe["wall_s"] > 0
    space = agent.model.observation_space
    observations = _observations(space, 300, seed=0)
    for obs in observations[:3]:
        assert agent.model.action_space.contains(agent.act(obs, {}))
    actions = "".join(str(agent.act(obs, {})) for obs in observations)
    assert actions == OLD_MODEL_ACTIONS[name]


# ---------------------------------------------------------------------- round trip


class _RandomEnv(gym.Env):
    """Random observations of a small ScaleNetObservation-shaped Dict, random rewards."""

    def __init__(self) -> None:
        m, future, channels = 3, 4, 2
        box = spaces.Box
        self.observation_space = spaces.Dict(
            {
                "observation": box(-np.inf, np.inf, (5, 5), np.float32),
                "nodes": box(-50.0, 50.0, (m + 1, 5), np.float32),
                "node_mask": spaces.MultiBinary(m + 1),
                "edges": box(0.0, 1.0, (m + 1, m + 1, channels), np.float32),
                "predictions": box(-50.0, 50.0, (m, future, 2), np.float32),
                "prediction_mask": spaces.MultiBinary(m),
            }
        )
        self.action_space = spaces.Discrete(5)
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self.observation_space.seed(seed)
        self.steps = 0
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        self.steps += 1
        reward = float(self.np_random.normal() + (action == 3))
        return self.observation_space.sample(), reward, False, self.steps >= 8, {}


@pytest.mark.parametrize(
    ("algo", "obs", "steps"),
    [("ppo", "kinematics", 128), ("ppo", "graph+predictions", 128), ("dqn", "graph", 260)],
)
def test_a_freshly_trained_model_round_trips_to_identical_actions(
    tmp_path: Path, algo: str, obs: str, steps: int
) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    config = TrainAgentConfig(algo=algo, obs=obs, predictor="cv", total_timesteps=steps, n_envs=1)
    env = DummyVecEnv([_RandomEnv])
    model = _make_model(config, env, None)  # what train_agent builds, on the stand-in env
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(steps)
    after = model.policy.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before), "training changed nothing"
    recipe = {
        "config": dataclasses.asdict(config),
        "env_id": "test/random",
        "env_kwargs": config.env_kwargs(),
        "wall_s": 1.0,
        "timesteps": int(model.num_timesteps),
    }
    save_agent(model, tmp_path / "agent", recipe)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_agent(model, tmp_path / "agent", recipe)
    agent = SB3Agent(tmp_path / "agent")
    assert agent.recipe["timesteps"] == steps and agent.predictor == (
        None if obs == "kinematics" else "cv"
    )
    assert agent.model.observation_space == model.observation_space
    for name, tensor in agent.model.policy.state_dict().items():
        assert torch.equal(tensor, after[name]), name
    observations = _observations(model.observation_space, 200, seed=1)
    expected = [int(model.predict(o, deterministic=True)[0]) for o in observations]
    assert [agent.act(o, {}) for o in observations] == expected
    # and the raw outputs (logits / Q-values) behind those actions, bit for bit
    batch = {k: np.stack([o[k] for o in observations]) for k in observations[0]}

    def outputs(policy: Any) -> torch.Tensor:
        tensors, _ = policy.obs_to_tensor(batch)
        with torch.no_grad():
            if algo == "dqn":
                return policy.q_net(tensors)
            return policy.get_distribution(tensors).distribution.logits

    theirs = outputs(model.policy)
    assert torch.equal(outputs(agent.model.policy), theirs)
    assert theirs.std(0).min() > 0  # the outputs vary with the observation: not a vacuous check
    env.close()
