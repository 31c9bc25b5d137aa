"""The agent protocol, the registry behind ``agents.load(name)``, and the evaluation env config.

Every agent follows one small protocol::

    agent = agents.load("planner-scalenet")
    env = gym.make("scalenet_sim/highway-v0", predictor=agent.predictor, config=agent.env_config)
    agent.attach(env)                 # agents that read the simulator need the env
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    while not done:
        action = agent.act(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)

``predictor`` names the predictions an agent needs from :class:`envs.ScaleNetObservation`
(``None`` when any will do — the evaluator then uses the cheapest, ``"cv"``).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym

__all__ = [
    "AGENT_ENV_CONFIG",
    "TARGET_SPEEDS",
    "Agent",
    "BaseAgent",
    "agent_names",
    "load",
    "register_agent",
]

#: Cruise-control set-points [m/s] of the meta-actions used for evaluation and RL training.
#: highway-env's default, (20, 25, 30), cannot slow the ego below 20 m/s: in dense or congested
#: traffic no agent could then drive safely, whatever it predicts.
TARGET_SPEEDS = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)

#: The highway-env config every agent is evaluated (and the RL agents trained) with, on top of the
#: scenario's own defaults: meta-actions with the set-points above.
AGENT_ENV_CONFIG: dict[str, Any] = {
    "action": {"type": "DiscreteMetaAction", "target_speeds": list(TARGET_SPEEDS)},
}


@runtime_checkable
class Agent(Protocol):
    """What the evaluator needs from an agent."""

    name: str
    predictor: str | None

    def attach(self, env: gym.Env) -> None:
        """Bind to the env the agent will act in (called once per env, before ``reset``)."""

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` seeds any randomness of the agent's own."""

    def act(self, observation: Any, info: dict) -> Any:
        """The action for this observation, valid in the env's action space."""


class BaseAgent:
    """Defaults for the protocol: no predictor preference, no own randomness, env kept."""

    name = "agent"
    predictor: str | None = None
    #: The sensing radius [m] the agent's observation needs (an RL agent trained with
    #: ``graph_radius``); None: any. Optional (not part of :class:`Agent`): the evaluator's
    #: sweeps sense their ``radius``, and such an agent's ``attach`` refuses another one.
    radius: float | None = None

    def __init__(self) -> None:
        self.env: gym.Env | None = None
        self.env_config: dict[str, Any] = copy.deepcopy(AGENT_ENV_CONFIG)

    def attach(self, env: gym.Env) -> None:
        """Keep the env; subclasses check that it is one they can drive."""
        self.env = env

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset by default."""

    def act(self, observation: Any, info: dict) -> Any:  # pragma: no cover - abstract
        """Subclasses decide."""
        raise NotImplementedError

    def _base(self) -> Any:
        if self.env is None:
            raise RuntimeError(
                f"agent {self.name!r} reads the simulator: call agent.attach(env) before act()"
            )
        return self.env.unwrapped

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, predictor={self.predictor!r})"


_REGISTRY: dict[str, Callable[..., Agent]] = {}


def register_agent(name: str, factory: Callable[..., Agent], overwrite: bool = False) -> None:
    """Make ``agents.load(name)`` call ``factory(**kwargs)``.

    Raises:
        ValueError: the name is taken (pass ``overwrite=True`` to replace it on purpose).
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"agent names are non-empty strings; got {name!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"an agent named {name!r} is registered already")
    _REGISTRY[name] = factory


def agent_names() -> list[str]:
    """Every registered agent name, sorted."""
    return sorted(_REGISTRY)


def load(name: str | Agent, env: gym.Env | None = None, **kwargs: Any) -> Agent:
    """A ready agent by registered name (``idm``, ``planner-scalenet``, ``ppo-pred``, …).

    Args:
        name: a registered name, or an agent (returned as is).
        env: if given, the agent is attached to it.
        **kwargs: passed to the agent's factory.

    Raises:
        KeyError: no agent has that name (the message lists those that do).
    """
    if isinstance(name, str):
        if name not in _REGISTRY:
            raise KeyError(
                f"no agent named {name!r}; registered agents: {', '.join(agent_names())}"
            )
        agent = _REGISTRY[name](**kwargs)
    elif isinstance(name, Agent):
        agent = name
    else:
        raise TypeError(f"expected an agent name or an Agent; got {type(name).__name__}")
    if env is not None:
        agent.attach(env)
    return agent
