"""Gymnasium ids ``scalenet_sim/<highway-env id>``: every driving scenario, prediction-augmented.

``import scalenet_sim`` (or ``import envs``) registers them with *string* entry points, so nothing
heavy is imported until an env is made, and ``gym.make("scalenet_sim:scalenet_sim/highway-v0")``
works in a freshly spawned process. ``gym.make(id, config={...}, predictor=..., max_vehicles=...,
radius=...)`` passes its keyword arguments through. Unless the user's ``config`` sets it, the
simulation runs at 10 Hz so that every frame lies on the 0.5 s grid (the wrapper interpolates
where frames do not).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = [
    "NAMESPACE",
    "SCENARIO_IDS",
    "make_random_density_env",
    "make_scalenet_env",
    "register_envs",
]

NAMESPACE = "scalenet_sim"
GRID_SIMULATION_FREQUENCY = 10  # [Hz]: frames every 0.1 s land on the 0.5 s grid

#: highway-env's single-agent driving scenarios (multi-agent, parking and lane-keeping ids are
#: left out: the wrapper predicts traffic around one ego on a road network).
SCENARIO_IDS = (
    "highway-v0",
    "highway-fast-v0",
    "merge-v0",
    "merge-v1",
    "merge-generic-v0",
    "merge-generic-v1",
    "roundabout-v0",
    "roundabout-v1",
    "roundabout-generic-v0",
    "roundabout-generic-v1",
    "exit-v0",
    "exit-v1",
    "intersection-v0",
    "intersection-v1",
    "intersection-v2",
    "two-way-v0",
    "u-turn-v0",
    "u-turn-v1",
    "racetrack-v0",
    "racetrack-v1",
    "racetrack-large-v0",
    "racetrack-large-v1",
    "racetrack-oval-v0",
    "racetrack-oval-v1",
)


def _make_base(base_id: str, config: dict | None, render_mode: str | None) -> gym.Env:
    import highway_env  # noqa: F401  (registers the base ids)

    env = gym.make(base_id, render_mode=render_mode)
    settings = {"simulation_frequency": GRID_SIMULATION_FREQUENCY, **(config or {})}
    env.unwrapped.configure(settings)
    # highway-env builds its spaces at construction and again at reset: build them for this
    # config now, so the wrapper declares the right spaces and agents see the right action type.
    env.unwrapped.define_spaces()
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


#: highway-env's merge scenarios never truncate (``_is_truncated`` is False): an ego that stops
#: before the merge would drive forever. Their ``scalenet_sim`` ids get a time limit of this many
#: policy steps (60 s at highway-env's 1 Hz policy; ``gym.make(..., max_episode_steps=N)`` changes
#: it).
UNTRUNCATED_MAX_STEPS = 60
_UNTRUNCATED = ("merge-v0", "merge-v1", "merge-generic-v0", "merge-generic-v1")


def register_envs() -> None:
    """Register every ``scalenet_sim/...`` id (idempotent)."""
    for base_id in SCENARIO_IDS:
        env_id = f"{NAMESPACE}/{base_id}"
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point="envs.registration:make_scalenet_env",
                kwargs={"base_id": base_id},
                max_episode_steps=UNTRUNCATED_MAX_STEPS if base_id in _UNTRUNCATED else None,
            )
    random_id = f"{NAMESPACE}/highway-random-density-v0"
    if random_id not in gym.registry:
        gym.register(random_id, entry_point="envs.registration:make_random_density_env")
