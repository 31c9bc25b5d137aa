"""Trivial reference agents: a constant action, and uniformly random actions."""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import BaseAgent

__all__ = ["ConstantAgent", "RandomAgent"]


class ConstantAgent(BaseAgent):
    """Always the same action (``IDLE``, 1, by default): the ego keeps its lane and set-point."""

    name = "idle"

    def __init__(self, action: Any = 1) -> None:
        super().__init__()
        self.action = action

    def act(self, observation: Any, info: dict) -> Any:
        """The constant action."""
        return self.action


class RandomAgent(BaseAgent):
    """Uniform samples of the env's action space, reproducible from ``reset(seed)``."""

    name = "random"

    def __init__(self) -> None:
        super().__init__()
        self._space: gym.Space | None = None
        self._seed: int | None = None

    def attach(self, env: gym.Env) -> None:
        """Sample from this env's action space."""
        super().attach(env)
        self._space = copy.deepcopy(env.action_space)  # its own generator: the env's is left alone
        self._space.seed(self._seed)

    def reset(self, seed: int | None = None) -> None:
        """Reseed the sampler (None: fresh entropy)."""
        self._seed = seed
        if self._space is not None:
            self._space.seed(seed)

    def act(self, observation: Any, info: dict) -> Any:
        """A uniform sample of the action space."""
        if self._space is None:
            raise RuntimeError("agent 'random' samples the env's action space: attach(env) first")
        sample = self._space.sample()
        return int(sample) if isinstance(sample, np.integer) else sample
