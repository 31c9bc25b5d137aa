"""Stable-Baselines3 agents: training runs, their training curves, and trained agents.

The pieces live in modules of their own, and this module re-exports their public names:

- :mod:`agents.extractors` — the features extractors (``kinematics``, ``graph``,
  ``graph+predictions`` observations of :class:`envs.ScaleNetObservation`);
- :mod:`agents.rl_config` — :class:`TrainAgentConfig` and every hyper-parameter of a run;
- :mod:`agents.agent_files` — the agent format (``policy.safetensors`` + a JSON recipe; loading
  never executes code), spaces as JSON, :func:`convert_sb3_zip`;
- :mod:`agents.resume` — resume checkpoints, unpickled only when this user's training signed them.

Here: :func:`train_agent` (and :func:`finalize_agent` for a run stopped early), the learning
curves (:func:`training_curve`, :func:`plot_training_curve`, :func:`plot_curve`) and
:class:`SB3Agent`, a trained policy as an :class:`agents.Agent`.

The training envs (:func:`training_envs`) are ``n_envs`` copies of ``config.env_id``
(``DummyVecEnv`` for one, ``SubprocVecEnv`` for more). Where the predictions run is
:attr:`TrainAgentConfig.prediction`:

``batched``   every env defers its prediction and :class:`envs.vector.ScaleNetVecEnv` predicts
              for all of them in one pass in the main process (workers never run the predictor);
``per-env``   each env predicts for itself (``batched_prediction=False``, the path before
              batching; and the oracle, which simulates each env ahead);
``none``      ``kinematics`` and ``graph`` on the batched path: no predictor runs,
              ``predictions`` stay 0 with ``prediction_mask`` False.

Subprocess workers run torch on one thread. Every ``eval_freq`` steps the policy plays the same
``eval_episodes`` seeded episodes of ``env_id`` (``eval_seed + k``): ``curve.csv`` (steps, mean
return, collision rate, mean speed, wall time) and ``curve.png``; the best evaluation is kept as an
agent in ``best/``, the final model in the run folder, each recipe saying which it is
(``"checkpoint": "best" | "final"``).
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import functools
import io
import json
import os
import platform
import time
from collections.abc import Sequence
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
    SHIPPED_AGENTS,
    TrainAgentConfig,
    algorithm_arguments,
    algorithm_kwargs,
    model_class,
    run_policy_kwargs,
    speed_range_of,
)
from agents.rl_config import TRAIN_ENV_ID as TRAIN_ENV_ID
from agents.rl_config import policy_kwargs as policy_kwargs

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
# SHIPPED_AGENTS (the agents shipped with the package) lives in agents.rl_config.

#: Columns of ``curve.csv``: one row per evaluation.
CURVE_COLUMNS = ("steps", "mean_return", "collision_rate", "mean_speed", "wall_s", "eval_s")
CURVE_FILE = "curve.csv"
#: The folder of a run's per-evaluation models (``train_agent(..., snapshots=True)``).
SNAPSHOTS_DIR = "snapshots"


class _WithoutPredictions(gym.Wrapper):
    """An env whose observation reads no predictions: its predictor never runs.

    The :class:`envs.ScaleNetObservation` inside defers its prediction and nothing fills it in,
    so ``predictions`` stay 0 and ``prediction_mask`` False — the spec's empty arrays, what a
    slot without a prediction is — and the pending scene is dropped from ``info``.
    """

    def __init__(self, env: gym.Env) -> None:
        from envs.wrapper import find_wrapper

        super().__init__(env)
        find_wrapper(env).defer_predictions(True)

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        """Reset; the observation without predictions."""
        from envs.wrapper import PENDING

        obs, info = self.env.reset(**kwargs)
        info.pop(PENDING, None)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Step; the observation without predictions."""
        from envs.wrapper import PENDING

        obs, reward, terminated, truncated, info = self.env.step(action)
        info.pop(PENDING, None)
        return obs, reward, terminated, truncated, info


class CollisionPenalty(gym.Wrapper):
    """Training reward shaping: ``-penalty`` added to the reward of the step that crashes the ego.

    highway-env ends the episode on a crash, so the step is the episode's last and the penalty
    is paid once. Only the training envs wear it (``TrainAgentConfig.collision_penalty``); SB3's
    Monitor, inside it, logs highway-env's own reward, as do the evaluations.
    """

    def __init__(self, env: gym.Env, penalty: float) -> None:
        if isinstance(penalty, bool) or not isinstance(penalty, (int, float)):
            raise TypeError(f"penalty must be a number; got {penalty!r}")
        if not np.isfinite(penalty) or penalty < 0:
            raise ValueError(f"penalty must be a finite number >= 0; got {penalty!r}")
        super().__init__(env)
        self.penalty = float(penalty)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Step; the reward less ``penalty`` if the ego crashed on this step."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if info.get("crashed", False):
            reward = float(reward) - self.penalty
        return obs, reward, terminated, truncated, info


class SpeedRangeReward(gym.Wrapper):
    """Training reward shaping: highway-env's reward with another speed band.

    highway-env pays its ``high_speed_reward`` term linearly over ``reward_speed_range``
    (default [20, 30] m/s) and nothing below it, so in dense traffic, where the ego rarely
    reaches 20 m/s, every collision-free step earns the same whatever its speed. This wrapper
    replaces each step's reward by the env's own reward recomputed with ``speed_range``
    (:func:`envs.highway.reward_with_speed_range`: the same terms and weights, only the band
    changed). Only the training envs wear it (``TrainAgentConfig.reward_speed_range``); SB3's
    Monitor, inside it, logs highway-env's own reward, as do the evaluations and the study.
    """

    def __init__(self, env: gym.Env, speed_range: tuple[float, float]) -> None:
        low, high = speed_range_of(speed_range)
        if "reward_speed_range" not in getattr(env.unwrapped, "config", {}):
            raise ValueError(
                f"{type(env.unwrapped).__name__} has no reward_speed_range in its config: its "
                "reward has no speed band to replace (use a highway-env highway id)"
            )
        from envs.highway import reward_with_speed_range

        super().__init__(env)
        self.speed_range = (low, high)
        self._recompute = reward_with_speed_range  # imported once, not on every step

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Step; the reward is the env's own under :attr:`speed_range`."""
        obs, _, terminated, truncated, info = self.env.step(action)
        reward = self._recompute(self.env.unwrapped, self.speed_range, action)
        return obs, reward, terminated, truncated, info


def _make_env(
    env_id: str,
    kwargs: dict[str, Any],
    seed: int,
    monitor_file: str | None = None,
    append: bool = False,
    prediction: str = "per-env",
    worker: bool = False,
    monitor: bool = True,
    collision_penalty: float = 0.0,
    reward_speed_range: tuple[float, float] | None = None,
) -> gym.Env:
    """A training env (top-level, so ``SubprocVecEnv`` can pickle it under spawn).

    Args:
        env_id: the registered id.
        kwargs: its ``gym.make`` keyword arguments.
        seed: of the first reset and of the action space.
        monitor_file: Monitor's log (None: not written).
        append: a resumed run: append to the Monitor log.
        prediction: ``batched`` (deferred, for :class:`envs.vector.ScaleNetVecEnv`),
            ``per-env`` or ``none`` (see :attr:`TrainAgentConfig.prediction`).
        worker: made in a subprocess: torch on one thread (it shares the cores with the others).
        monitor: wrap in SB3's Monitor.
        collision_penalty: > 0: wrapped (outside the Monitor) in :class:`CollisionPenalty`.
        reward_speed_range: given: wrapped (outside the Monitor, inside the collision penalty)
            in :class:`SpeedRangeReward`.
    """
    import scalenet_sim  # noqa: F401  (registers the ids in a spawned worker)

    if worker:
        torch.set_num_threads(1)
    env = gym.make(env_id, **kwargs)
    if prediction == "none":
        env = _WithoutPredictions(env)
    elif prediction == "batched":
        from envs.wrapper import find_wrapper

        find_wrapper(env).defer_predictions(True)  # before the first reset: no pass here
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(
            env,
            monitor_file,
            override_existing=not append,
            info_keywords=_monitor_keywords(monitor_file, append),
        )
    if reward_speed_range is not None:
        env = SpeedRangeReward(env, reward_speed_range)
    if collision_penalty > 0:
        env = CollisionPenalty(env, collision_penalty)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def _make_model(config: TrainAgentConfig, env: Any, tensorboard: str | None) -> Any:
    return model_class(config)(
        policy="MultiInputPolicy",
        env=env,
        policy_kwargs=run_policy_kwargs(config),
        seed=config.seed,
        device=config.device,
        tensorboard_log=tensorboard,
        verbose=0,
        **algorithm_kwargs(config),
    )


def evaluate_episodes(model: Any, env: gym.Env, seeds: Sequence[int]) -> dict[str, float]:
    """Play one deterministic episode per seed: mean return, collision rate, mean speed.

    Args:
        model: the SB3 model.
        env: a single (not vectorised) env of the training observation.
        seeds: the reset seed of each episode.

    Returns:
        ``mean_return`` (episode return, averaged), ``collision_rate`` (the fraction of episodes
        that ended with the ego crashed), ``mean_speed`` [m/s] (the ego's speed over each
        episode's steps, averaged over episodes) and ``episodes``.
    """
    returns, crashes, speeds = [], [], []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        total, crashed, episode_speeds = 0.0, False, []
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(int(np.asarray(action).item()))
            total += float(reward)
            crashed = crashed or bool(info.get("crashed", False))
            if "speed" in info:
                episode_speeds.append(float(info["speed"]))
            done = terminated or truncated
        returns.append(total)
        crashes.append(crashed)
        speeds.append(float(np.mean(episode_speeds)) if episode_speeds else float("nan"))
    return {
        "mean_return": float(np.mean(returns)),
        "collision_rate": float(np.mean(crashes)),
        "mean_speed": float(np.mean(speeds)),
        "episodes": len(returns),
    }


def _better(row: dict[str, float], best: dict[str, Any] | None) -> bool:
    """A higher mean return, or the same with fewer collisions."""
    if best is None:
        return True
    key = (row["mean_return"], -row.get("collision_rate", 0.0))
    return key > (best["mean_return"], -best.get("collision_rate", 0.0))


def read_curve(out: str | os.PathLike) -> list[dict[str, float]]:
    """The rows of ``out/curve.csv`` (none if it does not exist)."""
    path = Path(out) / CURVE_FILE
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]


def _write_curve(out: Path, rows: list[dict[str, float]]) -> None:
    tmp = out / (CURVE_FILE + ".tmp")
    with tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, CURVE_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            # steps is a count: written as one (a resumed run reads the file back as floats)
            writer.writerow(
                {k: int(row[k]) if k == "steps" else round(row[k], 6) for k in CURVE_COLUMNS}
            )
    os.replace(tmp, out / CURVE_FILE)


class _Evaluations:
    """The run's evaluations: the curve so far, the best, and what evaluating costs.

    Args:
        config: the run.
        env: the evaluation env (single, the training observation).
        out: the run folder.
        wall: the run's wall time so far [s] (a callable).
        steps: the timesteps the model starts from (a resumed run: later rows are dropped, the
            checkpoint they would have matched was not written).
    """

    def __init__(
        self, config: TrainAgentConfig, env: gym.Env, out: Path, wall: Any, steps: int
    ) -> None:
        self.config, self.env, self.out, self.wall = config, env, out, wall
        self.seeds = [config.eval_seed + k for k in range(config.eval_episodes)]
        self.rows = [row for row in read_curve(out) if row["steps"] <= steps]
        _write_curve(out, self.rows)
        self.best: dict[str, Any] | None = None
        for row in self.rows:
            if _better(row, self.best):
                self.best = _best_record(row)
        if self.best is None:
            self.best = _legacy_best(out, steps)

    def __call__(self, model: Any) -> bool:
        """Evaluate ``model`` now, append the row; True if it is the best so far."""
        started = time.perf_counter()
        row: dict[str, Any] = {
            "steps": int(model.num_timesteps),
            **evaluate_episodes(model, self.env, self.seeds),
        }
        row["eval_s"] = time.perf_counter() - started
        row["wall_s"] = self.wall()
        self.rows.append(row)
        _write_curve(self.out, self.rows)
        if _better(row, self.best):
            self.best = _best_record(row)
            return True
        return False

    @property
    def eval_s(self) -> float:
        """Wall time spent evaluating, over the whole run [s]."""
        return float(sum(row["eval_s"] for row in self.rows))

    @property
    def last_steps(self) -> int:
        return int(self.rows[-1]["steps"]) if self.rows else -1


def _best_record(row: dict[str, Any]) -> dict[str, Any]:
    return {
        "timesteps": int(row["steps"]),
        "mean_return": float(row["mean_return"]),
        "collision_rate": float(row["collision_rate"]),
        "mean_speed": float(row["mean_speed"]),
        # the name the recipe's "best" field had when SB3's EvalCallback chose it
        "mean_reward": float(row["mean_return"]),
    }


def _legacy_best(out: Path, steps: int) -> dict[str, Any] | None:
    """The best of a run started before ``curve.csv`` (SB3 EvalCallback's evaluations.npz)."""
    history = out / "eval" / "evaluations.npz"
    if not history.exists():
        return None
    data = np.load(history)
    keep = data["timesteps"] <= steps
    if not keep.any():
        return None
    means = data["results"][keep].mean(axis=1)
    i = int(np.argmax(means))
    return {"timesteps": int(data["timesteps"][keep][i]), "mean_return": float(means[i]),
            "mean_reward": float(means[i])}  # fmt: skip


def snapshot_dir(out: str | os.PathLike, steps: int) -> Path:
    """Where a run that keeps snapshots keeps the model of its evaluation at ``steps``."""
    return Path(out) / SNAPSHOTS_DIR / f"{int(steps):06d}"


def _evaluation_callback(
    config: TrainAgentConfig,
    evaluations: _Evaluations,
    out: Path,
    wall: Any,
    snapshots: bool = False,
) -> Any:
    """Every ``eval_freq`` steps: evaluate, keep a new best in ``out/best/``, checkpoint.

    ``snapshots``: also keep each evaluated model as an agent in ``out/snapshots/<steps>/``.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class _Evaluate(BaseCallback):
        def _on_training_start(self) -> None:
            done = int(self.model.num_timesteps)
            self.next_at = (done // config.eval_freq + 1) * config.eval_freq

        def _on_step(self) -> bool:
            if self.model.num_timesteps < self.next_at:
                return True
            while self.next_at <= self.model.num_timesteps:
                self.next_at += config.eval_freq
            if evaluations(self.model):
                recipe = _recipe(config, self.model, wall(), evaluations, checkpoint="best")
                save_agent(self.model, out / "best", recipe, overwrite=True)
            if snapshots:
                recipe = _recipe(config, self.model, wall(), evaluations, checkpoint="snapshot")
                save_agent(
                    self.model, snapshot_dir(out, self.model.num_timesteps), recipe, overwrite=True
                )
            # the checkpoint after the curve row: a resumed run drops rows past its checkpoint
            save_checkpoint(self.model, out / CHECKPOINT_FILE)
            (out / "wall_s.txt").write_text(f"{wall():.1f}")
            return True

    return _Evaluate()


def _finished_model(out: Path) -> Path | None:
    """The file that marks ``out`` as a finished run (this format's or the legacy one)."""
    for name in (POLICY_FILE, LEGACY_MODEL_FILE):
        if (out / name).exists():
            return out / name
    return None


def _recipe(
    config: TrainAgentConfig,
    model: Any,
    wall_s: float | None,
    evaluations: _Evaluations | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The agent's provenance: the run, its env, every argument, its cost, its evaluations."""
    steps = int(model.num_timesteps)
    speed: dict[str, Any] = {"steps_per_s": None, "learn_steps_per_s": None}
    if wall_s:
        speed["steps_per_s"] = round(steps / wall_s, 2)
        eval_s = evaluations.eval_s if evaluations is not None else 0.0
        if wall_s > eval_s:
            speed["learn_steps_per_s"] = round(steps / (wall_s - eval_s), 2)
        speed["eval_s"] = round(eval_s, 1)
    recipe = {
        "config": dataclasses.asdict(config),
        "env_id": config.env_id,
        "env_kwargs": config.env_kwargs(),
        "prediction": config.prediction,
        "algorithm_arguments": algorithm_arguments(
            config, env=config.env_id, tensorboard_log="tensorboard"
        ),
        "wall_s": None if wall_s is None else round(wall_s, 1),
        "timesteps": steps,
        **speed,
    }
    if evaluations is not None:
        recipe["best"] = evaluations.best
        recipe["curve"] = CURVE_FILE
    return {
        **recipe,
        **extra,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
        "load_average": _load_average(),
        "versions": _versions(),
    }


def _load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the OS has none)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):  # pragma: no cover - Windows
        return None


def train_agent(
    config: TrainAgentConfig,
    out: str | os.PathLike,
    progress: bool = True,
    vec_env: str = "subproc",
    resume: bool = False,
    snapshots: bool = False,
) -> Path:
    """Train one agent; writes the agent (``policy.safetensors`` + ``config.json``), logs, curve.

    ``out`` must not hold a finished model (nothing a user trained is overwritten). Every
    ``config.eval_freq`` steps, and at the end, the policy plays the same seeded evaluation
    episodes: ``out/curve.csv`` and ``out/curve.png``; the best evaluation so far is kept as an
    agent too, in ``out/best/``, the final model in ``out`` (each recipe's ``checkpoint`` says
    which). The model is checkpointed to ``out/checkpoint.zip`` (SB3's pickle, with
    ``checkpoint.json`` vouching for it) at every evaluation; ``resume=True`` continues from it up
    to ``config.total_timesteps`` (the config must be the one the run started with, except that
    ``total_timesteps`` may grow; a run recorded before a field existed keeps that field's old
    value, :data:`agents.rl_config.LEGACY_FIELDS`), after :func:`verify_checkpoint` has proven
    that this user's training wrote it.

    Args:
        config: the run.
        out: the run folder.
        progress: show SB3's progress bar.
        vec_env: ``subproc`` (one process per env when ``n_envs`` > 1) or ``dummy`` (all in
            this process).
        resume: continue the run in ``out`` from its checkpoint.
        snapshots: keep the model of every evaluation as an agent in ``out/snapshots/<steps>/``
            (:func:`snapshot_dir`; ~0.8 MB each for the graph kinds), for model selection on
            validation episodes (``benchmarks/rl_validate.py``).

    Returns:
        The agent directory, loadable with :class:`SB3Agent`.

    Raises:
        FileExistsError: ``out`` holds a finished model, or an unfinished run without ``resume``.
        AgentFileError: on resume, a checkpoint that does not verify (nothing is unpickled).
    """
    if vec_env not in ("subproc", "dummy"):
        raise ValueError(f"vec_env must be 'subproc' or 'dummy'; got {vec_env!r}")
    out = Path(out)
    # before anything is written or any env started: refuse pickles this user did not write
    trusted, config = _check_run_folder(out, config, resume)
    out.mkdir(parents=True, exist_ok=True)
    (out / "train_config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    (out / "monitor").mkdir(exist_ok=True)
    # a resumed run appends to its Monitor logs
    env, eval_env = training_envs(config, out, vec_env, append=trusted is not None)
    try:
        model = _make_model(config, env, str(out / "tensorboard"))
        previous_wall = 0.0
        if trusted is not None:
            model, previous_wall = _resumed_model(config, trusted, env, out)
        started = time.perf_counter()

        def wall() -> float:
            return previous_wall + time.perf_counter() - started

        evaluations = _Evaluations(config, eval_env, out, wall, int(model.num_timesteps))
        remaining = max(config.total_timesteps - int(model.num_timesteps), 0)
        try:
            if remaining:
                model.learn(
                    remaining,
                    callback=_evaluation_callback(config, evaluations, out, wall, snapshots),
                    progress_bar=progress,
                    reset_num_timesteps=trusted is None,
                )
            # the final model's row (evaluated unless the last evaluation was at this step)
            if evaluations.last_steps < int(model.num_timesteps) and evaluations(model):
                recipe = _recipe(config, model, wall(), evaluations, checkpoint="best")
                save_agent(model, out / "best", recipe, overwrite=True)
        finally:
            (out / "wall_s.txt").write_text(f"{wall():.1f}")
    finally:
        env.close()
        eval_env.close()
    save_agent(model, out, _recipe(config, model, wall(), evaluations, checkpoint="final"))
    plot_training_curve(out)
    plot_curve(out)
    return out


def _check_run_folder(
    out: Path, config: TrainAgentConfig, resume: bool
) -> tuple[dict[str, bytes] | None, TrainAgentConfig]:
    """Refuse a finished run, or an unfinished one without ``resume`` or with another config.

    Returns:
        On resume, the checkpoint's verified bytes (:func:`verify_checkpoint`), else None; and the
        config to run: ``config``, except that on resume a field the run's record lacks (it
        started before the field existed) and that ``config`` leaves at its default keeps the
        value it had (:data:`agents.rl_config.LEGACY_FIELDS`).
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
        recorded = json.loads(started_config.read_text())
        defaults = dataclasses.asdict(TrainAgentConfig())
        adopted = {
            name: value
            for name, value in dataclasses.asdict(TrainAgentConfig.from_dict(recorded)).items()
            if name not in recorded and getattr(config, name) == defaults[name]
        }
        config = dataclasses.replace(config, **adopted)
        previous = json.loads(json.dumps(dataclasses.asdict(TrainAgentConfig.from_dict(recorded))))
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
    return (verify_checkpoint(out) if resume and checkpoint.exists() else None), config


def training_envs(
    config: TrainAgentConfig,
    out: str | os.PathLike | None = None,
    vec_env: str = "subproc",
    append: bool = False,
) -> tuple[Any, gym.Env]:
    """``(the training envs, the evaluation env)`` of a run, seeded.

    The training envs are a ``VecEnv`` of ``config.n_envs`` envs (Monitor-logged to
    ``out/monitor/`` when ``out`` is given), with the predictions where
    :attr:`TrainAgentConfig.prediction` says (batched: wrapped in
    :class:`envs.vector.ScaleNetVecEnv`); env ``i`` first resets with ``config.seed + i``. The
    evaluation env is one plain env of the same id and observation, predicting for itself.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    kwargs = config.env_kwargs()
    prediction = config.prediction
    subproc = vec_env == "subproc" and config.n_envs > 1
    factories = [
        functools.partial(
            _make_env,
            config.env_id,
            kwargs,
            config.seed + i,
            None if out is None else str(Path(out) / "monitor" / f"env{i}"),
            append,
            prediction,
            subproc,
            collision_penalty=config.collision_penalty,
            reward_speed_range=config.reward_speed_range,
        )
        for i in range(config.n_envs)
    ]
    env = SubprocVecEnv(factories, start_method="spawn") if subproc else DummyVecEnv(factories)
    if prediction == "batched":
        from envs.vector import ScaleNetVecEnv

        env = ScaleNetVecEnv(env)
    eval_prediction = "none" if prediction == "none" else "per-env"
    eval_env = _make_env(
        config.env_id, kwargs, config.eval_seed, prediction=eval_prediction, monitor=False
    )
    return env, eval_env


def _resumed_model(
    config: TrainAgentConfig, trusted: dict[str, bytes], env: Any, out: Path
) -> tuple[Any, float]:
    """``(the model of the verified checkpoint, the wall time [s] its run had taken)``."""
    model = model_class(config).load(
        io.BytesIO(trusted[CHECKPOINT_FILE]),
        env=env,
        device=config.device,
        tensorboard_log=str(out / "tensorboard"),
    )
    if hasattr(model, "load_replay_buffer") and REPLAY_BUFFER_FILE in trusted:
        model.load_replay_buffer(io.BytesIO(trusted[REPLAY_BUFFER_FILE]))
    wall_file = out / "wall_s.txt"
    return model, float(wall_file.read_text()) if wall_file.exists() else 0.0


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
    config = TrainAgentConfig.from_dict(json.loads((out / "train_config.json").read_text()))
    trusted = verify_checkpoint(out)
    model = model_class(config).load(io.BytesIO(trusted[CHECKPOINT_FILE]), device="cpu")
    wall_file = out / "wall_s.txt"
    wall_s = float(wall_file.read_text()) if wall_file.exists() else _monitor_wall(out)
    recipe = _recipe(config, model, wall_s, checkpoint="final", stopped_early=True)
    rows = [row for row in read_curve(out) if row["steps"] <= model.num_timesteps]
    best = None
    for row in rows:
        if _better(row, best):
            best = _best_record(row)
    recipe["best"] = best or _legacy_best(out, int(model.num_timesteps))
    save_agent(model, out, recipe)
    plot_training_curve(out)
    plot_curve(out)
    return out


#: What the Monitor logs of each training episode besides its return, length and time: whether
#: it ended with the ego crashed (highway-env's ``info["crashed"]`` on the last step).
MONITOR_KEYWORDS = ("crashed",)


def _monitor_keywords(monitor_file: str | None, append: bool) -> tuple[str, ...]:
    """:data:`MONITOR_KEYWORDS`, except when appending to a log written without them."""
    if not append or monitor_file is None:
        return MONITOR_KEYWORDS
    path = Path(monitor_file)
    if not path.name.endswith("monitor.csv"):
        path = path.with_name(path.name + ".monitor.csv")
    if not path.exists():
        return MONITOR_KEYWORDS
    lines = path.read_text().splitlines()
    header = lines[1].split(",") if len(lines) > 1 else []
    return MONITOR_KEYWORDS if set(MONITOR_KEYWORDS) <= set(header) else ()


def _monitor_rows(path: Path) -> list[dict[str, str]]:
    """A Monitor log's rows by column (a JSON comment line, then a CSV header)."""
    lines = path.read_text().splitlines()[1:]
    return list(csv.DictReader(lines)) if lines else []


def _monitor_wall(out: Path) -> float | None:
    """Seconds from the start of training to the last finished episode (Monitor's ``t``)."""
    times = []
    for path in (out / "monitor").glob("*.monitor.csv"):
        rows = _monitor_rows(path)
        if rows:
            times.append(float(rows[-1]["t"]))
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
    """Episode returns against timesteps from the Monitor logs, and the evaluations.

    Returns:
        ``train_steps``, ``train_return`` (the training episodes; ``train_crashed``, 1 where
        the episode ended with the ego crashed, where every Monitor log records it), ``eval_steps``,
        ``eval_return`` and, from ``curve.csv``, ``eval_collision_rate``, ``eval_speed``,
        ``eval_wall_s`` (the evaluations; a run started before ``curve.csv`` gives SB3
        EvalCallback's ``eval/evaluations.npz``).
    """
    out = Path(out)
    steps, returns, crashed = [], [], []
    for path in sorted((out / "monitor").glob("*.monitor.csv")):
        elapsed = 0
        for row in _monitor_rows(path):
            elapsed += int(row["l"])
            steps.append(elapsed)
            returns.append(float(row["r"]))
            flag = row.get("crashed")
            crashed.append(float(flag == "True") if flag in ("True", "False") else np.nan)
    curve: dict[str, np.ndarray] = {}
    if steps:
        order = np.argsort(steps, kind="stable")
        n_envs = max(len(list((out / "monitor").glob("*.monitor.csv"))), 1)
        curve["train_steps"] = np.asarray(steps)[order] * n_envs
        curve["train_return"] = np.asarray(returns)[order]
        if not np.isnan(crashed).any():
            curve["train_crashed"] = np.asarray(crashed)[order]
    rows = read_curve(out)
    evaluations = out / "eval" / "evaluations.npz"
    if rows:
        curve["eval_steps"] = np.asarray([int(r["steps"]) for r in rows])
        for key, column in (
            ("eval_return", "mean_return"),
            ("eval_collision_rate", "collision_rate"),
            ("eval_speed", "mean_speed"),
            ("eval_wall_s", "wall_s"),
        ):
            curve[key] = np.asarray([r[column] for r in rows])
    elif evaluations.exists():
        data = np.load(evaluations)
        curve["eval_steps"] = data["timesteps"]
        curve["eval_return"] = data["results"].mean(axis=1)
    return curve


def plot_curve(out: str | os.PathLike) -> Path | None:
    """``curve.png``: the evaluations' mean return and collision rate against timesteps.

    Returns:
        The file, or None without evaluations (or without matplotlib).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - matplotlib is in the test/bench extras
        return None
    out = Path(out)
    curve = training_curve(out)
    if "eval_collision_rate" not in curve:
        return None
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    steps = curve["eval_steps"]
    top.plot(steps, curve["eval_return"], "o-")
    top.set_ylabel("mean return")
    bottom.plot(steps, curve["eval_collision_rate"], "o-", color="C3")
    bottom.set_ylabel("collision rate")
    bottom.set_ylim(-0.05, 1.05)
    bottom.set_xlabel("timesteps")
    episodes = json.loads((out / "train_config.json").read_text()).get("eval_episodes", "?")
    top.set_title(f"{out.name}: {episodes} fixed seeded evaluation episodes", fontsize=9)
    fig.tight_layout()
    path = out / "curve.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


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
    ax.legend(fontsize=8, loc="upper left")
    if "train_crashed" in curve:  # the training episodes' crash rate, where the Monitor logged it
        crashed = curve["train_crashed"]
        window = max(1, min(50, crashed.size // 5))
        rate = np.convolve(crashed, np.ones(window) / window, mode="valid")
        twin = ax.twinx()
        twin.plot(curve["train_steps"][window - 1 :], rate, "k--", lw=1)
        twin.set_ylim(0, 1)
        twin.set_ylabel(f"training crash rate (dashed, mean of {window})", fontsize=8)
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
        #: the run that trained it, as it ran (a recipe older than a field: its old value)
        self.run_config = TrainAgentConfig.from_dict(self.recipe["config"])
        self.algo = self.run_config.algo
        self.obs = self.run_config.obs
        self.name = name or directory.resolve().name
        self.predictor = (
            self.recipe["env_kwargs"]["predictor"] if self.obs != "kinematics" else None
        )
        self.env_config = copy.deepcopy(AGENT_ENV_CONFIG)
        #: the sensing radius its graph was built with in training (None: the wrapper's 50 m)
        self.radius = self.run_config.graph_radius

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
        trained = self.run_config.graph_radius
        if trained is not None:
            try:
                sensed = float(env.get_wrapper_attr("radius"))
            except AttributeError:
                sensed = None
            if sensed is not None and sensed != trained:
                raise ValueError(
                    f"agent {self.name!r} was trained on graphs of the vehicles within "
                    f"{trained:g} m (graph_radius); this env senses {sensed:g} m: give the "
                    f"sweep radius = {trained:g}"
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
