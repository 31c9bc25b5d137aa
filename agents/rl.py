"""Stable-Baselines3 agents: a graph-and-prediction features extractor, training, and loading.

Three observation kinds, all read from :class:`envs.ScaleNetObservation`'s Dict observation:

``kinematics``          the wrapped env's own observation (highway-env Kinematics), flattened
``graph``               SCALE-Net's scene graph now: ``nodes``, ``edges``, ``node_mask``
``graph+predictions``   the graph, and every slot's predicted trajectory (``predictions``)

:class:`GraphPredictionExtractor` embeds each slot (its state, and its predicted positions when
asked for), propagates over the normalised edge tensor (one EGCN-style step: a message per edge
channel), and pools with attention from the ego plus a masked max — invariant to the order of
slots 1..M and blind to empty slots.

Agent files never execute code
------------------------------
A finished agent is a directory holding ``policy.safetensors`` (the SB3 policy's ``state_dict``:
tensors only) and ``config.json`` (JSON data only)::

    {
      "format": "scalenet-sim/sb3-agent", "format_version": 1,
      "weights_file": "policy.safetensors", "weights_sha256": "<hex>",
      "policy": "MultiInputPolicy", "policy_kwargs": {...as data...},
      "hyperparameters": {...every algorithm argument _make_model passes...},
      "observation_space": {"type": "Dict", "spaces": {"nodes": {"type": "Box", ...}, ...}},
      "action_space": {"type": "Discrete", "n": 5, "start": 0},
      "config": {...TrainAgentConfig...}, "env_id": ..., "env_kwargs": ..., "wall_s": ...,
      "timesteps": ..., "machine": ..., "versions": ...
    }

:class:`SB3Agent` rebuilds the algorithm from code (a stand-in env with the recorded spaces) and
loads the tensors into its policy. It checks, in order: the JSON parses; the format and version
are ours; the config, policy, hyper-parameters and spaces are known; the weights' SHA-256
matches; every tensor name, shape and dtype matches the rebuilt policy; every tensor is finite.
Any failure raises :class:`AgentFileError` naming the file and the field. It never calls
``PPO.load``/``DQN.load`` (which unpickle): a folder holding only SB3's pickled ``model.zip`` is
refused, and :func:`convert_sb3_zip` converts one you trust, once, explicitly.

Resuming a run is the one place pickles are loaded (SB3's ``checkpoint.zip`` and DQN's
``replay_buffer.pkl``), and only those this user's own training wrote: :func:`save_checkpoint`
records their SHA-256 in ``checkpoint.json`` under an HMAC-SHA256 keyed with a per-user secret
kept outside the run folder (see :func:`resume_key_path`), and :func:`verify_checkpoint` refuses
anything whose MAC or digests do not verify before a byte of it is unpickled.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import hmac
import io
import json
import os
import pickle  # for its exception type only: this module never calls pickle itself
import platform
import secrets
import stat
import time
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from safetensors.torch import save
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from agents.base import AGENT_ENV_CONFIG, BaseAgent
from scalenet_sim.checkpoint import read_weights

__all__ = [
    "AGENT_FORMAT",
    "AGENT_FORMAT_VERSION",
    "OBS_KINDS",
    "POLICY_FILE",
    "SHIPPED_AGENTS",
    "AgentFileError",
    "GraphPredictionExtractor",
    "KinematicsExtractor",
    "SB3Agent",
    "TrainAgentConfig",
    "convert_sb3_zip",
    "finalize_agent",
    "resume_key_path",
    "save_agent",
    "save_checkpoint",
    "space_from_json",
    "space_to_json",
    "train_agent",
    "trust_checkpoint",
    "verify_checkpoint",
]

OBS_KINDS = ("kinematics", "graph", "graph+predictions")
ALGOS = ("ppo", "dqn")
SHIPPED_AGENTS = Path(__file__).resolve().parent / "checkpoints"
_POSITION_SCALE = 50.0  # [m] the sensing radius
_SPEED_SCALE = 30.0  # [m/s]

AGENT_FORMAT = "scalenet-sim/sb3-agent"
AGENT_FORMAT_VERSION = 1
POLICY_FILE = "policy.safetensors"
CONFIG_FILE = "config.json"
LEGACY_MODEL_FILE = "model.zip"  # SB3's pickled zip: refused by SB3Agent
RESUME_FORMAT = "scalenet-sim/sb3-resume"
RESUME_FORMAT_VERSION = 1
CHECKPOINT_FILE = "checkpoint.zip"
REPLAY_BUFFER_FILE = "replay_buffer.pkl"
CHECKPOINT_RECORD = "checkpoint.json"
STATE_DIR_ENV = "SCALENET_SIM_STATE_DIR"


class AgentFileError(ValueError):
    """An agent or resume file that is refused: missing, foreign, corrupt, tampered or pickled."""


class KinematicsExtractor(BaseFeaturesExtractor):
    """The ``kinematics`` kind: the policy sees only ``observation`` (the env's own), flattened."""

    def __init__(self, observation_space: spaces.Dict) -> None:
        inner = observation_space["observation"]
        super().__init__(observation_space, int(np.prod(inner.shape)))

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Flatten ``observation``."""
        return observations["observation"].flatten(1).float()


class GraphPredictionExtractor(BaseFeaturesExtractor):
    """Slot-order-invariant, mask-respecting features of the scene graph and predictions.

    Args:
        observation_space: the wrapper's Dict space.
        features_dim: size of the output.
        hidden: width of the per-vehicle embeddings.
        use_predictions: read ``predictions`` / ``prediction_mask`` (``graph+predictions``).
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        features_dim: int = 128,
        hidden: int = 64,
        use_predictions: bool = True,
    ) -> None:
        super().__init__(observation_space, features_dim)
        for key in ("nodes", "edges", "node_mask", "predictions", "prediction_mask"):
            if key not in observation_space.spaces:
                raise ValueError(
                    f"GraphPredictionExtractor reads the ScaleNetObservation Dict; key {key!r} "
                    f"is missing (got {sorted(observation_space.spaces)})"
                )
        self.use_predictions = use_predictions
        self.slots = observation_space["nodes"].shape[0]
        self.future_steps = observation_space["predictions"].shape[1]
        self.channels = observation_space["edges"].shape[-1]
        width = 5 + 1 + (2 * self.future_steps + 1 if use_predictions else 0)
        self.encoder = nn.Sequential(
            nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )
        self.self_weight = nn.Linear(hidden, hidden)
        self.edge_weight = nn.Linear(self.channels * hidden, hidden, bias=False)
        self.query = nn.Linear(hidden, hidden)
        self.key = nn.Linear(hidden, hidden)
        self.value = nn.Linear(hidden, hidden)
        self.head = nn.Sequential(nn.Linear(3 * hidden, features_dim), nn.ReLU())

    def slot_inputs(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Per-slot input features ``[B, M+1, width]`` (scaled; zero for empty slots)."""
        nodes = obs["nodes"].float()
        scale = nodes.new_tensor(
            [_POSITION_SCALE, _POSITION_SCALE, _SPEED_SCALE, _SPEED_SCALE, np.pi]
        )
        parts = [nodes / scale]
        is_ego = torch.zeros_like(nodes[..., :1])
        is_ego[:, 0] = 1.0
        parts.append(is_ego)
        if self.use_predictions:
            batch = nodes.shape[0]
            future = obs["predictions"].float()  # [B, M, F, 2], ego frame now
            # relative to the slot's position now: the motion it is predicted to make
            motion = (future - nodes[:, 1:, None, :2]) / _POSITION_SCALE
            has = obs["prediction_mask"].float()[..., None]  # [B, M, 1]
            motion = motion.flatten(2) * has
            pad = nodes.new_zeros(batch, 1, motion.shape[-1] + 1)
            parts.append(torch.cat([pad, torch.cat([motion, has], -1)], 1))
        mask = obs["node_mask"].float()[..., None]
        return torch.cat(parts, -1) * mask

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Features ``[B, features_dim]``: embed, one edge-channel message step, pool."""
        mask = obs["node_mask"].float()  # [B, M+1]
        h = self.encoder(self.slot_inputs(obs)) * mask[..., None]
        edges = obs["edges"].float() * mask[:, :, None, None] * mask[:, None, :, None]
        # one message per edge channel: Σ_j E_ij^k h_j, k = 1 … K
        messages = torch.einsum("bijk,bjh->bikh", edges, h).flatten(2)
        h = torch.relu(self.self_weight(h) + self.edge_weight(messages)) * mask[..., None]
        ego, others = h[:, 0], h[:, 1:]
        present = mask[:, 1:] > 0
        logits = torch.einsum("bh,bmh->bm", self.query(ego), self.key(others))
        logits = logits / np.sqrt(h.shape[-1])
        logits = logits.masked_fill(~present, float("-inf"))
        weights = torch.softmax(logits, -1).nan_to_num(0.0)  # no vehicles: zeros
        attended = torch.einsum("bm,bmh->bh", weights, self.value(others))
        pooled = others.masked_fill(~present[..., None], float("-inf")).amax(1)
        pooled = torch.where(present.any(-1, keepdim=True), pooled, torch.zeros_like(pooled))
        return self.head(torch.cat([ego, attended, pooled], -1))


def policy_kwargs(obs: str, features_dim: int = 128) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` selecting the features extractor for an observation kind."""
    if obs not in OBS_KINDS:
        raise ValueError(f"obs must be one of {OBS_KINDS}; got {obs!r}")
    if obs == "kinematics":
        return {"features_extractor_class": KinematicsExtractor, "net_arch": [256, 256]}
    return {
        "features_extractor_class": GraphPredictionExtractor,
        "features_extractor_kwargs": {
            "features_dim": features_dim,
            "use_predictions": obs == "graph+predictions",
        },
        "net_arch": [128, 128],
    }


# ---------------------------------------------------------------------- training


@dataclasses.dataclass
class TrainAgentConfig:
    """One RL training run (recorded as ``config.json`` next to the model).

    Traffic is drawn per episode by :class:`envs.RandomDensity` (``vehicles_count`` and
    ``vehicles_density`` ranges) on ``scalenet_sim/highway-random-density-v0``, with the
    evaluation action set-points (:data:`agents.AGENT_ENV_CONFIG`).
    """

    algo: str = "ppo"
    obs: str = "graph+predictions"
    predictor: str = "scalenet"
    total_timesteps: int = 20_000
    n_envs: int = 2
    seed: int = 0
    duration: int = 30  # [s] episode length
    vehicles_count: tuple[int, int] = (10, 30)
    vehicles_density: tuple[float, float] = (0.5, 2.5)
    eval_freq: int = 2_000  # [steps, all envs together]
    eval_episodes: int = 5
    learning_rate: float = 5e-4
    gamma: float = 0.8
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}; got {self.algo!r}")
        if self.obs not in OBS_KINDS:
            raise ValueError(f"obs must be one of {OBS_KINDS}; got {self.obs!r}")
        for name in ("total_timesteps", "n_envs", "duration", "eval_freq", "eval_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer; got {value!r}")
        self.vehicles_count = tuple(int(v) for v in self.vehicles_count)
        self.vehicles_density = tuple(float(v) for v in self.vehicles_density)

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``gym.make`` for the training env."""
        predictor = self.predictor if self.obs == "graph+predictions" else "cv"
        return {
            "config": {**copy.deepcopy(AGENT_ENV_CONFIG), "duration": self.duration},
            "predictor": predictor,
            "vehicles_count": self.vehicles_count,
            "vehicles_density": self.vehicles_density,
        }


TRAIN_ENV_ID = "scalenet_sim/highway-random-density-v0"


def _make_env(
    kwargs: dict[str, Any], seed: int, monitor_file: str | None = None, append: bool = False
) -> gym.Env:
    """A training env (top-level, so ``SubprocVecEnv`` can pickle it under spawn)."""
    from stable_baselines3.common.monitor import Monitor

    import scalenet_sim  # noqa: F401  (registers the ids in a spawned worker)

    env = gym.make(TRAIN_ENV_ID, **kwargs)
    env = Monitor(env, monitor_file, override_existing=not append)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def _algo_class(algo: str) -> type:
    from stable_baselines3 import DQN, PPO

    return {"ppo": PPO, "dqn": DQN}[algo]


#: The algorithm arguments of each algorithm besides ``learning_rate`` and ``gamma``.
_ALGO_SETTINGS: dict[str, dict[str, int | float]] = {
    # highway-env's documented PPO settings, sized for a short CPU run
    "ppo": {"n_steps": 128, "batch_size": 64, "n_epochs": 10},
    # highway-env's documented DQN settings
    "dqn": {
        "buffer_size": 15_000,
        "learning_starts": 200,
        "batch_size": 32,
        "train_freq": 1,
        "gradient_steps": 1,
        "target_update_interval": 50,
        "exploration_fraction": 0.7,
    },
}


def _hyperparameters(config: TrainAgentConfig) -> dict[str, int | float]:
    """Every algorithm argument :func:`_make_model` passes besides the policy and the run's I/O."""
    return {
        "learning_rate": config.learning_rate,
        "gamma": config.gamma,
        **_ALGO_SETTINGS[config.algo],
    }


def _make_model(config: TrainAgentConfig, env: Any, tensorboard: str | None) -> Any:
    return _algo_class(config.algo)(
        policy="MultiInputPolicy",
        env=env,
        policy_kwargs=policy_kwargs(config.obs),
        seed=config.seed,
        device=config.device,
        tensorboard_log=tensorboard,
        verbose=0,
        **_hyperparameters(config),
    )


def _checkpoint_callback(path: Path, every: int, wall: Any) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class _Checkpoint(BaseCallback):
        """Save the model (and DQN's replay buffer) every ``every`` calls, atomically."""

        def _on_step(self) -> bool:
            if self.n_calls % every == 0:
                save_checkpoint(self.model, path)
                (path.parent / "wall_s.txt").write_text(f"{wall():.1f}")
            return True

    return _Checkpoint()


def _best_callback(directory: Path, recipe: Any) -> Any:
    """Write the safe agent format to ``directory`` at every new best evaluation."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Best(BaseCallback):
        def _on_step(self) -> bool:
            best = {
                "mean_reward": float(self.parent.best_mean_reward),
                "timesteps": int(self.model.num_timesteps),
            }
            save_agent(self.model, directory, {**recipe(self.model), "best": best}, overwrite=True)
            return True

    return _Best()


# ---------------------------------------------------------------------- resume checkpoints


def _sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def resume_key_path() -> Path:
    """Where this user's resume key lives: outside every run folder.

    ``$SCALENET_SIM_STATE_DIR/resume.key`` when that variable is set (tests), else
    ``$XDG_STATE_HOME/scalenet-sim/resume.key``, else ``~/.local/state/scalenet-sim/resume.key``.
    """
    override = os.environ.get(STATE_DIR_ENV)
    if override:
        return Path(override) / "resume.key"
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "scalenet-sim" / "resume.key"


def _resume_key(create: bool) -> bytes:
    """This user's 32-byte secret (created with mode 0600 on first use when ``create``).

    Raises:
        AgentFileError: the key is missing (and not to be created), not a regular file of this
            user's, readable or writable by others, or malformed.
    """
    path = resume_key_path()
    if create and not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        try:
            descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:  # another process made it first: use that one
            pass
        else:
            with os.fdopen(descriptor, "w") as handle:
                handle.write(secrets.token_hex(32) + "\n")
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        raise AgentFileError(
            f"{path}: missing — no checkpoint was ever written by this user here, so no "
            "checkpoint can be trusted (the key is created by the first save_checkpoint)"
        ) from None
    if not stat.S_ISREG(info.st_mode):
        raise AgentFileError(f"{path}: the resume key must be a regular file (not a link)")
    if hasattr(os, "getuid") and (info.st_uid != os.getuid() or info.st_mode & 0o077):
        raise AgentFileError(
            f"{path}: the resume key must be owned by this user and readable by no one else "
            f"(mode 0600); it is mode {stat.S_IMODE(info.st_mode):04o}, uid {info.st_uid}"
        )
    text = path.read_text().strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise AgentFileError(f"{path}: not a resume key (expected 64 hexadecimal digits)")
    return key


def _record_mac(key: bytes, files: dict[str, str]) -> str:
    message = json.dumps(
        {"format": RESUME_FORMAT, "format_version": RESUME_FORMAT_VERSION, "files": files},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hmac.new(key, message.encode(), hashlib.sha256).hexdigest()


def _write_record(record: Path, files: dict[str, str]) -> None:
    document = {
        "format": RESUME_FORMAT,
        "format_version": RESUME_FORMAT_VERSION,
        "files": files,
        "mac": _record_mac(_resume_key(create=True), files),
    }
    tmp = record.with_name(record.name + ".tmp")
    tmp.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, record)


def save_checkpoint(model: Any, path: str | os.PathLike) -> None:
    """``checkpoint.zip`` (+ ``replay_buffer.pkl`` for DQN) and the ``checkpoint.json`` vouching.

    SB3 writes the two files with pickle, for its own resume; ``checkpoint.json`` records their
    SHA-256 under an HMAC-SHA256 with this user's resume key (:func:`resume_key_path`), so
    :func:`verify_checkpoint` can tell them from files this user did not write. All three are
    written to temporary names first and then renamed.

    Args:
        model: the SB3 algorithm being trained.
        path: where ``checkpoint.zip`` goes (the record and the buffer go beside it).
    """
    path = Path(path)
    written = {path.name: path.with_name(path.stem + ".tmp.zip")}
    model.save(written[path.name])
    if getattr(model, "replay_buffer", None) is not None:
        written[REPLAY_BUFFER_FILE] = path.with_name("replay_buffer.tmp.pkl")
        model.save_replay_buffer(written[REPLAY_BUFFER_FILE])
    files = {name: _sha256_file(tmp) for name, tmp in written.items()}
    record = path.with_name(CHECKPOINT_RECORD)
    tmp_record = record.with_name("checkpoint.tmp.json")
    _write_record(tmp_record, files)
    for name, tmp in written.items():
        os.replace(tmp, path.with_name(name))
    os.replace(tmp_record, record)


def trust_checkpoint(out: str | os.PathLike) -> Path:
    """Vouch for a run folder's ``checkpoint.zip`` (+ ``replay_buffer.pkl``) as this user's own.

    Only for files you know your own training wrote, e.g. a checkpoint saved before checkpoints
    were signed, or one that a crash left out of step with its ``checkpoint.json``: signing is
    what lets ``train_agent(resume=True)`` and :func:`finalize_agent` unpickle them.

    Returns:
        The ``checkpoint.json`` written.
    """
    out = Path(out)
    checkpoint = out / CHECKPOINT_FILE
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint} does not exist: nothing to trust")
    files = {CHECKPOINT_FILE: _sha256_file(checkpoint)}
    if (out / REPLAY_BUFFER_FILE).is_file():
        files[REPLAY_BUFFER_FILE] = _sha256_file(out / REPLAY_BUFFER_FILE)
    _write_record(out / CHECKPOINT_RECORD, files)
    return out / CHECKPOINT_RECORD


def verify_checkpoint(out: str | os.PathLike) -> dict[str, bytes]:
    """The bytes of a run folder's checkpoint pickles, once proven to be this user's own.

    What is trusted, and why: SB3's ``checkpoint.zip`` and ``replay_buffer.pkl`` are pickles, and
    unpickling runs whatever code the file names. They are unpickled only when ``checkpoint.json``
    carries a valid HMAC-SHA256, under this user's secret resume key (:func:`resume_key_path`:
    outside the run folder, mode 0600), of their SHA-256 digests — which only this user's own
    :func:`save_checkpoint` (or an explicit :func:`trust_checkpoint`) produces. A folder copied
    from another user or machine, or a pickle replaced or edited after it was written, is refused.
    The files are read once and the digests checked on those bytes, which are then what is
    unpickled (nothing can swap a file between the check and the load).

    Returns:
        ``{file name: bytes}`` for ``checkpoint.zip`` and, when recorded, ``replay_buffer.pkl``.

    Raises:
        AgentFileError: naming the file and the field that does not verify; nothing is unpickled.
    """
    out = Path(out)
    record = out / CHECKPOINT_RECORD
    if not record.is_file():
        raise AgentFileError(
            f"{record}: missing — {out / CHECKPOINT_FILE} holds pickled Python objects, which are "
            "loaded only when checkpoint.json proves that this user's own training wrote them. If "
            "you did write them (a run from before checkpoints were signed), vouch for them once "
            f"with agents.rl.trust_checkpoint({str(out)!r}); otherwise start a new run"
        )
    try:
        document = json.loads(record.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise AgentFileError(f"{record}: not valid JSON ({error})") from None
    if not isinstance(document, dict) or document.get("format") != RESUME_FORMAT:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise AgentFileError(f"{record}: field 'format' is {found!r}, expected {RESUME_FORMAT!r}")
    if document.get("format_version") != RESUME_FORMAT_VERSION:
        raise AgentFileError(
            f"{record}: field 'format_version' is {document.get('format_version')!r}, expected "
            f"{RESUME_FORMAT_VERSION}"
        )
    files = document.get("files")
    known = (CHECKPOINT_FILE, REPLAY_BUFFER_FILE)
    if (
        not isinstance(files, dict)
        or CHECKPOINT_FILE not in files
        or any(name not in known or not isinstance(v, str) for name, v in files.items())
    ):
        raise AgentFileError(
            f"{record}: field 'files' must map {CHECKPOINT_FILE!r} (and optionally "
            f"{REPLAY_BUFFER_FILE!r}) to SHA-256 digests; got {files!r}"
        )
    mac = document.get("mac")
    key = _resume_key(create=False)
    if not isinstance(mac, str) or not hmac.compare_digest(mac, _record_mac(key, files)):
        raise AgentFileError(
            f"{record}: field 'mac' does not verify with this user's resume key "
            f"({resume_key_path()}): the checkpoint was written by another user or machine, or "
            "checkpoint.json was edited; its pickles are not loaded"
        )
    if REPLAY_BUFFER_FILE not in files and (out / REPLAY_BUFFER_FILE).exists():
        raise AgentFileError(
            f"{out / REPLAY_BUFFER_FILE}: not recorded in field 'files' of {record}; it was not "
            "written with this checkpoint and is not loaded"
        )
    verified = {}
    for name, digest in files.items():
        path = out / name
        if not path.is_file():
            raise AgentFileError(f"{path}: missing (recorded in field 'files' of {record})")
        data = path.read_bytes()
        if _sha256_bytes(data) != digest:
            raise AgentFileError(
                f"{path}: SHA-256 does not match field 'files.{name}' of {record} — the file "
                "changed after this user's training wrote it; it is not loaded"
            )
        verified[name] = data
    return verified


# ---------------------------------------------------------------------- training runs


def _finished_model(out: Path) -> Path | None:
    """The file that marks ``out`` as a finished run (this format's or the legacy one)."""
    for name in (POLICY_FILE, LEGACY_MODEL_FILE):
        if (out / name).exists():
            return out / name
    return None


def _recipe(
    config: TrainAgentConfig, model: Any, wall_s: float | None, **extra: Any
) -> dict[str, Any]:
    return {
        "config": dataclasses.asdict(config),
        "env_id": TRAIN_ENV_ID,
        "env_kwargs": config.env_kwargs(),
        "wall_s": None if wall_s is None else round(wall_s, 1),
        "timesteps": int(model.num_timesteps),
        **extra,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
        "versions": _versions(),
    }


def train_agent(
    config: TrainAgentConfig,
    out: str | os.PathLike,
    progress: bool = True,
    vec_env: str = "subproc",
    resume: bool = False,
) -> Path:
    """Train one agent; writes the agent (``policy.safetensors`` + ``config.json``), logs, curve.

    ``out`` must not hold a finished model (nothing a user trained is overwritten). The best
    evaluation so far is kept as an agent too, in ``out/best/``. The model is checkpointed to
    ``out/checkpoint.zip`` (SB3's pickle, with ``checkpoint.json`` vouching for it) at every
    evaluation; ``resume=True`` continues from it up to ``config.total_timesteps`` (the config must
    be the one the run started with, except that ``total_timesteps`` may grow), after
    :func:`verify_checkpoint` has proven that this user's training wrote it.

    Returns:
        The agent directory, loadable with :class:`SB3Agent`.

    Raises:
        FileExistsError: ``out`` holds a finished model, or an unfinished run without ``resume``.
        AgentFileError: on resume, a checkpoint that does not verify (nothing is unpickled).
    """
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    out = Path(out)
    finished = _finished_model(out)
    if finished is not None:
        raise FileExistsError(f"{finished} exists; choose a new --out directory")
    checkpoint = out / CHECKPOINT_FILE
    started_config = out / "train_config.json"
    if checkpoint.exists() and not resume:
        raise FileExistsError(
            f"{checkpoint} holds an unfinished run: pass --resume to continue it, or choose a new "
            "--out directory"
        )
    if resume and started_config.exists():
        # the same run, except that it may be asked to go on for longer
        previous = json.loads(started_config.read_text())
        requested = json.loads(json.dumps(dataclasses.asdict(config)))
        changed = {
            k: (previous.get(k), v)
            for k, v in requested.items()
            if k != "total_timesteps" and previous.get(k) != v
        }
        if changed:
            raise ValueError(
                f"--resume with a different config than {started_config} records "
                f"(field: (recorded, requested)): {changed}; only --timesteps may change"
            )
    # before anything is written or any env started: refuse pickles this user did not write
    trusted = verify_checkpoint(out) if resume and checkpoint.exists() else None
    out.mkdir(parents=True, exist_ok=True)
    started_config.write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    (out / "monitor").mkdir(exist_ok=True)
    kwargs = config.env_kwargs()
    append = trusted is not None  # a resumed run appends to its Monitor logs
    factories = [
        functools.partial(
            _make_env, kwargs, config.seed + i, str(out / "monitor" / f"env{i}"), append
        )
        for i in range(config.n_envs)
    ]
    eval_factory = [functools.partial(_make_env, kwargs, 10_000 + config.seed)]
    if vec_env == "subproc" and config.n_envs > 1:
        env = SubprocVecEnv(factories, start_method="spawn")
    else:
        env = DummyVecEnv(factories)
    eval_env = DummyVecEnv(eval_factory)
    model = _make_model(config, env, str(out / "tensorboard"))
    previous_wall = 0.0
    if trusted is not None:
        model = _algo_class(config.algo).load(
            io.BytesIO(trusted[CHECKPOINT_FILE]),
            env=env,
            device=config.device,
            tensorboard_log=str(out / "tensorboard"),
        )
        if hasattr(model, "load_replay_buffer") and REPLAY_BUFFER_FILE in trusted:
            model.load_replay_buffer(io.BytesIO(trusted[REPLAY_BUFFER_FILE]))
        wall_file = out / "wall_s.txt"
        previous_wall = float(wall_file.read_text()) if wall_file.exists() else 0.0
    started = time.perf_counter()

    def wall() -> float:
        return previous_wall + time.perf_counter() - started

    evaluate = EvalCallback(
        eval_env,
        n_eval_episodes=config.eval_episodes,
        eval_freq=max(config.eval_freq // config.n_envs, 1),
        callback_on_new_best=_best_callback(out / "best", lambda m: _recipe(config, m, wall())),
        log_path=str(out / "eval"),
        deterministic=True,
        verbose=0,
    )
    history = out / "eval" / "evaluations.npz"
    if resume and history.exists():  # keep the evaluations (and the best) of the earlier part
        data = np.load(history)
        evaluate.evaluations_timesteps = list(data["timesteps"])
        evaluate.evaluations_results = [list(r) for r in data["results"]]
        evaluate.evaluations_length = [list(r) for r in data["ep_lengths"]]
        evaluate.best_mean_reward = float(np.max(data["results"].mean(axis=1)))
    every = max(config.eval_freq // config.n_envs, 1)
    callback = CallbackList([evaluate, _checkpoint_callback(checkpoint, every, wall)])
    remaining = max(config.total_timesteps - int(model.num_timesteps), 0)
    try:
        if remaining:
            model.learn(
                remaining,
                callback=callback,
                progress_bar=progress,
                reset_num_timesteps=not resume,
            )
    finally:
        env.close()
        eval_env.close()
        (out / "wall_s.txt").write_text(f"{wall():.1f}")
    save_agent(model, out, _recipe(config, model, wall()))
    plot_training_curve(out)
    return out


def finalize_agent(out: str | os.PathLike) -> Path:
    """Turn an interrupted run's ``checkpoint.zip`` into a finished agent + recipe.

    For a run stopped on purpose before ``total_timesteps`` (a session ran out): the recipe
    records the timesteps actually reached next to the ones asked for. The checkpoint is loaded
    only after :func:`verify_checkpoint` has proven that this user's training wrote it.

    Returns:
        The agent directory, loadable with :class:`SB3Agent`.

    Raises:
        FileExistsError: the run is finished already.
        FileNotFoundError: there is no checkpoint.
        AgentFileError: the checkpoint does not verify (nothing is unpickled).
    """
    out = Path(out)
    checkpoint = out / CHECKPOINT_FILE
    finished = _finished_model(out)
    if finished is not None:
        raise FileExistsError(f"{finished} exists: the run is finished already")
    if not checkpoint.exists():
        raise FileNotFoundError(f"{checkpoint} does not exist: nothing to finalize")
    config = TrainAgentConfig(**json.loads((out / "train_config.json").read_text()))
    trusted = verify_checkpoint(out)
    model = _algo_class(config.algo).load(io.BytesIO(trusted[CHECKPOINT_FILE]), device="cpu")
    wall_file = out / "wall_s.txt"
    wall_s = float(wall_file.read_text()) if wall_file.exists() else _monitor_wall(out)
    save_agent(model, out, _recipe(config, model, wall_s, stopped_early=True))
    plot_training_curve(out)
    return out


def _monitor_wall(out: Path) -> float | None:
    """Seconds from the start of training to the last finished episode (Monitor's ``t``)."""
    times = []
    for path in (out / "monitor").glob("*.monitor.csv"):
        lines = path.read_text().splitlines()[2:]
        if lines:
            times.append(float(lines[-1].split(",")[2]))
    return max(times) if times else None


def _versions() -> dict[str, str]:
    import highway_env
    import stable_baselines3

    import scalenet_sim

    return {
        "scalenet_sim": scalenet_sim.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "highway_env": getattr(highway_env, "__version__", "unknown"),
        "torch": torch.__version__,
    }


def training_curve(out: str | os.PathLike) -> dict[str, np.ndarray]:
    """Episode returns against timesteps from the Monitor logs, and EvalCallback's evaluations."""
    out = Path(out)
    steps, returns = [], []
    for path in sorted((out / "monitor").glob("*.monitor.csv")):
        lines = path.read_text().splitlines()[2:]  # a JSON comment, then the header
        elapsed = 0
        for line in lines:
            reward, length, _ = line.split(",")
            elapsed += int(length)
            steps.append(elapsed)
            returns.append(float(reward))
    curve: dict[str, np.ndarray] = {}
    if steps:
        order = np.argsort(steps, kind="stable")
        n_envs = max(len(list((out / "monitor").glob("*.monitor.csv"))), 1)
        curve["train_steps"] = np.asarray(steps)[order] * n_envs
        curve["train_return"] = np.asarray(returns)[order]
    evaluations = out / "eval" / "evaluations.npz"
    if evaluations.exists():
        data = np.load(evaluations)
        curve["eval_steps"] = data["timesteps"]
        curve["eval_return"] = data["results"].mean(axis=1)
    return curve


def plot_training_curve(out: str | os.PathLike) -> Path | None:
    """``training_curve.png`` next to the model (None if matplotlib is missing)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - matplotlib is in the test/bench extras
        return None
    out = Path(out)
    curve = training_curve(out)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if "train_steps" in curve:
        r = curve["train_return"]
        window = max(1, min(20, r.size // 5))
        smooth = np.convolve(r, np.ones(window) / window, mode="valid")
        ax.plot(curve["train_steps"], r, ".", alpha=0.25, label="training episodes")
        ax.plot(curve["train_steps"][window - 1 :], smooth, label=f"mean of {window}")
    if "eval_steps" in curve:
        ax.plot(curve["eval_steps"], curve["eval_return"], "o-", label="evaluation (deterministic)")
    ax.set_xlabel("timesteps")
    ax.set_ylabel("episode return")
    ax.set_title(out.name)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "training_curve.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------- agents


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


def _describe_policy_kwargs(obs: str) -> dict[str, Any]:
    """:func:`policy_kwargs` as data (classes by name)."""
    return {
        key: value.__name__ if isinstance(value, type) else value
        for key, value in policy_kwargs(obs).items()
    }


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
        return _algo_class(config.algo)(
            policy="MultiInputPolicy",
            env=_SpacesEnv(observation_space, action_space),
            policy_kwargs=policy_kwargs(config.obs),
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
    config = TrainAgentConfig(**recipe["config"])
    if not isinstance(model, _algo_class(config.algo)):
        raise TypeError(f"recipe says algo {config.algo!r}; got a {type(model).__name__} model")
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
        "weights_sha256": _sha256_file(tmp_weights),
        **{k: v for k, v in recipe.items() if k not in _AGENT_FIELDS},
        "policy": "MultiInputPolicy",
        "policy_kwargs": _describe_policy_kwargs(config.obs),
        "hyperparameters": _hyperparameters(config),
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


def _legacy_error(zip_path: Path) -> AgentFileError:
    return AgentFileError(
        f"{zip_path}: a Stable-Baselines3 zip, which holds pickled Python objects — loading it "
        "could run any code its author put in it, so SB3Agent does not load it. Agents load from "
        f"{POLICY_FILE} + {CONFIG_FILE} (tensors and JSON data only). If you trust this file (you "
        'trained it yourself), convert it once: python -c "from agents.rl import '
        f"convert_sb3_zip; convert_sb3_zip('{zip_path}', trust=True)\""
    )


def _read_agent(directory: Path) -> tuple[dict[str, Any], Any]:
    """Check an agent directory's files and rebuild its model: ``(document, model)``."""
    config_path = directory / CONFIG_FILE
    try:
        document = json.loads(config_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise AgentFileError(f"{config_path}: not valid JSON ({error})") from None
    if not isinstance(document, dict) or document.get("format") != AGENT_FORMAT:
        if (directory / LEGACY_MODEL_FILE).exists() and not (directory / POLICY_FILE).exists():
            raise _legacy_error(directory / LEGACY_MODEL_FILE)
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise AgentFileError(
            f"{config_path}: field 'format' is {found!r}, expected {AGENT_FORMAT!r} — not a "
            "scalenet-sim agent"
        )
    if document.get("format_version") != AGENT_FORMAT_VERSION:
        raise AgentFileError(
            f"{config_path}: field 'format_version' is {document.get('format_version')!r}; this "
            f"version of scalenet-sim reads version {AGENT_FORMAT_VERSION}"
        )
    recorded = document.get("config")
    try:
        if not isinstance(recorded, dict):
            raise TypeError("it must be an object")
        config = TrainAgentConfig(**recorded)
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
    if document.get("policy") != "MultiInputPolicy":
        raise AgentFileError(
            f"{config_path}: field 'policy' is {document.get('policy')!r}, expected "
            "'MultiInputPolicy'"
        )
    expected_kwargs = json.loads(json.dumps(_describe_policy_kwargs(config.obs)))
    if document.get("policy_kwargs") != expected_kwargs:
        raise AgentFileError(
            f"{config_path}: field 'policy_kwargs' is {document.get('policy_kwargs')!r}; this "
            f"version of agents.rl builds {expected_kwargs!r} for obs {config.obs!r}"
        )
    hyperparameters = document.get("hyperparameters")
    names = set(_hyperparameters(config))
    if (
        not isinstance(hyperparameters, dict)
        or set(hyperparameters) != names
        or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
            for v in hyperparameters.values()
        )
    ):
        raise AgentFileError(
            f"{config_path}: field 'hyperparameters' must give a finite number for each of "
            f"{sorted(names)} ({config.algo}); got {hyperparameters!r}"
        )
    observation_space = space_from_json(
        document.get("observation_space"), str(config_path), "observation_space"
    )
    action_space = space_from_json(document.get("action_space"), str(config_path), "action_space")
    if not isinstance(observation_space, spaces.Dict):
        raise AgentFileError(f"{config_path}: field 'observation_space' must be a Dict space")
    if not isinstance(action_space, spaces.Discrete):
        raise AgentFileError(f"{config_path}: field 'action_space' must be a Discrete space")
    weights_file = document.get("weights_file")
    if not isinstance(weights_file, str) or Path(weights_file).name != weights_file:
        raise AgentFileError(
            f"{config_path}: field 'weights_file' must be a file name inside the agent directory; "
            f"got {weights_file!r}"
        )
    if not isinstance(document.get("weights_sha256"), str):
        raise AgentFileError(f"{config_path}: field 'weights_sha256' is missing or not a string")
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


class SB3Agent(BaseAgent):
    """A trained Stable-Baselines3 policy as an agent (deterministic actions).

    Loading never executes code from the files: the policy is rebuilt from code and the recipe
    (``config.json``, JSON data), and its tensors come from ``policy.safetensors`` (see the module
    docstring for the checks). SB3's pickled ``model.zip`` is refused (:func:`convert_sb3_zip`).

    Args:
        path: an agent directory, or its ``config.json`` or ``policy.safetensors``.
        name: the agent's name (default: the directory's name).

    Raises:
        FileNotFoundError: no agent there.
        AgentFileError: the files are not a valid agent (naming the file and the field), or the
            only model there is a pickled SB3 zip.
    """

    def __init__(self, path: str | os.PathLike, name: str | None = None) -> None:
        super().__init__()
        path = Path(path)
        if path.suffix == ".zip" and path.is_file():
            raise _legacy_error(path)
        directory = path.parent if path.is_file() else path
        if not (directory / CONFIG_FILE).is_file():
            if (directory / LEGACY_MODEL_FILE).is_file():
                raise _legacy_error(directory / LEGACY_MODEL_FILE)
            raise FileNotFoundError(
                f"no trained agent at {path} (expected {CONFIG_FILE} and {POLICY_FILE}); train one "
                "with `scalenet-sim train-agent`"
            )
        self.recipe, self.model = _read_agent(directory)
        config = self.recipe["config"]
        self.algo = config["algo"]
        self.obs = config["obs"]
        self.name = name or directory.resolve().name
        self.predictor = (
            self.recipe["env_kwargs"]["predictor"] if self.obs != "kinematics" else None
        )
        self.env_config = copy.deepcopy(AGENT_ENV_CONFIG)

    def attach(self, env: gym.Env) -> None:
        """Check that the env's observation is the one the policy was trained on."""
        super().attach(env)
        expected = self.model.observation_space
        if isinstance(expected, spaces.Dict):
            got = env.observation_space
            if not isinstance(got, spaces.Dict) or any(
                key not in got.spaces or got[key].shape != space.shape
                for key, space in expected.spaces.items()
            ):
                raise ValueError(
                    f"agent {self.name!r} was trained on the ScaleNetObservation Dict with shapes "
                    f"{ {k: s.shape for k, s in expected.spaces.items()} }; this env gives "
                    f"{getattr(got, 'spaces', got)}"
                )

    def act(self, observation: Any, info: dict) -> int:
        """The policy's deterministic action."""
        action, _ = self.model.predict(observation, deterministic=True)
        return int(np.asarray(action).reshape(-1)[0])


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
    config = TrainAgentConfig(**recipe["config"])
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
    recorded = {k: data.get(k) for k in _hyperparameters(config)}
    differ = {
        k: (v, _hyperparameters(config)[k])
        for k, v in recorded.items()
        if isinstance(v, int | float) and v != _hyperparameters(config)[k]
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
    model = _build_model(config, _hyperparameters(config), observation_space, action_space)
    try:
        model.policy.load_state_dict(state, strict=True)
    except RuntimeError as error:
        raise AgentFileError(
            f"{zip_path}: policy.pth does not fit the policy {directory / CONFIG_FILE} describes "
            f"({error})"
        ) from None
    model.num_timesteps = int(recipe.get("timesteps", data.get("num_timesteps", 0)))
    extra = {"converted_from": {"file": zip_path.name, "sha256": _sha256_file(zip_path)}}
    return save_agent(model, directory, {**recipe, **extra})


#: Registered names of the shipped agents → (directory under ``agents/checkpoints``).
SHIPPED = {"ppo": "ppo", "ppo-pred": "ppo-pred", "dqn-pred": "dqn-pred"}


def load_shipped(name: str) -> SB3Agent:
    """A shipped agent by registered name."""
    return SB3Agent(SHIPPED_AGENTS / SHIPPED[name], name=name)
