"""Read highway-env vehicles into the scene arrays of :mod:`scalenet_sim.graph`.

highway-env vehicles carry no stable id, so a recording keys them on the vehicle objects
themselves (which live as long as the vehicle is on the road). A vehicle's state is
(x, y, vx, vy, heading) in highway-env's world frame: metres, m/s, radians.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from envs.history import VehicleHistory, vehicle_state

__all__ = ["GRID_DT", "check_grid_timing", "record_scene", "vehicle_state"]

#: The model's time grid [s].
GRID_DT = 0.5


def check_grid_timing(env: gym.Env) -> None:
    """Refuse an env whose policy step does not last exactly :data:`GRID_DT`.

    A highway-env step simulates ``int(simulation_frequency // policy_frequency)`` frames of
    ``1 / simulation_frequency`` s; with the default 15 Hz and 2 Hz that is 7/15 s, not 0.5 s.
    """
    config = env.unwrapped.config
    sim, policy = config["simulation_frequency"], config["policy_frequency"]
    step = int(sim // policy) / sim
    if abs(step - GRID_DT) > 1e-9:
        raise ValueError(
            f"a policy step of this env lasts {int(sim // policy)}/{sim} s = {step:.4f} s, but the "
            f"scene grid needs {GRID_DT} s: use policy_frequency=2 with an even "
            "simulation_frequency (e.g. 10 or 20 Hz)"
        )


def record_scene(
    env: gym.Env, steps: int = 8, action: Any = None
) -> tuple[np.ndarray, np.ndarray, int, list[Any]]:
    """Step ``env`` ``steps`` times from its current state and record every vehicle each step.

    Row 0 is the current state; each further row follows one env step, so the rows lie on the
    0.5 s grid and span ``(steps − 1) · 0.5`` s, ending at the state the env is left in.

    Args:
        env: a reset highway-env environment whose policy step lasts 0.5 s.
        steps: number of grid rows to record.
        action: the action held at every step (default: the env's idle meta-action, 1).

    Returns:
        ``(states[T, N, 5], valid[T, N], ego, vehicles)`` with T = ``steps``; ``vehicles[n]`` is
        the highway-env object of slot n, ``ego`` the slot of the controlled vehicle.
    """
    check_grid_timing(env)
    base = env.unwrapped
    # The same recorder the wrapper uses, holding the whole recording; its ids are handed out in
    # order of first sight, so id n is slot n.
    history = VehicleHistory(steps=steps, dt=GRID_DT)
    vehicles: dict[int, Any] = {}
    for step in range(steps):
        if step > 0:
            env.step(1 if action is None else action)
        ids = history.record(step * GRID_DT, base.road.vehicles)
        vehicles.update(zip(ids, base.road.vehicles, strict=True))
    states, valid = history.grid(list(range(len(vehicles))))
    return (
        states,
        valid,
        history.vehicle_id(base.vehicle),
        [vehicles[n] for n in range(len(vehicles))],
    )
