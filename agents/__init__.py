"""Agents for closed-loop evaluation: rule-based planners and Stable-Baselines3 policies.

``agents.load(name)`` returns a ready agent; ``agents.agent_names()`` lists the names. Every agent
follows :class:`agents.base.Agent`: ``attach(env)``, ``reset(seed)``, ``act(observation, info)``,
and a ``predictor`` attribute naming the predictions it needs from the wrapper.
"""

from __future__ import annotations

from agents.base import (
    AGENT_ENV_CONFIG,
    TARGET_SPEEDS,
    Agent,
    BaseAgent,
    agent_names,
    load,
    register_agent,
)
from agents.lattice import LatticeConfig, TrajectoryPlanner
from agents.rl_config import shipped_agent_names
from agents.rule import IDMAgent, PlannerConfig, PredictivePlanner
from agents.simple import ConstantAgent, RandomAgent


def _load_shipped(name: str) -> Agent:
    from agents.rl import load_shipped  # SB3 is heavy: import on use

    return load_shipped(name)


register_agent("idle", ConstantAgent)
register_agent("random", RandomAgent)
register_agent("idm", IDMAgent)
for _name in shipped_agent_names():
    register_agent(_name, lambda _n=_name: _load_shipped(_n))
for _predictor in ("cv", "vlstm", "cslstm", "scalenet", "scalenet-r", "oracle"):
    register_agent(
        f"planner-{_predictor}",
        lambda _p=_predictor, **kwargs: PredictivePlanner(predictor=_p, **kwargs),
    )
    register_agent(
        f"lattice-{_predictor}",
        lambda _p=_predictor, **kwargs: TrajectoryPlanner.from_params(_p, **kwargs),
    )

__all__ = [
    "AGENT_ENV_CONFIG",
    "TARGET_SPEEDS",
    "Agent",
    "BaseAgent",
    "ConstantAgent",
    "IDMAgent",
    "LatticeConfig",
    "PlannerConfig",
    "PredictivePlanner",
    "RandomAgent",
    "TrajectoryPlanner",
    "agent_names",
    "load",
    "register_agent",
]
