"""Which ``scalenet_sim/<id>`` Gymnasium ids exist, and their registration (string entry points).

Registering imports gymnasium only — not highway-env, not the wrapper, not :mod:`envs` — so
``import scalenet_sim`` registers every id cheaply, and ``gym.make("scalenet_sim:scalenet_sim/
highway-v0")`` works in a freshly spawned process; the entry points live in
:mod:`envs.registration` and are imported when an env is made.

Which ids exist is derived from the installed highway-env, not kept by hand: its registration
calls (``register(id=..., entry_point=...)`` in ``highway_env/__init__.py``) are read from its
source without running it (highway-env's env modules import pygame and the whole simulator), or
from Gymnasium's live registry when highway-env is imported already or its source cannot be read.
Every scenario a release registers is then either wrapped, or refused with a stated reason
(:data:`REFUSED`): multi-agent ids (the wrapper predicts around one ego), and the scenarios
listed in :data:`TRAFFIC_FREE` (no surrounding traffic to predict). ``gym.make`` of a refused id
raises :class:`gymnasium.error.Error` with that reason. A new release's new driving scenario is
wrapped like the others; the test suite makes and checks every wrapped id.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym

__all__ = [
    "NAMESPACE",
    "REFUSED",
    "SCENARIO_IDS",
    "TRAFFIC_FREE",
    "TRAFFIC_IDS",
    "UNTRUNCATED_MAX_STEPS",
    "HighwayScenario",
    "highway_env_scenarios",
    "register_envs",
    "scenario_refusal",
]

NAMESPACE = "scalenet_sim"

#: highway-env scenario modules without surrounding traffic, each with the reason it is not
#: wrapped (keyed by the module of the entry point, so every version of a scenario is covered).
TRAFFIC_FREE = {
    "highway_env.envs.parking_env": (
        "goal-conditioned parking among parked cars: no moving traffic to predict"
    ),
    "highway_env.envs.lane_keeping_env": "a single vehicle following a lane: no traffic",
    "highway_env.envs.random_road_env": (
        "goal reaching on procedurally generated roads with no other vehicles (and it needs "
        "highway-env[random-road])"
    ),
}
_MULTI_AGENT = "multi-agent: the wrapper predicts the traffic around one controlled ego vehicle"


class HighwayScenario(NamedTuple):
    """One id that highway-env registers."""

    id: str
    entry_point: str
    multi_agent: bool
    """Registered with ``additional_wrappers`` (highway-env's ``MultiAgentWrapper``) or named so."""


def _call_name(node: ast.Call) -> str:
    func = node.func
    return func.id if isinstance(func, ast.Name) else getattr(func, "attr", "")


def _scenarios_from_source() -> list[HighwayScenario] | None:
    """highway-env's ``register(...)`` calls, read from its ``__init__.py`` without running it."""
    try:
        spec = importlib.util.find_spec("highway_env")
    except (ImportError, ValueError):
        return None
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        return None
    try:
        tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    except (OSError, SyntaxError, UnicodeDecodeError):
        return None
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call) or _call_name(node) != "register":
            continue
        keywords = {k.arg: k.value for k in node.keywords if k.arg}
        env_id = keywords.get("id", node.args[0] if node.args else None)
        entry = keywords.get("entry_point", node.args[1] if len(node.args) > 1 else None)
        if not (isinstance(env_id, ast.Constant) and isinstance(entry, ast.Constant)):
            return None  # computed ids: this reader cannot be trusted, use the live registry
        multi = "additional_wrappers" in keywords or "multi-agent" in str(env_id.value)
        found.append(HighwayScenario(str(env_id.value), str(entry.value), multi))
    return found or None


def _scenarios_from_registry() -> list[HighwayScenario]:
    """highway-env's ids from Gymnasium's registry (imports highway-env)."""
    import highway_env  # noqa: F401  (registers its ids)

    found = []
    for env_id, spec in gym.registry.items():
        entry = spec.entry_point
        if isinstance(entry, str) and entry.startswith("highway_env."):
            multi = bool(spec.additional_wrappers) or "multi-agent" in env_id
            found.append(HighwayScenario(env_id, entry, multi))
    return found


def highway_env_scenarios(live: bool | None = None) -> list[HighwayScenario]:
    """Every id the installed highway-env registers, in its registration order.

    Args:
        live: read Gymnasium's registry (importing highway-env) instead of highway-env's source;
            None (default): live only when highway-env is imported already or its source cannot
            be read.
    """
    if live is None:
        live = "highway_env" in sys.modules
    found = None if live else _scenarios_from_source()
    return found if found is not None else _scenarios_from_registry()


def scenario_refusal(scenario: HighwayScenario) -> str | None:
    """Why a highway-env scenario is not wrapped, or None when it is."""
    if scenario.multi_agent:
        return _MULTI_AGENT
    return TRAFFIC_FREE.get(scenario.entry_point.partition(":")[0])


def _classify() -> tuple[tuple[str, ...], dict[str, str]]:
    wrapped, refused = [], {}
    for scenario in highway_env_scenarios():
        reason = scenario_refusal(scenario)
        if reason is None:
            wrapped.append(scenario.id)
        else:
            refused[scenario.id] = reason
    return tuple(wrapped), refused


#: The highway-env ids wrapped as ``scalenet_sim/<id>`` (derived from the installed highway-env).
#: REFUSED: the other highway-env ids → why they are not wrapped.
SCENARIO_IDS, REFUSED = _classify()


#: highway-env's merge scenarios never truncate (``_is_truncated`` is False): an ego that stops
#: before the merge would drive forever. Their ``scalenet_sim`` ids get a time limit of this many
#: policy steps (60 s at highway-env's 1 Hz policy; ``gym.make(..., max_episode_steps=N)`` changes
#: it).
UNTRUNCATED_MAX_STEPS = 60
_UNTRUNCATED_MODULES = ("highway_env.envs.merge_env",)


#: The interacting-traffic family (:mod:`envs.traffic`): a driver population at random density,
#: 5 s of warm-up; ``-fast`` on highway-fast-v0 (no NPC-NPC collision checks) for RL training.
TRAFFIC_IDS = {
    "highway-interactive-v0": {"base_id": "highway-v0", "traffic": "heterogeneous"},
    "highway-aggressive-v0": {"base_id": "highway-v0", "traffic": "aggressive"},
    "highway-interactive-fast-v0": {"base_id": "highway-fast-v0", "traffic": "heterogeneous"},
    "highway-aggressive-fast-v0": {"base_id": "highway-fast-v0", "traffic": "aggressive"},
    "highway-reactive-v0": {"base_id": "highway-v0", "traffic": "reactive"},
    "highway-reactive-fast-v0": {"base_id": "highway-fast-v0", "traffic": "reactive"},
}


def register_envs() -> None:
    """Register every ``scalenet_sim/...`` id, wrapped or refused (idempotent, gymnasium only)."""
    for scenario in highway_env_scenarios():
        env_id = f"{NAMESPACE}/{scenario.id}"
        if env_id in gym.registry:
            continue
        reason = REFUSED.get(scenario.id)
        if reason is not None:
            gym.register(
                env_id,
                entry_point="envs.registration:refuse_scenario",
                kwargs={"base_id": scenario.id, "reason": reason},
            )
            continue
        untruncated = scenario.entry_point.partition(":")[0] in _UNTRUNCATED_MODULES
        gym.register(
            env_id,
            entry_point="envs.registration:make_scalenet_env",
            kwargs={"base_id": scenario.id},
            max_episode_steps=UNTRUNCATED_MAX_STEPS if untruncated else None,
        )
    random_id = f"{NAMESPACE}/highway-random-density-v0"
    if random_id not in gym.registry:
        gym.register(random_id, entry_point="envs.registration:make_random_density_env")
    for env_id, kwargs in TRAFFIC_IDS.items():
        if f"{NAMESPACE}/{env_id}" not in gym.registry:
            gym.register(
                f"{NAMESPACE}/{env_id}",
                entry_point="envs.registration:make_traffic_env",
                kwargs=dict(kwargs),
            )
