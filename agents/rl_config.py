"""What an RL training run is: :class:`TrainAgentConfig` and every hyper-parameter it implies.

The algorithm's arguments are :func:`hyperparameters` (the run's ``learning_rate`` and ``gamma``
plus :data:`ALGO_SETTINGS`), the policy's are :func:`policy_kwargs` (the features extractor and
the network sizes); an agent's recipe records both (:mod:`agents.agent_files`), so an agent is
rebuilt from exactly what trained it.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any, Literal, get_args

from agents.base import AGENT_ENV_CONFIG

__all__ = [
    "ALGOS",
    "ALGO_SETTINGS",
    "OBS_KINDS",
    "TRAIN_ENV_ID",
    "TrainAgentConfig",
    "algo_class",
    "describe_policy_kwargs",
    "hyperparameters",
    "policy_kwargs",
]

ObsKind = Literal["kinematics", "graph", "graph+predictions"]
Algo = Literal["ppo", "dqn"]
OBS_KINDS: tuple[str, ...] = get_args(ObsKind)
ALGOS: tuple[str, ...] = get_args(Algo)
TRAIN_ENV_ID = "scalenet_sim/highway-random-density-v0"


@dataclasses.dataclass
class TrainAgentConfig:
    """One RL training run (recorded as ``config.json`` next to the model).

    Traffic is drawn per episode by :class:`envs.RandomDensity` (``vehicles_count`` and
    ``vehicles_density`` ranges) on ``scalenet_sim/highway-random-density-v0``, with the
    evaluation action set-points (:data:`agents.AGENT_ENV_CONFIG`).
    """

    algo: Algo = "ppo"
    """Stable-Baselines3 algorithm."""
    obs: ObsKind = "graph+predictions"
    """What the policy observes: the env's kinematics, the scene graph, or graph + predictions."""
    predictor: str = "scalenet"
    """Predictor of the trajectories in a ``graph+predictions`` observation (else unused)."""
    total_timesteps: int = 20_000
    """Environment steps of the run [steps, all envs together]."""
    n_envs: int = 2
    """Parallel training envs."""
    seed: int = 0
    """Seeds the algorithm; training env i resets with seed + i, the evaluation env 10000 + seed."""
    duration: int = 30
    """Episode length [s]."""
    vehicles_count: tuple[int, int] = (10, 30)
    """Range of highway-env ``vehicles_count``, drawn per episode."""
    vehicles_density: tuple[float, float] = (0.5, 2.5)
    """Range of highway-env ``vehicles_density``, drawn per episode."""
    eval_freq: int = 2_000
    """Steps between evaluations (and checkpoints) [steps, all envs together]."""
    eval_episodes: int = 5
    """Episodes per evaluation."""
    learning_rate: float = 5e-4
    """Learning rate of the algorithm's optimiser."""
    gamma: float = 0.8
    """Discount factor."""
    device: str = "cpu"
    """Torch device of the policy: ``cpu`` or ``cuda``."""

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


def policy_kwargs(obs: str, features_dim: int = 128, hidden: int = 64) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` selecting the features extractor for an observation kind.

    Every size is stated, defaults included, so the agent's recipe records all of them.
    """
    # imported here: the run config (and the CLI that reads it) needs neither torch nor SB3
    from agents.extractors import GraphPredictionExtractor, KinematicsExtractor

    if obs not in OBS_KINDS:
        raise ValueError(f"obs must be one of {OBS_KINDS}; got {obs!r}")
    if obs == "kinematics":
        return {"features_extractor_class": KinematicsExtractor, "net_arch": [256, 256]}
    return {
        "features_extractor_class": GraphPredictionExtractor,
        "features_extractor_kwargs": {
            "features_dim": features_dim,
            "hidden": hidden,
            "use_predictions": obs == "graph+predictions",
        },
        "net_arch": [128, 128],
    }


#: The algorithm arguments of each algorithm besides ``learning_rate`` and ``gamma``.
ALGO_SETTINGS: dict[str, dict[str, int | float]] = {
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


def hyperparameters(config: TrainAgentConfig) -> dict[str, int | float]:
    """Every algorithm argument ``agents.rl._make_model`` passes, besides the policy and the I/O."""
    return {
        "learning_rate": config.learning_rate,
        "gamma": config.gamma,
        **ALGO_SETTINGS[config.algo],
    }


def algo_class(algo: str) -> type:
    """The Stable-Baselines3 class of ``algo`` (imported on use: SB3 is heavy)."""
    from stable_baselines3 import DQN, PPO

    return {"ppo": PPO, "dqn": DQN}[algo]


def describe_policy_kwargs(obs: str) -> dict[str, Any]:
    """:func:`policy_kwargs` as data (classes by name)."""
    return {
        key: value.__name__ if isinstance(value, type) else value
        for key, value in policy_kwargs(obs).items()
    }
