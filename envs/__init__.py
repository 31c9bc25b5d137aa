"""The Gymnasium layer of scalenet-sim.

The highway-env adapter, history, observation spec and wrapper, density, driver populations,
registration.
"""

from __future__ import annotations

from scalenet_sim.gym_ids import register_envs

register_envs()

__all__ = ["DriverPopulation", "RandomDensity", "ScaleNetObservation", "register_envs"]


def __getattr__(name: str):  # the wrappers import highway-env and torch: load them on use
    if name == "ScaleNetObservation":
        from envs.wrapper import ScaleNetObservation

        return ScaleNetObservation
    if name == "RandomDensity":
        from envs.density import RandomDensity

        return RandomDensity
    if name == "DriverPopulation":
        from envs.traffic import DriverPopulation

        return DriverPopulation
    raise AttributeError(name)
