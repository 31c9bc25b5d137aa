"""Gymnasium ids ``scalenet_sim/<highway-env id>``: every driving scenario, prediction-augmented.

``import scalenet_sim`` (or ``import envs``) registers them with *string* entry points, so nothing
heavy is imported until an env is made, and ``gym.make("scalenet_sim:scalenet_sim/highway-v0")``
works in a freshly spawned process. ``gym.make(id, config={...}, predictor=..., max_vehicles=...,
radius=...)`` passes its keyword arguments through. Unless the user's ``config`` sets it, the
simulation runs at 10 Hz so that every frame lies on the 0.5 s grid (the wrapper interpolates
where frames do not).

Which ids exist is derived from the installed highway-env, not kept by hand: its registration
calls (``register(id=..., entry_point=...)`` in ``highway_env/__init__.py``) are read from its
source without running it (so registering stays cheap: highway-env's env modules import pygame
and the whole simulator), or from Gymnasium's live registry when highway-env is imported already
or its source cannot be read. Every scenario a release registers is then either wrapped, or
refused with a stated reason (:data:`REFUSED`): multi-agent ids (the wrapper predicts around one
ego), and the scenarios listed in :data:`TRAFFIC_FREE` (no surrounding traffic to predict).
``gym.make`` of a refused id raises :class:`gymnasium.error.Error` with that reason. A new
release's new driving scenario is wrapped like the others; the test suite makes and checks
every wrapped id.
"""

from __future__ import annotations

import ast
import difflib
import importlib.util
import math
import sys
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym

__all__ = [
    "NAMESPACE",
    "REFUSED",
    "SCENARIO_IDS",
    "TRAFFIC_FREE",
    "HighwayScenario",
    "check_config_keys",
    "fit_simulation_frequency",
    "highway_env_scenarios",
    "make_random_density_env",
    "make_scalenet_env",
    "refuse_scenario",
    "register_envs",
    "scenario_refusal",
]

NAMESPACE = "scalenet_sim"
GRID_SIMULATION_FREQUENCY = 10  # [Hz]: frames every 0.1 s land on the 0.5 s grid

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


def fit_simulation_frequency(config: dict[str, Any], user: dict[str, Any] | None) -> dict[str, Any]:
    """The simulation frequency a config needs so that every policy step is whole frames.

    highway-env simulates ``int(simulation_frequency // policy_frequency)`` frames per step while
    its clock advances ``1 / policy_frequency``: a policy faster than the simulation freezes the
    world (0 frames), and one that does not divide it runs mis-timed steps. When the user's config
    does not set ``simulation_frequency``, the 10 Hz default is raised to the smallest frequency
    ≥ 10 Hz that is a whole multiple of the policy frequency and of 2 Hz (the 0.5 s grid), e.g.
    30 Hz for a 15 Hz policy, 12 Hz for 4 Hz; otherwise, or when no such frequency exists (a
    policy frequency that is not a whole number and does not divide 10 Hz), the config is refused.

    Args:
        config: the complete highway-env config (defaults with the user's settings applied).
        user: the settings the user gave (to tell a chosen simulation frequency from the default).

    Returns:
        ``config`` with ``simulation_frequency`` set.

    Raises:
        ValueError: the frequencies, named with their values.
    """
    policy = config.get("policy_frequency")
    simulation = config.get("simulation_frequency")
    for name, value in (("policy_frequency", policy), ("simulation_frequency", simulation)):
        if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
            raise ValueError(f"{name} must be a positive number [Hz]; got {value!r}")
        if value != value or value == float("inf"):  # NaN or infinite
            raise ValueError(f"{name} must be a finite number [Hz]; got {value!r}")
    frames = simulation / policy
    if abs(frames - round(frames)) < 1e-9 and round(frames) >= 1:
        return config
    chosen = "simulation_frequency" in (user or {})
    if not chosen and float(policy).is_integer():
        step = math.lcm(int(policy), 2)
        fitted = step * math.ceil(GRID_SIMULATION_FREQUENCY / step)
        return {**config, "simulation_frequency": fitted}
    raise ValueError(
        f"policy_frequency {policy:g} Hz does not divide simulation_frequency {simulation:g} Hz "
        f"into a whole number of frames >= 1 (it gives {frames:.3g}; highway-env would simulate "
        f"int({simulation:g} // {policy:g}) = {int(simulation // policy)} frames per step while "
        f"its clock advances {1 / policy:.3g} s). Choose a simulation_frequency that is a whole "
        "multiple of policy_frequency (and of 2 Hz, for the 0.5 s grid)"
    )


def check_config_keys(config: dict[str, Any] | None, defaults: dict[str, Any], where: str) -> None:
    """Refuse top-level settings that the scenario does not have (highway-env ignores them).

    Args:
        config: the user's highway-env settings.
        defaults: the scenario's ``default_config()``.
        where: what the settings are, for the message (e.g. ``"highway-v0 config"``).

    Raises:
        ValueError: naming every unknown key and, for each, the closest valid key.
    """
    if config is None:
        return
    if not isinstance(config, dict):
        raise ValueError(f"{where} must be a dict of highway-env settings; got {config!r}")
    unknown = sorted(k for k in config if k not in defaults)
    if not unknown:
        return
    hints = []
    for key in unknown:
        close = difflib.get_close_matches(str(key), list(defaults), n=1, cutoff=0.6)
        hints.append(f"{key!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    raise ValueError(
        f"{where}: unknown highway-env setting(s) {', '.join(hints)}; highway-env would ignore "
        f"them silently. Valid keys: {', '.join(sorted(defaults))}"
    )


def _make_base(base_id: str, config: dict | None, render_mode: str | None) -> gym.Env:
    import highway_env  # noqa: F401  (registers the base ids)

    env = gym.make(base_id, render_mode=render_mode)
    check_config_keys(config, env.unwrapped.default_config(), f"{base_id} config")
    settings = {"simulation_frequency": GRID_SIMULATION_FREQUENCY, **(config or {})}
    base = env.unwrapped
    base.configure(settings)
    base.configure(fit_simulation_frequency(base.config, config))
    # highway-env builds its spaces at construction and again at reset: build them for this
    # config now, so the wrapper declares the right spaces and agents see the right action type.
    base.define_spaces()
    return env


def make_scalenet_env(
    base_id: str,
    config: dict | None = None,
    predictor: Any = "scalenet",
    max_vehicles: int = 16,
    radius: float = 50.0,
    render_mode: str | None = None,
) -> gym.Env:
    """Entry point of every ``scalenet_sim/<id>``: the highway-env id wrapped for prediction."""
    from envs.wrapper import ScaleNetObservation

    env = _make_base(base_id, config, render_mode)
    return ScaleNetObservation(env, predictor=predictor, max_vehicles=max_vehicles, radius=radius)


def make_random_density_env(
    config: dict | None = None,
    predictor: Any = "scalenet",
    max_vehicles: int = 16,
    radius: float = 50.0,
    vehicles_count: tuple[int, int] = (20, 60),
    vehicles_density: tuple[float, float] = (0.5, 2.5),
    render_mode: str | None = None,
) -> gym.Env:
    """Entry point of ``scalenet_sim/highway-random-density-v0``."""
    from envs.density import RandomDensity
    from envs.wrapper import ScaleNetObservation

    env = RandomDensity(
        _make_base("highway-v0", config, render_mode), vehicles_count, vehicles_density
    )
    return ScaleNetObservation(env, predictor=predictor, max_vehicles=max_vehicles, radius=radius)


def refuse_scenario(base_id: str, reason: str, **_: Any) -> gym.Env:
    """Entry point of a refused ``scalenet_sim/<id>``: raises with the reason.

    Raises:
        gymnasium.error.Error: always, naming the id and why it is not wrapped.
    """
    raise gym.error.Error(
        f"{NAMESPACE}/{base_id} is not available: highway-env's {base_id} is {reason}. "
        f"Wrapped scenarios: {', '.join(SCENARIO_IDS)}"
    )


#: highway-env's merge scenarios never truncate (``_is_truncated`` is False): an ego that stops
#: before the merge would drive forever. Their ``scalenet_sim`` ids get a time limit of this many
#: policy steps (60 s at highway-env's 1 Hz policy; ``gym.make(..., max_episode_steps=N)`` changes
#: it).
UNTRUNCATED_MAX_STEPS = 60
_UNTRUNCATED_MODULES = ("highway_env.envs.merge_env",)


def register_envs() -> None:
    """Register every ``scalenet_sim/...`` id, wrapped or refused (idempotent)."""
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
