"""Stable-Baselines3 agents: a graph-and-prediction features extractor, training, and loading.

Three observation kinds, all read from :class:`envs.ScaleNetObservation`'s Dict observation:

``kinematics``          the wrapped env's own observation (highway-env Kinematics), flattened
``graph``               SCALE-Net's scene graph now: ``nodes``, ``edges``, ``node_mask``
``graph+predictions``   the graph, and every slot's predicted trajectory (``predictions``)

:class:`GraphPredictionExtractor` embeds each slot (its state, and its predicted positions when
asked for), propagates over the normalised edge tensor (one EGCN-style step: a message per edge
channel), and pools with attention from the ego plus a masked max — invariant to the order of
slots 1..M and blind to empty slots.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from agents.base import AGENT_ENV_CONFIG, BaseAgent

__all__ = [
    "OBS_KINDS",
    "SHIPPED_AGENTS",
    "GraphPredictionExtractor",
    "KinematicsExtractor",
    "SB3Agent",
    "TrainAgentConfig",
    "train_agent",
]

OBS_KINDS = ("kinematics", "graph", "graph+predictions")
ALGOS = ("ppo", "dqn")
SHIPPED_AGENTS = Path(__file__).resolve().parent / "checkpoints"
_POSITION_SCALE = 50.0  # [m] the sensing radius
_SPEED_SCALE = 30.0  # [m/s]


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


def _make_model(config: TrainAgentConfig, env: Any, tensorboard: str | None) -> Any:
    cls = _algo_class(config.algo)
    common = {
        "policy": "MultiInputPolicy",
        "env": env,
        "learning_rate": config.learning_rate,
        "gamma": config.gamma,
        "policy_kwargs": policy_kwargs(config.obs),
        "seed": config.seed,
        "device": config.device,
        "tensorboard_log": tensorboard,
        "verbose": 0,
    }
    if config.algo == "ppo":
        # highway-env's documented PPO settings, sized for a short CPU run
        return cls(n_steps=128, batch_size=64, n_epochs=10, **common)
    # highway-env's documented DQN settings
    return cls(
        buffer_size=15_000,
        learning_starts=200,
        batch_size=32,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=50,
        exploration_fraction=0.7,
        **common,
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


def save_checkpoint(model: Any, path: Path) -> None:
    """``checkpoint.zip`` (+ ``replay_buffer.pkl`` for off-policy algorithms), via temp files."""
    tmp = path.with_name(path.stem + ".tmp.zip")
    model.save(tmp)
    os.replace(tmp, path)
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        buffer = path.with_name("replay_buffer.pkl")
        tmp_buffer = buffer.with_name("replay_buffer.tmp.pkl")
        model.save_replay_buffer(tmp_buffer)
        os.replace(tmp_buffer, buffer)


def train_agent(
    config: TrainAgentConfig,
    out: str | os.PathLike,
    progress: bool = True,
    vec_env: str = "subproc",
    resume: bool = False,
) -> Path:
    """Train one agent; writes ``model.zip``, ``best_model.zip``, ``config.json``, logs and curve.

    ``out`` must not hold a finished model (nothing a user trained is overwritten). The model is
    checkpointed to ``out/checkpoint.zip`` at every evaluation; ``resume=True`` continues from it
    up to ``config.total_timesteps`` (the config must be the one the run started with, except
    that ``total_timesteps`` may grow).

    Returns:
        The path of the final ``model.zip``.
    """
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    out = Path(out)
    if (out / "model.zip").exists():
        raise FileExistsError(f"{out / 'model.zip'} exists; choose a new --out directory")
    checkpoint = out / "checkpoint.zip"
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
    out.mkdir(parents=True, exist_ok=True)
    started_config.write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    (out / "monitor").mkdir(exist_ok=True)
    kwargs = config.env_kwargs()
    append = resume and checkpoint.exists()  # a resumed run appends to its Monitor logs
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
    if resume and checkpoint.exists():
        model = _algo_class(config.algo).load(
            checkpoint, env=env, device=config.device, tensorboard_log=str(out / "tensorboard")
        )
        buffer = out / "replay_buffer.pkl"
        if hasattr(model, "load_replay_buffer") and buffer.exists():
            model.load_replay_buffer(buffer)
        wall_file = out / "wall_s.txt"
        previous_wall = float(wall_file.read_text()) if wall_file.exists() else 0.0
    evaluate = EvalCallback(
        eval_env,
        n_eval_episodes=config.eval_episodes,
        eval_freq=max(config.eval_freq // config.n_envs, 1),
        best_model_save_path=str(out),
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
    started = time.perf_counter()

    def wall() -> float:
        return previous_wall + time.perf_counter() - started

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
    model.save(out / "model.zip")
    recipe = {
        "config": dataclasses.asdict(config),
        "env_id": TRAIN_ENV_ID,
        "env_kwargs": kwargs,
        "wall_s": round(wall(), 1),
        "timesteps": int(model.num_timesteps),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
        "versions": _versions(),
    }
    (out / "config.json").write_text(json.dumps(recipe, indent=2) + "\n")
    plot_training_curve(out)
    return out / "model.zip"


def finalize_agent(out: str | os.PathLike) -> Path:
    """Turn an interrupted run's ``checkpoint.zip`` into a finished ``model.zip`` + recipe.

    For a run stopped on purpose before ``total_timesteps`` (a session ran out): the recipe
    records the timesteps actually reached next to the ones asked for.
    """
    out = Path(out)
    checkpoint = out / "checkpoint.zip"
    if (out / "model.zip").exists():
        raise FileExistsError(f"{out / 'model.zip'} exists: the run is finished already")
    if not checkpoint.exists():
        raise FileNotFoundError(f"{checkpoint} does not exist: nothing to finalize")
    config = TrainAgentConfig(**json.loads((out / "train_config.json").read_text()))
    model = _algo_class(config.algo).load(checkpoint, device="cpu")
    model.save(out / "model.zip")
    wall_file = out / "wall_s.txt"
    recipe = {
        "config": dataclasses.asdict(config),
        "env_id": TRAIN_ENV_ID,
        "env_kwargs": config.env_kwargs(),
        "wall_s": float(wall_file.read_text()) if wall_file.exists() else _monitor_wall(out),
        "timesteps": int(model.num_timesteps),
        "stopped_early": True,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
        "versions": _versions(),
    }
    (out / "config.json").write_text(json.dumps(recipe, indent=2) + "\n")
    plot_training_curve(out)
    return out / "model.zip"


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


class SB3Agent(BaseAgent):
    """A trained Stable-Baselines3 policy as an agent (deterministic actions).

    Args:
        path: a ``model.zip`` (with its ``config.json`` beside it), or a directory holding both.
        name: the agent's name (default: the directory's name).
    """

    def __init__(self, path: str | os.PathLike, name: str | None = None) -> None:
        super().__init__()
        path = Path(path)
        model_path = path / "model.zip" if path.is_dir() else path
        recipe_path = model_path.parent / "config.json"
        if not model_path.exists():
            raise FileNotFoundError(
                f"no trained agent at {model_path}; train one with `scalenet-sim train-agent`"
            )
        if not recipe_path.exists():
            raise FileNotFoundError(
                f"{model_path} has no config.json beside it: it records the observation kind and "
                "predictor the policy was trained with"
            )
        self.recipe = json.loads(recipe_path.read_text())
        config = self.recipe["config"]
        self.algo = config["algo"]
        self.obs = config["obs"]
        self.name = name or model_path.parent.name
        self.predictor = (
            self.recipe["env_kwargs"]["predictor"] if self.obs != "kinematics" else None
        )
        self.env_config = copy.deepcopy(AGENT_ENV_CONFIG)
        self.model = _algo_class(self.algo).load(model_path, device="cpu")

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


#: Registered names of the shipped agents → (directory under ``agents/checkpoints``).
SHIPPED = {"ppo": "ppo", "ppo-pred": "ppo-pred", "dqn-pred": "dqn-pred"}


def load_shipped(name: str) -> SB3Agent:
    """A shipped agent by registered name."""
    return SB3Agent(SHIPPED_AGENTS / SHIPPED[name], name=name)
