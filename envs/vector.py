"""Batched prediction across vector envs: one predictor pass for every sub-env of a step.

SCALE-Net predicts every vehicle of a scene in one pass whatever their number; these wrappers
apply the same scalability across environments. Each sub-env's :class:`envs.ScaleNetObservation`
is switched to deferred prediction (:meth:`~envs.ScaleNetObservation.defer_predictions`): it
records the history and builds the scene graph as always but leaves ``predictions`` and
``prediction_mask`` at 0 and puts the predictor's input (a :class:`~envs.wrapper.PendingPrediction`,
a few small arrays) into its ``info``. The wrapper collects those of every sub-env — at reset,
at every step, and the terminal observation of an episode that ended — runs
:meth:`~scalenet_sim.predictors.Predictor.predict_batch` once in the main process, and fills
the predictions in exactly as the per-env wrapper would (same predictor, same clipping), so the
observations are the same and subprocess workers never run the predictor.

- :class:`ScaleNetVecEnv` — a Stable-Baselines3 ``VecEnvWrapper`` (over ``DummyVecEnv`` or
  ``SubprocVecEnv``);
- :class:`ScaleNetVectorObservation` — a Gymnasium ``VectorWrapper`` (over ``SyncVectorEnv`` or
  ``AsyncVectorEnv``, either autoreset mode that keeps observations: next-step or same-step).

The predictor is the one the sub-envs were made with (loaded once here), unless one is given.
The oracle cannot be deferred (it simulates each env ahead) and is refused.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from envs import spec
from envs.wrapper import PENDING, PendingPrediction, WallTime, fill_predictions
from scalenet_sim.predictors import Predictor, load_predictor

__all__ = ["ScaleNetVecEnv", "ScaleNetVectorObservation", "predict_pending"]


def _main_predictor(sources: Sequence[tuple[Any, float]], predictor: Any) -> Predictor:
    """The predictor of the sub-envs (``(predictor, radius)`` each), loaded once."""
    radii = {float(radius) for _, radius in sources}
    if len(radii) != 1:
        raise ValueError(f"the sub-envs have different sensing radii {sorted(radii)}")
    chosen = predictor if predictor is not None else sources[0][0]
    kinds = {str(s) if isinstance(s, str | os.PathLike) else type(s).__name__ for s, _ in sources}
    if predictor is None and len(kinds) > 1:
        raise ValueError(f"the sub-envs use different predictors {sorted(kinds)}; pass predictor=")
    return load_predictor(chosen, radius=radii.pop())


def predict_pending(
    predictor: Predictor,
    pending: Sequence[PendingPrediction],
    observations: Sequence[dict[str, np.ndarray]],
    bounds: gym.spaces.Box,
) -> float:
    """Predict the pending scenes in one pass and fill each observation in place.

    Returns:
        The wall time of the pass [ms] (0 without pending scenes).
    """
    if not pending:
        return 0.0
    started = time.perf_counter()
    predictions = predictor.predict_batch(
        [p.states for p in pending], [p.valid for p in pending], ego=0
    )
    for item, prediction, observation in zip(pending, predictions, observations, strict=True):
        fill_predictions(observation, item.slots, prediction.future, prediction.valid, bounds)
    return (time.perf_counter() - started) * 1e3


def _slot(observation: dict[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
    """Views of sub-env ``i``'s prediction arrays in a stacked vector observation."""
    return {key: observation[key][i] for key in (spec.PREDICTIONS, spec.PREDICTION_MASK)}


def _time_infos(infos: Sequence[dict], indices: Sequence[int], ms: float, batch: int) -> None:
    for i in indices:
        infos[i]["prediction_ms"] = WallTime(ms)
        infos[i]["prediction_batch"] = batch


class ScaleNetVecEnv(VecEnvWrapper):
    """Stable-Baselines3 ``VecEnvWrapper``: one predictor pass per step for all sub-envs.

    Args:
        venv: a ``VecEnv`` whose sub-envs contain a :class:`envs.ScaleNetObservation`.
        predictor: what to predict with (default: the sub-envs' own predictor).

    ``info["prediction_ms"]`` of every sub-env becomes the wall time of the batched pass and
    ``info["prediction_batch"]`` the number of scenes in it.
    """

    def __init__(self, venv: VecEnv, predictor: Any = None) -> None:
        sources = venv.env_method("defer_predictions", True)
        self.predictor = _main_predictor(sources, predictor)
        super().__init__(venv)
        self._bounds = venv.observation_space[spec.PREDICTIONS]

    def reset(self) -> Any:
        """Reset every sub-env and predict for all of them in one pass."""
        obs = self.venv.reset()
        reset_infos = self.venv.reset_infos
        indices = list(range(self.num_envs))
        pending = [reset_infos[i].pop(PENDING) for i in indices]
        ms = predict_pending(
            self.predictor, pending, [_slot(obs, i) for i in indices], self._bounds
        )
        _time_infos(reset_infos, indices, ms, len(pending))
        self.reset_infos = reset_infos
        return obs

    def step_wait(self) -> Any:
        """Step every sub-env; predict for every new (and every terminal) observation."""
        obs, rewards, dones, infos = self.venv.step_wait()
        reset_infos = self.venv.reset_infos
        pending, targets, indices = [], [], []
        for i in range(self.num_envs):
            item = infos[i].pop(PENDING, None)
            if dones[i]:
                # The step's info holds the terminal observation's scene, the reset info the
                # scene of the first observation of the next episode.
                if item is not None and "terminal_observation" in infos[i]:
                    pending.append(item)
                    targets.append(infos[i]["terminal_observation"])
                item = reset_infos[i].pop(PENDING, None)
            if item is not None:
                pending.append(item)
                targets.append(_slot(obs, i))
                indices.append(i)
        ms = predict_pending(self.predictor, pending, targets, self._bounds)
        _time_infos(infos, indices, ms, len(pending))
        self.reset_infos = reset_infos
        return obs, rewards, dones, infos


class ScaleNetVectorObservation(gym.vector.VectorWrapper):
    """Gymnasium ``VectorWrapper``: one predictor pass per step for all sub-envs.

    Args:
        env: a ``gymnasium.vector.VectorEnv`` (``SyncVectorEnv``, ``AsyncVectorEnv``) whose
            sub-envs contain a :class:`envs.ScaleNetObservation`.
        predictor: what to predict with (default: the sub-envs' own predictor).
    """

    def __init__(self, env: gym.vector.VectorEnv, predictor: Any = None) -> None:
        super().__init__(env)
        sources = env.call("defer_predictions", True)
        self.predictor = _main_predictor(sources, predictor)
        self._bounds = env.single_observation_space[spec.PREDICTIONS]

    def _fill(self, obs: dict[str, np.ndarray], infos: dict[str, Any]) -> None:
        pending, targets = [], []
        indices = []
        final = infos.get("final_obs")
        if final is not None:  # same-step autoreset: the episodes that ended this step
            final_info = infos["final_info"]
            for i in np.flatnonzero(infos["_final_obs"]):
                item = final_info.get(PENDING, [None] * self.num_envs)[i]
                if item is not None:
                    pending.append(item)
                    targets.append(final[i])
            final_info.pop(PENDING, None)
            final_info.pop("_" + PENDING, None)
        items = infos.pop(PENDING, None)
        mask = infos.pop("_" + PENDING, None)
        if items is not None:
            for i in np.flatnonzero(mask):
                pending.append(items[i])
                targets.append(_slot(obs, i))
                indices.append(int(i))
        ms = predict_pending(self.predictor, pending, targets, self._bounds)
        if indices:
            times = np.zeros(self.num_envs)
            times[indices] = ms
            infos["prediction_ms"] = times
            infos["prediction_batch"] = np.full(self.num_envs, len(pending))

    def reset(self, *, seed: Any = None, options: dict | None = None) -> tuple[Any, dict]:
        """Reset every sub-env and predict for all of them in one pass."""
        obs, infos = self.env.reset(seed=seed, options=options)
        self._fill(obs, infos)
        return obs, infos

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict]:
        """Step every sub-env and predict for every new observation in one pass."""
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        self._fill(obs, infos)
        return obs, rewards, terminated, truncated, infos
