"""Stable-Baselines3 agents: training runs, their training curves, and trained agents.

The pieces live in modules of their own, and this module re-exports their public names:

- :mod:`agents.extractors` — the features extractors (``kinematics``, ``graph``,
  ``graph+predictions`` observations of :class:`envs.ScaleNetObservation`);
- :mod:`agents.rl_config` — :class:`TrainAgentConfig` and every hyper-parameter of a run;
- :mod:`agents.agent_files` — the agent format (``policy.safetensors`` + a JSON recipe; loading
  never executes code), spaces as JSON, :func:`convert_sb3_zip`;
- :mod:`agents.resume` — resume checkpoints, unpickled only when this user's training signed them.

Here: :func:`train_agent` (and :func:`finalize_agent` for a run stopped early), the training
curve (:func:`training_curve`, :func:`plot_training_curve`) and :class:`SB3Agent`, a trained
policy as an :class:`agents.Agent`.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import io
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

from agents.agent_files import (
    AGENT_FORMAT,
    AGENT_FORMAT_VERSION,
    CONFIG_FILE,
    LEGACY_MODEL_FILE,
    POLICY_FILE,
    AgentFileError,
    convert_sb3_zip,
    legacy_error,
    read_agent,
    save_agent,
    space_from_json,
    space_to_json,
)
from agents.base import AGENT_ENV_CONFIG, BaseAgent
from agents.extractors import GraphPredictionExtractor, KinematicsExtractor
from agents.resume import (
    CHECKPOINT_FILE,
    REPLAY_BUFFER_FILE,
    resume_key_path,
    save_checkpoint,
    trust_checkpoint,
    verify_checkpoint,
)
from agents.resume import CHECKPOINT_RECORD as CHECKPOINT_RECORD
from agents.resume import RESUME_FORMAT as RESUME_FORMAT
from agents.resume import RESUME_FORMAT_VERSION as RESUME_FORMAT_VERSION
from agents.resume import STATE_DIR_ENV as STATE_DIR_ENV
from agents.rl_config import ALGOS as ALGOS
from agents.rl_config import (
    OBS_KINDS,
    TRAIN_ENV_ID,
    TrainAgentConfig,
    algo_class,
    hyperparameters,
    policy_kwargs,
)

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

# The ``X as X`` imports above (ALGOS, CHECKPOINT_RECORD, RESUME_FORMAT, …) keep names this module
# had before it was split importable from it; __all__ is the documented interface.

#: The agents shipped with the package, one directory each (``agents/checkpoints/<name>``).
SHIPPED_AGENTS = Path(__file__).resolve().parent / "checkpoints"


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


def _make_model(config: TrainAgentConfig, env: Any, tensorboard: str | None) -> Any:
    return algo_class(config.algo)(
        policy="MultiInputPolicy",
        env=env,
        policy_kwargs=policy_kwargs(config.obs),
        seed=config.seed,
        device=config.device,
        tensorboard_log=tensorboard,
        verbose=0,
        **hyperparameters(config),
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
    from stable_baselines3.common.callbacks import CallbackList

    out = Path(out)
    # before anything is written or any env started: refuse pickles this user did not write
    trusted = _check_run_folder(out, config, resume)
    out.mkdir(parents=True, exist_ok=True)
    (out / "train_config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    (out / "monitor").mkdir(exist_ok=True)
    # a resumed run appends to its Monitor logs
    env, eval_env = _training_envs(config, out, vec_env, append=trusted is not None)
    model = _make_model(config, env, str(out / "tensorboard"))
    previous_wall = 0.0
    if trusted is not None:
        model, previous_wall = _resumed_model(config, trusted, env, out)
    started = time.perf_counter()

    def wall() -> float:
        return previous_wall + time.perf_counter() - started

    evaluate = _eval_callback(config, eval_env, out, wall, resume)
    every = max(config.eval_freq // config.n_envs, 1)
    callback = CallbackList([evaluate, _checkpoint_callback(out / CHECKPOINT_FILE, every, wall)])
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


def _check_run_folder(out: Path, config: TrainAgentConfig, resume: bool) -> dict[str, bytes] | None:
    """Refuse a finished run, or an unfinished one without ``resume`` or with another config.

    Returns:
        On resume, the checkpoint's verified bytes (:func:`verify_checkpoint`); else None.
    """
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
    return verify_checkpoint(out) if resume and checkpoint.exists() else None


def _training_envs(
    config: TrainAgentConfig, out: Path, vec_env: str, append: bool
) -> tuple[Any, Any]:
    """``(the training envs, the evaluation env)``: vectorised, Monitor-logged, seeded."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    kwargs = config.env_kwargs()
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
    return env, DummyVecEnv(eval_factory)


def _resumed_model(
    config: TrainAgentConfig, trusted: dict[str, bytes], env: Any, out: Path
) -> tuple[Any, float]:
    """``(the model of the verified checkpoint, the wall time [s] its run had taken)``."""
    model = algo_class(config.algo).load(
        io.BytesIO(trusted[CHECKPOINT_FILE]),
        env=env,
        device=config.device,
        tensorboard_log=str(out / "tensorboard"),
    )
    if hasattr(model, "load_replay_buffer") and REPLAY_BUFFER_FILE in trusted:
        model.load_replay_buffer(io.BytesIO(trusted[REPLAY_BUFFER_FILE]))
    wall_file = out / "wall_s.txt"
    return model, float(wall_file.read_text()) if wall_file.exists() else 0.0


def _eval_callback(
    config: TrainAgentConfig, eval_env: Any, out: Path, wall: Any, resume: bool
) -> Any:
    """SB3's ``EvalCallback``, saving each new best as an agent, with a resumed run's history."""
    from stable_baselines3.common.callbacks import EvalCallback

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
    return evaluate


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
    model = algo_class(config.algo).load(io.BytesIO(trusted[CHECKPOINT_FILE]), device="cpu")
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

    from scalenet_sim._version import __version__

    return {
        "scalenet_sim": __version__,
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


class SB3Agent(BaseAgent):
    """A trained Stable-Baselines3 policy as an agent (deterministic actions).

    Loading never executes code from the files: the policy is rebuilt from code and the recipe
    (``config.json``, JSON data), and its tensors come from ``policy.safetensors``
    (:func:`agents.agent_files.read_agent` lists the checks). SB3's pickled ``model.zip`` is
    refused (:func:`convert_sb3_zip`).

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
            raise legacy_error(path)
        directory = path.parent if path.is_file() else path
        if not (directory / CONFIG_FILE).is_file():
            if (directory / LEGACY_MODEL_FILE).is_file():
                raise legacy_error(directory / LEGACY_MODEL_FILE)
            raise FileNotFoundError(
                f"no trained agent at {path} (expected {CONFIG_FILE} and {POLICY_FILE}); train one "
                "with `scalenet-sim train-agent`"
            )
        self.recipe, self.model = read_agent(directory)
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
        """The policy's deterministic action (on the keys the policy was trained on)."""
        space = self.model.observation_space
        if isinstance(space, spaces.Dict) and isinstance(observation, dict):
            # keys added to the observation since (e.g. ego_pose) are not the policy's inputs
            observation = {key: observation[key] for key in space.spaces}
        action, _ = self.model.predict(observation, deterministic=True)
        return int(np.asarray(action).reshape(-1)[0])


def load_shipped(name: str) -> SB3Agent:
    """A shipped agent by registered name: the directory of that name under :data:`SHIPPED_AGENTS`.

    Raises:
        KeyError: no agent of that name is shipped (the message lists those that are).
    """
    directory = SHIPPED_AGENTS / name
    if not (directory / CONFIG_FILE).is_file():
        shipped = sorted(path.parent.name for path in SHIPPED_AGENTS.glob(f"*/{CONFIG_FILE}"))
        raise KeyError(f"no shipped agent named {name!r}; shipped agents: {', '.join(shipped)}")
    return SB3Agent(directory, name=name)
