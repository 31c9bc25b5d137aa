"""Gymnasium ids ``scalenet_sim/<highway-env id>``: the factories behind them.

Which ids exist (``SCENARIO_IDS``, ``REFUSED``), and their registration with string entry points,
is :mod:`scalenet_sim.gym_ids` (so that ``import scalenet_sim`` registers them without importing
this package). This module holds what making an env needs: the
entry points (:func:`make_scalenet_env`, :func:`make_random_density_env`, :func:`refuse_scenario`),
the check of a config's keys against the scenario's, and the fit of the simulation frequency.
``gym.make(id, config={...}, predictor=..., max_vehicles=..., radius=...)`` passes its keyword
arguments through. Unless the user's ``config`` sets it, the simulation runs at 10 Hz so that
every frame lies on the 0.5 s grid (the wrapper interpolates where frames do not); the ``-fast``
ids keep highway-fast's own 5 Hz where their policy frequency divides it.
"""

from __future__ import annotations

import difflib
import math
from typing import Any

import gymnasium as gym

from scalenet_sim.gym_ids import NAMESPACE, SCENARIO_IDS

__all__ = [
    "check_config_keys",
    "fit_simulation_frequency",
    "make_random_density_env",
    "make_scalenet_env",
    "make_traffic_env",
    "refuse_scenario",
]

GRID_SIMULATION_FREQUENCY = 10  # [Hz]: frames every 0.1 s land on the 0.5 s grid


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

    from envs.highway import snapshot_vehicle_constants

    snapshot_vehicle_constants()  # before any env of this process can rewrite them
    env = gym.make(base_id, render_mode=render_mode)
    defaults = env.unwrapped.default_config()
    check_config_keys(config, defaults, f"{base_id} config")
    # The -fast scenarios keep their own (5 Hz) simulation where the policy frequency divides it;
    # the history interpolates the off-grid frames. Every other id runs at 10 Hz.
    frequency = defaults["simulation_frequency"] if _is_fast(base_id) else GRID_SIMULATION_FREQUENCY
    settings = {"simulation_frequency": frequency, **(config or {})}
    base = env.unwrapped
    base.configure(settings)
    base.configure(fit_simulation_frequency(base.config, config))
    # highway-env builds its spaces at construction and again at reset: build them for this
    # config now, so the wrapper declares the right spaces and agents see the right action type.
    base.define_spaces()
    from envs.highway import tolerate_continuous_actions

    tolerate_continuous_actions(base)
    return env


def _is_fast(base_id: str) -> bool:
    """Whether ``base_id`` is one of highway-env's ``-fast`` (RL training) scenarios."""
    return "-fast-" in base_id


def make_scalenet_env(
    base_id: str,
    config: dict | None = None,
    predictor: Any = "scalenet",
    max_vehicles: int = 16,
    radius: float = 50.0,
    render_mode: str | None = None,
    warmup_s: float = 0.0,
    inner_observation: bool = True,
    warmup_redraws: int = 10,
    oracle_range: float | None = None,
) -> gym.Env:
    """Entry point of every ``scalenet_sim/<id>``: the highway-env id wrapped for prediction."""
    from envs.wrapper import ScaleNetObservation

    env = _make_base(base_id, config, render_mode)
    return ScaleNetObservation(
        env,
        predictor=predictor,
        max_vehicles=max_vehicles,
        radius=radius,
        warmup_s=warmup_s,
        inner_observation=inner_observation,
        warmup_redraws=warmup_redraws,
        oracle_range=oracle_range,
    )


def make_traffic_env(
    base_id: str = "highway-v0",
    traffic: Any = "heterogeneous",
    config: dict | None = None,
    predictor: Any = "scalenet",
    max_vehicles: int = 16,
    radius: float = 50.0,
    vehicles_count: tuple[int, int] = (20, 60),
    vehicles_density: tuple[float, float] = (0.5, 2.5),
    warmup_s: float = 5.0,
    render_mode: str | None = None,
    inner_observation: bool = True,
    warmup_redraws: int = 10,
    oracle_range: float | None = None,
) -> gym.Env:
    """Entry point of the interacting-traffic ids (``highway-interactive-v0`` and kin).

    Random density (:class:`envs.RandomDensity`: ``vehicles_count`` and ``vehicles_density``
    drawn per episode, except a setting the user's ``config`` fixes, e.g. a sweep's density
    axis) under a driver population (:class:`envs.traffic.DriverPopulation`), wrapped for
    prediction with a warm-up.
    """
    from envs.density import RandomDensity
    from envs.traffic import DriverPopulation
    from envs.wrapper import ScaleNetObservation

    fixed = config or {}
    env = RandomDensity(
        _make_base(base_id, config, render_mode),
        None if "vehicles_count" in fixed else vehicles_count,
        None if "vehicles_density" in fixed else vehicles_density,
    )
    env = DriverPopulation(env, traffic)
    return ScaleNetObservation(
        env,
        predictor=predictor,
        max_vehicles=max_vehicles,
        radius=radius,
        warmup_s=warmup_s,
        inner_observation=inner_observation,
        warmup_redraws=warmup_redraws,
        oracle_range=oracle_range,
    )


def make_random_density_env(
    config: dict | None = None,
    predictor: Any = "scalenet",
    max_vehicles: int = 16,
    radius: float = 50.0,
    vehicles_count: tuple[int, int] = (20, 60),
    vehicles_density: tuple[float, float] = (0.5, 2.5),
    render_mode: str | None = None,
    warmup_s: float = 0.0,
    inner_observation: bool = True,
    warmup_redraws: int = 10,
    oracle_range: float | None = None,
) -> gym.Env:
    """Entry point of ``scalenet_sim/highway-random-density-v0``: highway-env's own traffic.

    :func:`make_traffic_env` with the ``default`` population (no driver drawn) and no warm-up;
    ``inner_observation=False`` skips highway-env's own observation (see
    :class:`envs.ScaleNetObservation`).
    """
    return make_traffic_env(
        "highway-v0",
        None,
        config,
        predictor,
        max_vehicles,
        radius,
        vehicles_count,
        vehicles_density,
        warmup_s,
        render_mode,
        inner_observation,
        warmup_redraws,
        oracle_range,
    )


def refuse_scenario(base_id: str, reason: str, **_: Any) -> gym.Env:
    """Entry point of a refused ``scalenet_sim/<id>``: raises with the reason.

    Raises:
        gymnasium.error.Error: always, naming the id and why it is not wrapped.
    """
    raise gym.error.Error(
        f"{NAMESPACE}/{base_id} is not available: highway-env's {base_id} is {reason}. "
        f"Wrapped scenarios: {', '.join(SCENARIO_IDS)}"
    )
