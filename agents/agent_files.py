"""The agent file format: an SB3 policy saved, checked and rebuilt without ever executing code.

A finished agent is a directory holding ``policy.safetensors`` (the SB3 policy's ``state_dict``:
tensors only) and ``config.json`` (JSON data only)::

    {
      "format": "scalenet-sim/sb3-agent", "format_version": 1,
      "weights_file": "policy.safetensors", "weights_sha256": "<hex>",
      "policy": "MultiInputPolicy", "policy_kwargs": {...as data...},
      "hyperparameters": {...every algorithm argument agents.rl._make_model passes...},
      "observation_space": {"type": "Dict", "spaces": {"nodes": {"type": "Box", ...}, ...}},
      "action_space": {"type": "Discrete", "n": 5, "start": 0},
      "config": {...TrainAgentConfig...}, "env_id": ..., "env_kwargs": ..., "wall_s": ...,
      "timesteps": ..., "machine": ..., "versions": ...
    }

:func:`read_agent` (what :class:`agents.rl.SB3Agent` loads with) rebuilds the algorithm from code
(a stand-in env with the recorded spaces) and loads the tensors into its policy. It checks, in
order: the JSON parses; the format and version are ours; the config, policy, hyper-parameters and
spaces are known; the weights' SHA-256 matches; every tensor name, shape and dtype matches the
rebuilt policy; every tensor is finite. Any failure raises :class:`AgentFileError` naming the file
and the field. It never calls ``PPO.load``/``DQN.load`` (which unpickle): a folder holding only
SB3's pickled ``model.zip`` is refused, and :func:`convert_sb3_zip` converts one you trust, once,
explicitly. Spaces are recorded as data by :func:`space_to_json` / :func:`space_from_json`.
"""

from __future__ import annotations

import io
import json
import os
import pickle  # for its exception type only: this module never calls pickle itself
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from safetensors.torch import save

from agents.rl_config import (
    TrainAgentConfig,
    describe_policy_kwargs,
    hyperparameters,
    model_class,
    run_policy_kwargs,
)
from scalenet_sim.checkpoint import (
    check_format,
    check_weights_fields,
    read_weights,
    sha256_file,
)

__all__ = [
    "AGENT_FORMAT",
    "AGENT_FORMAT_VERSION",
    "CONFIG_FILE",
    "LEGACY_MODEL_FILE",
    "POLICY_FILE",
    "AgentFileError",
    "convert_sb3_zip",
    "legacy_error",
    "read_agent",
    "save_agent",
    "sha256_file",
    "space_from_json",
    "space_to_json",
]


AGENT_FORMAT = "scalenet-sim/sb3-agent"
AGENT_FORMAT_VERSION = 1
POLICY_FILE = "policy.safetensors"
CONFIG_FILE = "config.json"
LEGACY_MODEL_FILE = "model.zip"  # SB3's pickled zip: refused by SB3Agent


class AgentFileError(ValueError):
    """An agent or resume file that is refused: missing, foreign, corrupt, tampered or pickled."""


_BOX_DTYPES = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool")
_MAX_SPACE_SIZE = 1_000_000  # elements of one space: far above any observation here


def _bound_to_json(bound: np.ndarray) -> Any:
    """A Box bound as JSON: the smallest trailing block it broadcasts from; ±inf as strings."""
    for k in range(bound.ndim, -1, -1):
        block = bound[(0,) * k]
        if np.array_equal(np.broadcast_to(block, bound.shape), bound):
            break

    def encode(value: Any) -> Any:
        if isinstance(value, list):
            return [encode(v) for v in value]
        if isinstance(value, float) and np.isinf(value):
            return "inf" if value > 0 else "-inf"
        return value

    return encode(np.asarray(block).tolist())


def space_to_json(space: spaces.Space) -> dict[str, Any]:
    """A Dict / Box / Discrete / MultiBinary space as JSON data (see :func:`space_from_json`)."""
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": {k: space_to_json(v) for k, v in space.spaces.items()}}
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": _bound_to_json(space.low),
            "high": _bound_to_json(space.high),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.MultiBinary):
        n = space.n
        return {"type": "MultiBinary", "n": int(n) if np.ndim(n) == 0 else [int(v) for v in n]}
    raise TypeError(f"cannot record a {type(space).__name__} space as JSON")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def space_from_json(data: Any, source: str, field: str) -> spaces.Space:
    """Rebuild a space from :func:`space_to_json`'s data, checking every entry.

    Raises:
        AgentFileError: naming ``source`` and the field at fault.
    """

    def fail(sub: str, why: str) -> AgentFileError:
        return AgentFileError(f"{source}: field {sub!r} {why}")

    if not isinstance(data, dict):
        raise fail(field, f"must be an object describing a space; got {data!r}")
    kind = data.get("type")
    if kind == "Dict":
        members = data.get("spaces")
        if not isinstance(members, dict) or not members:
            raise fail(f"{field}.spaces", "must be a non-empty object")
        built = {}
        for key, value in members.items():
            if isinstance(value, dict) and value.get("type") == "Dict":
                raise fail(f"{field}.spaces.{key}", "is a nested Dict (SB3 policies take none)")
            built[key] = space_from_json(value, source, f"{field}.spaces.{key}")
        return spaces.Dict(built)
    if kind == "Box":
        shape = data.get("shape")
        if not isinstance(shape, list) or not all(_is_int(n) and n > 0 for n in shape):
            raise fail(f"{field}.shape", f"must be a list of positive integers; got {shape!r}")
        if int(np.prod(shape)) > _MAX_SPACE_SIZE:
            raise fail(f"{field}.shape", f"is {shape}: over {_MAX_SPACE_SIZE} elements")
        dtype = data.get("dtype")
        if dtype not in _BOX_DTYPES:
            raise fail(f"{field}.dtype", f"is {dtype!r}; expected one of {list(_BOX_DTYPES)}")
        bounds = []
        for name in ("low", "high"):
            value = data.get(name)

            def decode(v: Any, name: str = name) -> Any:
                if isinstance(v, list):
                    return [decode(x) for x in v]
                if v in ("inf", "-inf"):
                    return float(v)
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise fail(f"{field}.{name}", f"holds {v!r}; expected numbers, 'inf', '-inf'")
                return v

            numbers = decode(value)
            try:
                array = np.broadcast_to(np.asarray(numbers, np.float64), tuple(shape))
            except ValueError:
                raise fail(
                    f"{field}.{name}", f"does not broadcast to shape {shape}: {value!r}"
                ) from None
            if np.isnan(array).any():
                raise fail(f"{field}.{name}", "holds NaN")
            bounds.append(array.astype(dtype) if np.dtype(dtype).kind == "f" else array)
        if (bounds[0] > bounds[1]).any():
            raise fail(field, "has low above high")
        try:
            return spaces.Box(bounds[0], bounds[1], tuple(shape), np.dtype(dtype))
        except (ValueError, TypeError, AssertionError) as error:
            raise fail(field, f"is not a valid Box: {error}") from None
    if kind == "Discrete":
        n, start = data.get("n"), data.get("start", 0)
        if not _is_int(n) or n < 1 or not _is_int(start):
            raise fail(
                field, f"must have a positive integer 'n' and an integer 'start'; got {data}"
            )
        return spaces.Discrete(n, start=start)
    if kind == "MultiBinary":
        n = data.get("n")
        shape = [n] if _is_int(n) else n
        if not isinstance(shape, list) or not shape or not all(_is_int(v) and v > 0 for v in shape):
            raise fail(f"{field}.n", f"must be a positive integer or a list of them; got {n!r}")
        if int(np.prod(shape)) > _MAX_SPACE_SIZE:
            raise fail(f"{field}.n", f"is {n}: over {_MAX_SPACE_SIZE} elements")
        return spaces.MultiBinary(n)
    raise fail(f"{field}.type", f"is {kind!r}; expected 'Dict', 'Box', 'Discrete' or 'MultiBinary'")


class _SpacesEnv(gym.Env):
    """A stand-in env that only carries the recorded spaces: SB3 builds an algorithm from one."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        """A sample of the observation space (never used to act)."""
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """A sample of the observation space, no reward, and the end of the episode."""
        return self.observation_space.sample(), 0.0, True, False, {}


def _build_model(
    config: TrainAgentConfig,
    hyperparameters: dict[str, Any],
    observation_space: spaces.Space,
    action_space: spaces.Space,
) -> Any:
    """The SB3 algorithm, rebuilt from code, with fresh weights (torch's global RNG untouched)."""
    arguments = dict(hyperparameters)
    if config.algo == "dqn":
        arguments["buffer_size"] = 1  # the replay buffer is not part of an agent that only acts
    with torch.random.fork_rng(devices=[]):
        return model_class(config)(
            policy="MultiInputPolicy",
            env=_SpacesEnv(observation_space, action_space),
            policy_kwargs=run_policy_kwargs(config),
            device="cpu",
            verbose=0,
            **arguments,
        )


def save_agent(
    model: Any, directory: str | os.PathLike, recipe: dict[str, Any], *, overwrite: bool = False
) -> Path:
    """Write a trained SB3 model as an agent: ``policy.safetensors`` + ``config.json``.

    Args:
        model: the PPO/DQN model (its policy, spaces and algorithm must be the recipe's).
        directory: target directory (created).
        recipe: provenance, with at least ``config`` (the :class:`TrainAgentConfig` as a dict);
            written into ``config.json`` beside the fields needed to rebuild the model.
        overwrite: replace an agent already in ``directory``.

    Returns:
        The directory.
    """
    directory = Path(directory)
    config = TrainAgentConfig.from_dict(recipe["config"])
    expected = model_class(config)
    # exactly the recipe's class: a DoubleDQN is a DQN, but a recipe without double_q would
    # rebuild it as SB3's DQN and train it on with another target
    if type(model) is not expected:
        raise TypeError(
            f"recipe says algo {config.algo!r} (double_q={config.double_q}), which trains a "
            f"{expected.__name__}; got a {type(model).__name__} model"
        )
    config_path, weights_path = directory / CONFIG_FILE, directory / POLICY_FILE
    if not overwrite and weights_path.exists():
        raise FileExistsError(f"{weights_path} exists; pass overwrite=True to replace it")
    directory.mkdir(parents=True, exist_ok=True)
    # clones: SB3 registers one shared features extractor under several names, and safetensors
    # stores no shared memory
    tensors = {
        k: v.detach().cpu().clone().contiguous() for k, v in model.policy.state_dict().items()
    }
    # temporary names, then renames: an interrupted save never leaves a half agent
    # (written as bytes: safetensors' own writer makes files only their owner can read)
    tmp_weights = weights_path.with_name(POLICY_FILE + ".tmp")
    tmp_weights.write_bytes(save(tensors))
    document = {
        "format": AGENT_FORMAT,
        "format_version": AGENT_FORMAT_VERSION,
        "weights_file": POLICY_FILE,
        "weights_sha256": sha256_file(tmp_weights),
        **{k: v for k, v in recipe.items() if k not in _AGENT_FIELDS},
        "policy": "MultiInputPolicy",
        "policy_kwargs": describe_policy_kwargs(config),
        "hyperparameters": hyperparameters(config),
        "observation_space": space_to_json(model.observation_space),
        "action_space": space_to_json(model.action_space),
    }
    tmp_config = config_path.with_name(CONFIG_FILE + ".tmp")
    tmp_config.write_text(json.dumps(document, indent=2) + "\n")
    os.replace(tmp_weights, weights_path)
    os.replace(tmp_config, config_path)
    return directory


#: Fields of ``config.json`` that :func:`save_agent` writes itself (never taken from a recipe).
_AGENT_FIELDS = (
    "format",
    "format_version",
    "weights_file",
    "weights_sha256",
    "policy",
    "policy_kwargs",
    "hyperparameters",
    "observation_space",
    "action_space",
)


def legacy_error(zip_path: Path) -> AgentFileError:
    """Why a pickled SB3 zip is not loaded, and how to convert one you trust."""
    return AgentFileError(
        f"{zip_path}: a Stable-Baselines3 zip, which holds pickled Python objects — loading it "
        "could run any code its author put in it, so SB3Agent does not load it. Agents load from "
        f"{POLICY_FILE} + {CONFIG_FILE} (tensors and JSON data only). If you trust this file (you "
        'trained it yourself), convert it once: python -c "from agents.rl import '
        f"convert_sb3_zip; convert_sb3_zip('{zip_path}', trust=True)\""
    )


def read_agent(directory: Path) -> tuple[dict[str, Any], Any]:
    """Check an agent directory's files and rebuild its model: ``(document, model)``.

    The checks, in order, are those the module docstring lists; the first that fails raises.

    Raises:
        AgentFileError: naming the file and the field at fault.
    """
    config_path = directory / CONFIG_FILE
    document = _read_document(directory)
    config = _recorded_config(document, config_path)
    hyperparameters, observation_space, action_space = _recorded_policy(
        document, config, config_path
    )
    weights_file = check_weights_fields(document, config_path, "agent", error=AgentFileError)
    try:
        model = _build_model(config, hyperparameters, observation_space, action_space)
    except (KeyError, ValueError, TypeError, AssertionError) as error:
        raise AgentFileError(
            f"{config_path}: the recorded spaces and hyper-parameters do not build a "
            f"{config.algo} {config.obs!r} policy: {error!r}"
        ) from None
    tensors = read_weights(
        directory / weights_file,
        document["weights_sha256"],
        model.policy.state_dict(),
        f"the {config.algo} {config.obs!r} policy that {config_path} describes",
        config_path,
        error=AgentFileError,
        expected_by="the policy has",
    )
    model.policy.load_state_dict(tensors, strict=True)
    model.policy.set_training_mode(False)
    return document, model


def _read_document(directory: Path) -> dict[str, Any]:
    """``config.json`` parsed, once it is known to be this format at this version."""
    config_path = directory / CONFIG_FILE
    try:
        document = json.loads(config_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise AgentFileError(f"{config_path}: not valid JSON ({error})") from None
    legacy = (directory / LEGACY_MODEL_FILE).exists() and not (directory / POLICY_FILE).exists()
    foreign = not isinstance(document, dict) or document.get("format") != AGENT_FORMAT
    if foreign and legacy:
        raise legacy_error(directory / LEGACY_MODEL_FILE)
    check_format(
        document, config_path, AGENT_FORMAT, AGENT_FORMAT_VERSION, "agent", error=AgentFileError
    )
    return document


def _recorded_config(document: dict[str, Any], config_path: Path) -> TrainAgentConfig:
    """The run config of the recipe, and (unless ``kinematics``) the predictor it trained with."""
    recorded = document.get("config")
    try:
        if not isinstance(recorded, dict):
            raise TypeError("it must be an object")
        config = TrainAgentConfig.from_dict(recorded)
    except (TypeError, ValueError) as error:
        raise AgentFileError(
            f"{config_path}: field 'config' is not a run config: {error}"
        ) from None
    if config.obs != "kinematics":
        predictor = (document.get("env_kwargs") or {}).get("predictor")
        if not isinstance(predictor, str):
            raise AgentFileError(
                f"{config_path}: field 'env_kwargs.predictor' must name the predictor the "
                f"{config.obs!r} policy was trained with; got {predictor!r}"
            )
    return config


def _recorded_policy(
    document: dict[str, Any], config: TrainAgentConfig, config_path: Path
) -> tuple[dict[str, Any], spaces.Dict, spaces.Discrete]:
    """``(hyper-parameters, observation space, action space)``, each checked against the code."""
    if document.get("policy") != "MultiInputPolicy":
        raise AgentFileError(
            f"{config_path}: field 'policy' is {document.get('policy')!r}, expected "
            "'MultiInputPolicy'"
        )
    expected_kwargs = json.loads(json.dumps(describe_policy_kwargs(config)))
    if document.get("policy_kwargs") != expected_kwargs:
        raise AgentFileError(
            f"{config_path}: field 'policy_kwargs' is {document.get('policy_kwargs')!r}; this "
            f"version of agents.rl builds {expected_kwargs!r} for obs {config.obs!r}"
        )
    recorded = document.get("hyperparameters")
    names = set(hyperparameters(config))
    if (
        not isinstance(recorded, dict)
        or set(recorded) != names
        or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
            for v in recorded.values()
        )
    ):
        raise AgentFileError(
            f"{config_path}: field 'hyperparameters' must give a finite number for each of "
            f"{sorted(names)} ({config.algo}); got {recorded!r}"
        )
    observation_space = space_from_json(
        document.get("observation_space"), str(config_path), "observation_space"
    )
    action_space = space_from_json(document.get("action_space"), str(config_path), "action_space")
    if not isinstance(observation_space, spaces.Dict):
        raise AgentFileError(f"{config_path}: field 'observation_space' must be a Dict space")
    if not isinstance(action_space, spaces.Discrete):
        raise AgentFileError(f"{config_path}: field 'action_space' must be a Discrete space")
    return recorded, observation_space, action_space


def convert_sb3_zip(path: str | os.PathLike, *, trust: bool = False) -> Path:
    """One-off: turn a trusted SB3 ``model.zip`` (``config.json`` recipe beside it) into an agent.

    Reads only the zip's ``policy.pth`` member (a plain ``state_dict``), with
    ``torch.load(weights_only=True)`` — torch's restricted unpickler, which accepts tensors and
    plain containers only — and never the ``data`` member, whose values are cloudpickled. The
    spaces come from making the recipe's env (``env_id``, ``env_kwargs``), the hyper-parameters
    from its ``config``; every recipe field is kept. Writes ``policy.safetensors`` and rewrites
    ``config.json`` in the zip's directory; the zip itself is left for you to delete.

    Args:
        path: the ``model.zip``, or the directory holding it.
        trust: must be True: you state that the file is yours (a weights-only unpickler is
            still a parser of an untrusted format).

    Returns:
        The agent directory.
    """
    path = Path(path)
    zip_path = path / LEGACY_MODEL_FILE if path.is_dir() else path
    directory = zip_path.parent
    if not trust:
        raise AgentFileError(
            f"{zip_path}: convert_sb3_zip reads a pickle-based file; pass trust=True to state that "
            "you trust it (you trained it yourself)"
        )
    if (directory / POLICY_FILE).exists():
        raise FileExistsError(f"{directory / POLICY_FILE} exists: converted already")
    recipe = json.loads((directory / CONFIG_FILE).read_text())
    config = TrainAgentConfig.from_dict(recipe["config"])
    try:
        with zipfile.ZipFile(zip_path) as archive:
            state = torch.load(
                io.BytesIO(archive.read("policy.pth")), map_location="cpu", weights_only=True
            )
            data = json.loads(archive.read("data"))  # plain JSON; cloudpickled values unread
    except (
        KeyError,
        OSError,
        EOFError,
        RuntimeError,
        ValueError,
        pickle.UnpicklingError,
        zipfile.BadZipFile,
    ) as error:
        raise AgentFileError(
            f"{zip_path}: not a Stable-Baselines3 zip whose policy.pth holds only tensors "
            f"({type(error).__name__}: {error})"
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise AgentFileError(f"{zip_path}: policy.pth is not a state_dict of tensors")
    data = data if isinstance(data, dict) else {}
    recorded = {k: data.get(k) for k in hyperparameters(config)}
    differ = {
        k: (v, hyperparameters(config)[k])
        for k, v in recorded.items()
        if isinstance(v, int | float) and v != hyperparameters(config)[k]
    }
    if differ:
        raise AgentFileError(
            f"{zip_path}: hyper-parameters (zip, recipe) differ from {directory / CONFIG_FILE}: "
            f"{differ}"
        )
    import scalenet_sim  # noqa: F401  (registers the ids)

    env = gym.make(recipe["env_id"], **recipe["env_kwargs"])
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    model = _build_model(config, hyperparameters(config), observation_space, action_space)
    try:
        model.policy.load_state_dict(state, strict=True)
    except RuntimeError as error:
        raise AgentFileError(
            f"{zip_path}: policy.pth does not fit the policy {directory / CONFIG_FILE} describes "
            f"({error})"
        ) from None
    model.num_timesteps = int(recipe.get("timesteps", data.get("num_timesteps", 0)))
    extra = {"converted_from": {"file": zip_path.name, "sha256": sha256_file(zip_path)}}
    return save_agent(model, directory, {**recipe, **extra})
