"""The one module that knows highway-env's internals; everything else asks it.

What it offers, each written once:

- **frames** — :func:`on_frames` calls subscribers after every simulation frame of an episode
  (one instance hook on the episode's ``road.step``, shared by all subscribers: the wrapper's
  history, the evaluator's recorder); :func:`frame_time` is the simulator's clock;
- **looking ahead** — :func:`copy_env` (a deep copy that feeds no subscriber),
  :func:`simulate_ahead` (frame by frame, then sampled at given times by :func:`interpolate`),
  :func:`rollout_ego` (a stand-in of the ego under a meta-action), :func:`idm_decision` (what
  highway-env's IDM/MOBIL would do in the ego's place);
- **queries** — :func:`lane_count`, :func:`leader` (gap and closing speed),
  :func:`collision_partner`, :func:`vehicle_state`, :func:`vehicle_lane`, :class:`VehicleIds`
  (stable ids: highway-env vehicles have none), :func:`meta_action_indexes`;
- **drivers** — :func:`make_reactive_driver` (an NPC with a reaction time and anticipation of
  several leaders, for :mod:`envs.traffic`);
- **speed** — :func:`fast_neighbours` (IDM/MOBIL's neighbour search, vectorised where it is exact);
- **isolation** — :func:`frozen_rng` (a look-ahead leaves the road's generator as it was) and
  :func:`restore_vehicle_constants` (highway-env's intersection envs rewrite class constants of
  its vehicle classes for the whole process).

highway-env facts this relies on (checked against 1.12): ``AbstractEnv._simulate`` calls
``road.act()``, then ``road.step(1 / simulation_frequency)``, then increments ``steps``, once per
frame, ``int(simulation_frequency // policy_frequency)`` frames per policy step, applying the
action at the first frame of each step; ``road.vehicles`` holds the controlled vehicle.
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import itertools
import math
import weakref
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

__all__ = [
    "VehicleIds",
    "bumper_gap",
    "check_single_agent",
    "collision_partner",
    "copy_env",
    "drive_ego_by_idm",
    "fast_neighbours",
    "frame_time",
    "frozen_rng",
    "idm_decision",
    "interpolate",
    "is_npc_driver",
    "lane_count",
    "leader",
    "make_reactive_driver",
    "meta_action_indexes",
    "observe_inner",
    "on_frames",
    "restore_vehicle_constants",
    "reward_with_speed_range",
    "rollout_ego",
    "simulate_ahead",
    "simulate_env_ahead",
    "simulate_frames",
    "skip_inner_observation",
    "vehicle_lane",
    "vehicle_state",
    "warm_up",
]

# ---------------------------------------------------------------------- frames


def frame_time(base: Any, frames_ahead: int = 0) -> float:
    """The simulator's clock [s]: ``steps / simulation_frequency`` (``frames_ahead`` later)."""
    return (base.steps + frames_ahead) / base.config["simulation_frequency"]


class _FrameHook:
    """The instance attribute ``road.step`` of one episode.

    It runs the road's own step, then every subscriber with the time of the frame just simulated.
    """

    def __init__(self, base: Any, road: Any) -> None:
        self.base = base
        self.original = type(road).step.__get__(road)
        self.frequency = base.config["simulation_frequency"]
        self.subscribers: list[Callable[[float], None]] = []

    def __call__(self, dt: float) -> None:
        self.original(dt)
        # AbstractEnv._simulate increments ``steps`` after ``road.step``.
        now = (self.base.steps + 1) / self.frequency
        for subscriber in self.subscribers:
            subscriber(now)


def simulate_frames(base: Any, frames: int) -> None:
    """Move every vehicle ``frames`` simulation frames on, with no action applied.

    Exactly the per-frame work of ``AbstractEnv._simulate`` without an action: ``road.act()``,
    ``road.step(1 / simulation_frequency)`` (frame subscribers see every frame), ``steps`` + 1.
    No observation, reward or termination is computed. Raises ``ValueError`` for ``frames < 0``.
    """
    if isinstance(frames, bool) or not isinstance(frames, int | np.integer) or frames < 0:
        raise ValueError(f"frames must be an integer >= 0; got {frames!r}")
    dt = 1.0 / base.config["simulation_frequency"]
    road = base.road
    for _ in range(int(frames)):
        road.act()
        road.step(dt)
        base.steps += 1


def on_frames(base: Any, subscriber: Callable[[float], None]) -> None:
    """Call ``subscriber(time)`` after every simulation frame of the episode now running.

    One hook per episode, whatever the number of subscribers (they run in the order they
    subscribed); ``reset`` builds a new road, so subscribe again after every reset.

    Args:
        base: the highway-env env (``env.unwrapped``), reset.
        subscriber: called with the frame's time [s] (:func:`frame_time` of the new frame).
    """
    road = base.road
    hook = road.__dict__.get("step")
    if not isinstance(hook, _FrameHook):
        hook = _FrameHook(base, road)
        road.step = hook
    hook.subscribers.append(subscriber)


# ---------------------------------------------------------------------- speed


class _NeighbourSearch:
    """The instance attribute ``road.neighbour_vehicles`` of one episode: the same answer, faster.

    highway-env's ``Road.neighbour_vehicles`` (the leader and follower of a vehicle on a lane,
    asked by every IDM/MOBIL decision: ≈ 5 calls per vehicle per frame) loops in Python over
    every vehicle, projecting each onto the lane with two ``np.dot`` calls: O(N) interpreted work
    per call, half of a 50-vehicle frame. On a horizontal ``StraightLane`` (every highway lane) a
    projection is exactly ``position - start`` (its direction is ``(1, 0)``, so each dot product
    is one exact term), so one array subtraction over all vehicles gives the same floats, the
    same ``on_lane`` test (margin 1 m) and, with highway-env's tie-breaking (the last vehicle at
    the nearest position ahead, the first behind), the same vehicles. Any other lane, or
    ``neighbour_vehicles_connected_lanes``, is answered by highway-env's own method.
    """

    def __init__(self, road: Any) -> None:
        self.road = road
        self.original = type(road).neighbour_vehicles.__get__(road)

    def __call__(self, vehicle: Any, lane_index: Any = None) -> tuple[Any, Any]:
        road = self.road
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = road.network.get_lane(lane_index)
        if getattr(road, "neighbour_vehicles_connected_lanes", False) or not _is_horizontal(lane):
            return self.original(vehicle, lane_index)
        from highway_env.vehicle.objects import Landmark

        others = [
            v
            for v in road.vehicles + road.objects
            if v is not vehicle and not isinstance(v, Landmark)
        ]
        if not others:
            return None, None
        delta = np.array([v.position for v in others], dtype=float) - lane.start
        s = float(vehicle.position[0] - lane.start[0])
        along, across = delta[:, 0], delta[:, 1]
        on_lane = (
            (np.abs(across) <= lane.width / 2 + 1)
            & (along >= -lane.VEHICLE_LENGTH)
            & (along < lane.length + lane.VEHICLE_LENGTH)
        )
        ahead = np.flatnonzero(on_lane & (along >= s))
        behind = np.flatnonzero(on_lane & (along < s))
        front = rear = None
        if ahead.size:
            nearest = along[ahead]
            front = others[ahead[np.flatnonzero(nearest == nearest.min())[-1]]]
        if behind.size:
            nearest = along[behind]
            rear = others[behind[np.flatnonzero(nearest == nearest.max())[0]]]
        return front, rear


def _is_horizontal(lane: Any) -> bool:
    from highway_env.road.lane import StraightLane

    return (
        type(lane) is StraightLane
        and lane.direction[0] == 1.0
        and lane.direction[1] == 0.0
        and lane.width_at(0.0) == lane.width
    )


def fast_neighbours(base: Any) -> None:
    """Answer the episode's neighbour searches with :class:`_NeighbourSearch` (same vehicles).

    An instance attribute of the episode's road (``reset`` builds a new road, so call it after
    every reset); deep copies (:func:`copy_env`) carry it. Nothing is patched on highway-env's
    classes.
    """
    road = base.road
    if not isinstance(road.__dict__.get("neighbour_vehicles"), _NeighbourSearch):
        road.neighbour_vehicles = _NeighbourSearch(road)


# ---------------------------------------------------------------------- looking ahead


def copy_env(base: Any) -> Any:
    """A deep copy of a highway-env env whose frames feed no subscriber of the original."""
    road = base.road
    hook = road.__dict__.pop("step", None)
    try:
        return copy.deepcopy(base)
    finally:
        if hook is not None:
            road.step = hook


def interpolate(times: np.ndarray, frame_times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values[F+1, ...]`` recorded at ``frame_times`` → ``[len(times), ...]``, linearly."""
    flat = values.reshape(values.shape[0], -1)
    out = np.stack([np.interp(times, frame_times, flat[:, c]) for c in range(flat.shape[1])], -1)
    return out.reshape(len(times), *values.shape[1:])


def simulate_ahead(
    advance: Callable[[int], np.ndarray], now: np.ndarray, horizon: float, frequency: float
) -> tuple[np.ndarray, np.ndarray]:
    """Record ``advance(frame)`` for every simulation frame of the next ``horizon`` seconds.

    Args:
        advance: simulates frame ``frame`` (1, 2, …) and returns what to record then.
        now: what is recorded at frame 0 (the present).
        horizon: [s] how far ahead.
        frequency: [Hz] simulation frequency.

    Returns:
        ``(frame_times[F+1], values[F+1, ...])``, F = ⌈horizon · frequency⌉; sample them at any
        times with :func:`interpolate`.
    """
    n_frames = int(np.ceil(horizon * frequency - 1e-9))
    values = np.zeros((n_frames + 1, *np.shape(now)))
    values[0] = now
    for frame in range(1, n_frames + 1):
        values[frame] = advance(frame)
    return np.arange(n_frames + 1) / frequency, values


def simulate_env_ahead(
    base: Any, tracked: list[Any], action: Any, horizon: float, within: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (world) of ``tracked`` vehicles of a copy of ``base``, frame by frame.

    The copy runs as ``AbstractEnv._simulate`` would, with the ego holding ``action`` (None:
    no action, i.e. the ego keeps its current set-points); a vehicle that leaves the road keeps
    its last position.

    Args:
        base: the env (not changed).
        tracked: vehicles of ``base.road.vehicles``.
        action: the action to hold (applied at the first frame of every policy step).
        horizon: [s] how far ahead.
        within: [m] None: simulate every vehicle (exact). A distance: the copy keeps only the
            ego, ``tracked`` and the vehicles whose x lies within ``within`` of some tracked
            vehicle's or the ego's, so a look-ahead costs what the neighbourhood costs, not the
            whole road. Exact as long as no dropped vehicle would have reached a kept one's
            IDM/MOBIL decisions within ``horizon``; its error is measured in
            ``benchmarks/results/oracle_range.json``.

    Returns:
        ``(frame_times[F+1], positions_world[F+1, len(tracked), 2])``.
    """
    sim = copy_env(base)
    order = {id(v): i for i, v in enumerate(base.road.vehicles)}
    copies = [sim.road.vehicles[order[id(v)]] for v in tracked]
    if within is not None:
        keep = {id(v) for v in copies} | {id(sim.vehicle)}
        anchors = np.array([v.position[0] for v in [*copies, sim.vehicle]], dtype=float)
        sim.road.vehicles = [
            v
            for v in sim.road.vehicles
            if id(v) in keep or np.min(np.abs(anchors - v.position[0])) <= within
        ]
    frequency = sim.config["simulation_frequency"]
    per_step = int(frequency // sim.config["policy_frequency"])
    last = np.array([v.position for v in copies], dtype=float).reshape(len(copies), 2)

    def advance(frame: int) -> np.ndarray:
        nonlocal last
        if action is not None and sim.steps % per_step == 0:
            sim.action_type.act(action)
        sim.road.act()
        sim.road.step(1.0 / frequency)
        sim.steps += 1
        on_road = {id(v) for v in sim.road.vehicles}
        last = np.array(
            [v.position if id(v) in on_road else last[i] for i, v in enumerate(copies)],
            dtype=float,
        ).reshape(len(copies), 2)
        return last

    return simulate_ahead(advance, last.copy(), horizon, frequency)


def rollout_ego(base: Any, label: str, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses of a stand-in of the ego that takes meta-action ``label`` now and then holds it.

    A fresh ``MDPVehicle`` at the ego's state (its set-points, lane target and route copied) is
    stepped on its own at the simulation frequency; nothing on the road moves or draws from the
    road's generator (:func:`frozen_rng`).

    Returns:
        ``(frame_times[F+1], poses_world[F+1, 4])`` — x, y [m], heading [rad] (unwrapped along
        the roll-out), speed [m/s].
    """
    from highway_env.vehicle.controller import MDPVehicle

    ego = base.vehicle
    road = ego.road
    frequency = float(base.config["simulation_frequency"])
    with frozen_rng(road):
        clone = MDPVehicle(
            road,
            np.array(ego.position, dtype=float),
            heading=float(ego.heading),
            speed=float(ego.speed),
            target_lane_index=ego.target_lane_index,
            target_speed=float(ego.target_speed),
            target_speeds=np.asarray(
                getattr(ego, "target_speeds", MDPVehicle.DEFAULT_TARGET_SPEEDS)
            ),
            route=list(ego.route) if ego.route else None,
        )

        def pose() -> np.ndarray:
            return np.array([*clone.position, clone.heading, clone.speed])

        start = pose()
        clone.act(label)

        def advance(frame: int) -> np.ndarray:
            clone.act()
            clone.step(1.0 / frequency)
            return pose()

        frame_times, poses = simulate_ahead(advance, start, horizon, frequency)
    poses[:, 2] = np.unwrap(poses[:, 2])
    return frame_times, poses


def idm_decision(base: Any, desired_speed: float | None) -> tuple[tuple, float]:
    """What highway-env's IDM/MOBIL driver would do in the ego's place, now.

    An ``IDMVehicle`` stand-in at the ego's state, with target speed ``desired_speed`` (None: the
    top cruise set-point) and its lane-change timer expired (it decides now), is evaluated in the
    ego's slot of ``road.vehicles`` (swapped back afterwards; the road's generator restored).

    Returns:
        ``(target_lane_index, acceleration [m/s²])`` of the stand-in.
    """
    from highway_env.vehicle.behavior import IDMVehicle

    ego = base.vehicle
    road = ego.road
    stand_in = IDMVehicle.create_from(ego)
    stand_in.route = list(ego.route) if ego.route else ego.route  # its own copy: it pops it
    top = float(np.max(ego.target_speeds)) if hasattr(ego, "target_speeds") else 30.0
    stand_in.target_speed = desired_speed if desired_speed is not None else top
    stand_in.timer = IDMVehicle.LANE_CHANGE_DELAY + 1.0  # decide now, at every policy step
    slot = next(i for i, v in enumerate(road.vehicles) if v is ego)
    with frozen_rng(road):
        road.vehicles[slot] = stand_in
        try:
            stand_in.act()
        finally:
            road.vehicles[slot] = ego
    return stand_in.target_lane_index, float(stand_in.action["acceleration"])


def drive_ego_by_idm(base: Any) -> None:
    """Swap the controlled vehicle in ``road.vehicles`` for an ``IDMVehicle`` at its state.

    Data generation records traffic in which every vehicle drives by IDM + MOBIL: the controlled
    vehicle object stays ``base.vehicle`` (the env's actions go to it) but no longer drives.
    """
    from highway_env.vehicle.behavior import IDMVehicle

    road = base.road
    for i, vehicle in enumerate(road.vehicles):
        if vehicle is base.vehicle:
            road.vehicles[i] = IDMVehicle.create_from(vehicle)


def is_npc_driver(vehicle: Any) -> bool:
    """Whether ``vehicle`` drives by highway-env's IDM/MOBIL (an ``IDMVehicle``)."""
    from highway_env.vehicle.behavior import IDMVehicle

    return isinstance(vehicle, IDMVehicle)


def _reactive_class(parent: type) -> type:
    """``parent`` (an ``IDMVehicle`` class) with a reaction time and anticipation of leaders.

    - **Reaction time**: the acceleration IDM computes at a frame is applied
      ``REACTION_FRAMES`` frames later (a FIFO of commands; until it fills, the first command is
      held), except that a command braking harder than ``EMERGENCY_BRAKING`` is applied at once
      (a hazard, e.g. a cut-in that MOBIL's undelayed safety check let through, is braked for
      without the delay) and that a held braking command stops the car rather than reverse it.
      Steering (MOBIL's lane choice and lane keeping) is not delayed.
    - **Anticipation**: with ``ANTICIPATED_LEADERS`` = n > 1, IDM's interaction term
      ``a (s*/d)²`` becomes ``a Σ_j w_j (s*_j / d_j)²`` over the first n vehicles ahead in the lane,
      with d_j the centre distance to leader j, s*_j = s*(v, Δv_j) + (j − 1)(s0 + v T) and
      w_j ∝ 1 / j² (Σ w_j = 1), where that is larger than IDM's own term (anticipation only adds
      caution): in a uniform platoon every ratio equals s*/d, so the equilibrium gap is IDM's,
      and a vehicle braking further ahead is reacted to before the one in front brakes. Only
      for the vehicle's own acceleration (``ego_vehicle is self``, also inside MOBIL's
      evaluation of its own lane change); its estimates of other drivers stay IDM's.

    A subclass with no slots of its own, so an NPC's ``__class__`` can be switched to it.
    """

    class Reactive(parent):  # type: ignore[misc, valid-type]
        __slots__ = ()
        REACTION_FRAMES = 0
        ANTICIPATED_LEADERS = 1
        EMERGENCY_BRAKING = float("inf")
        FRAME_DT = 0.1  # [s] the simulation frame

        def act(self, action: Any = None) -> None:
            super().act(action)
            if self.REACTION_FRAMES <= 0 or self.crashed or not isinstance(self.action, dict):
                return
            commands = self.__dict__.setdefault("_commands", [])
            commands.append(float(self.action["acceleration"]))
            held = commands.pop(0) if len(commands) > self.REACTION_FRAMES else commands[0]
            now = commands[-1]
            if now < -self.EMERGENCY_BRAKING:  # a hazard: braked for at once, without the delay
                held = min(held, now)
            # A delayed braking command stops the car; it does not drive it backwards.
            held = max(held, min(0.0, -self.speed / self.FRAME_DT))
            self.action["acceleration"] = held

        def acceleration(
            self, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None
        ) -> float:
            value = super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
            leaders = int(self.ANTICIPATED_LEADERS)
            if ego_vehicle is not self or front_vehicle is None or leaders <= 1:
                return value
            step = self.DISTANCE_WANTED + self.speed * self.TIME_WANTED
            terms, weights, ahead = [], [], front_vehicle
            for j in range(1, leaders + 1):
                distance = self.lane_distance_to(ahead)
                if distance <= 0:
                    break
                desired = self.desired_gap(self, ahead) + (j - 1) * step
                terms.append((desired / max(distance, 1e-2)) ** 2)
                weights.append(1.0 / j**2)
                if j == leaders:
                    break
                ahead = self.road.neighbour_vehicles(ahead, ahead.lane_index)[0]
                if ahead is None:
                    break
            if len(terms) <= 1:
                return value
            blended = sum(w * t for w, t in zip(weights, terms, strict=True)) / sum(weights)
            # Anticipation only adds caution: never less braking for the car in front than IDM's.
            return value + self.COMFORT_ACC_MAX * min(0.0, terms[0] - blended)

    name = f"Reactive{parent.__name__}"
    Reactive.__name__ = Reactive.__qualname__ = name
    Reactive.__module__ = __name__
    return Reactive


_REACTIVE_CLASSES: dict[type, type] = {}


def make_reactive_driver(
    vehicle: Any,
    reaction_frames: int,
    leaders: int,
    emergency_braking: float = math.inf,
    frame_dt: float = 0.1,
) -> None:
    """Give an IDM/MOBIL NPC a reaction time and anticipation (see :func:`_reactive_class`).

    The vehicle's class becomes a subclass of its own (an ``IDMVehicle`` or a subclass of it),
    registered in this module under its name so that copies and pickles of the road keep it.

    Args:
        vehicle: an NPC for which :func:`is_npc_driver` holds.
        reaction_frames: simulation frames between computing and applying an acceleration (≥ 0).
        leaders: vehicles ahead in the lane that IDM reacts to (≥ 1; 1 is IDM's own).
        emergency_braking: [m/s²] a command braking harder than this is applied at once.
        frame_dt: [s] the simulation frame (a delayed braking command stops the car at speed 0).

    Raises:
        ValueError: a vehicle that is not an IDM NPC, or a negative delay / fewer than 1 leader.
    """
    if not is_npc_driver(vehicle):
        raise ValueError(f"make_reactive_driver needs an IDMVehicle NPC; got {type(vehicle)}")
    if reaction_frames < 0 or leaders < 1 or not emergency_braking > 0 or not frame_dt > 0:
        raise ValueError(
            "reaction_frames must be >= 0, leaders >= 1, emergency_braking > 0 and frame_dt > 0; "
            f"got {reaction_frames}, {leaders}, {emergency_braking}, {frame_dt}"
        )
    cls = type(vehicle)
    if cls not in _REACTIVE_CLASSES.values():
        if cls not in _REACTIVE_CLASSES:
            made = _reactive_class(cls)
            globals()[made.__name__] = made
            _REACTIVE_CLASSES[cls] = made
        vehicle.__class__ = _REACTIVE_CLASSES[cls]
    vehicle.REACTION_FRAMES = int(reaction_frames)
    vehicle.ANTICIPATED_LEADERS = int(leaders)
    vehicle.EMERGENCY_BRAKING = float(emergency_braking)
    vehicle.FRAME_DT = float(frame_dt)
    vehicle.__dict__.pop("_commands", None)


def warm_up(base: Any, seconds: float, on_stand_in: Callable[[Any], None] | None = None) -> int:
    """Simulate ``seconds`` with the ego driven by IDM/MOBIL, before the first observation.

    An ``IDMVehicle`` stand-in takes the ego's place in ``road.vehicles`` (its target speed the
    ego's) and every vehicle moves frame by frame exactly as in ``AbstractEnv._simulate``
    without an action (frame subscribers see every frame); then the ego takes the stand-in's
    state (position, heading, speed, lanes, crashed) and its cruise set-point is set to the
    nearest one to its speed. ``env.time`` restarts at 0, so an episode's ``duration`` counts
    from the end of the warm-up; the simulator's frame clock (``steps``) goes on.

    Args:
        base: the reset env (``env.unwrapped``).
        seconds: [s] of warm-up (rounded to whole frames); 0 does nothing.
        on_stand_in: called with the stand-in before the first frame (e.g. to give it the
            ego's stable id).

    Returns:
        The frames simulated.
    """
    frequency = base.config["simulation_frequency"]
    frames = round(seconds * frequency)
    if frames <= 0:
        return 0
    from highway_env.vehicle.behavior import IDMVehicle

    ego, road = base.vehicle, base.road
    # Built field by field rather than by IDMVehicle.create_from, which needs a controlled ego:
    # a plain kinematic ego (ContinuousAction) has no target lane, set-point or route.
    route = getattr(ego, "route", None)
    target_lane = getattr(ego, "target_lane_index", None)
    target_speed = getattr(ego, "target_speed", None)
    stand_in = IDMVehicle(
        road,
        ego.position,
        heading=ego.heading,
        speed=ego.speed,
        target_lane_index=ego.lane_index if target_lane is None else target_lane,
        target_speed=ego.speed if target_speed is None else target_speed,
        route=list(route) if route else route,
        timer=getattr(ego, "timer", None),
    )
    if on_stand_in is not None:
        on_stand_in(stand_in)
    slot = next(i for i, v in enumerate(road.vehicles) if v is ego)
    road.vehicles[slot] = stand_in
    try:
        simulate_frames(base, frames)
    finally:
        road.vehicles[slot] = ego
    ego.position = np.array(stand_in.position, dtype=float)
    ego.heading, ego.speed = float(stand_in.heading), float(stand_in.speed)
    ego.lane_index, ego.lane = stand_in.lane_index, stand_in.lane
    if hasattr(ego, "target_lane_index"):
        ego.target_lane_index = stand_in.target_lane_index
    ego.crashed = stand_in.crashed
    if hasattr(ego, "speed_to_index"):  # MDPVehicle: cruise at the set-point nearest its speed
        ego.speed_index = ego.speed_to_index(ego.speed)
        ego.target_speed = ego.index_to_speed(ego.speed_index)
    elif hasattr(ego, "target_speed"):
        ego.target_speed = ego.speed
    base.time = 0.0
    return frames


def observe_inner(base: Any) -> Any:
    """The env's own observation of the scene now (after the road was moved outside ``step``)."""
    return base.observation_type.observe()


def reward_with_speed_range(base: Any, speed_range: tuple[float, float], action: Any) -> float:
    """The env's own reward of its state now, had its ``reward_speed_range`` been ``speed_range``.

    highway-env's ``_reward`` (a weighted sum of ``_rewards``' terms, normalised to [0, 1] with
    ``normalize_reward``, times ``on_road_reward``) maps the ego's forward speed linearly from
    ``config["reward_speed_range"]`` to the ``high_speed_reward`` term and clips it to [0, 1];
    nothing else reads that range. Called right after ``step`` (the state ``step`` rewarded),
    with that step's action, it gives exactly what ``step`` would have returned under the other
    range. The env's config is left as it was.

    Raises:
        KeyError: the env has no ``reward_speed_range`` (its reward has no speed band).
    """
    config = base.config
    if "reward_speed_range" not in config:
        raise KeyError(f"{type(base).__name__}'s config has no reward_speed_range to replace")
    saved = config["reward_speed_range"]
    config["reward_speed_range"] = [float(speed_range[0]), float(speed_range[1])]
    try:
        return float(base._reward(action))
    finally:
        config["reward_speed_range"] = saved


def meta_action_indexes(env: Any) -> dict[str, int]:
    """Label → index of the env's ``DiscreteMetaAction``.

    Raises:
        TypeError: the env's action type is another one (named, with the config that fixes it).
    """
    from highway_env.envs.common.action import DiscreteMetaAction

    action_type = getattr(env.unwrapped, "action_type", None)
    if not isinstance(action_type, DiscreteMetaAction):
        raise TypeError(
            "rule-based agents drive through highway-env's DiscreteMetaAction; this env's action "
            f"type is {type(action_type).__name__} (set config={{'action': {{'type': "
            "'DiscreteMetaAction'}}}})"
        )
    return dict(action_type.actions_indexes)


# ---------------------------------------------------------------------- queries


def check_single_agent(env: Any) -> None:
    """Refuse an env that is not a single-agent highway-env env (naming what it is).

    Raises:
        TypeError: not a highway-env ``AbstractEnv``.
        ValueError: several controlled vehicles, or a multi-agent observation.
    """
    from highway_env.envs.common.abstract import AbstractEnv
    from highway_env.envs.common.observation import MultiAgentObservation

    base = env.unwrapped
    if not isinstance(base, AbstractEnv):
        raise TypeError(
            "ScaleNetObservation wraps highway-env environments (highway_env.envs.common."
            f"abstract.AbstractEnv); got {type(base).__module__}.{type(base).__name__}"
        )
    controlled = base.config.get("controlled_vehicles", 1)
    if controlled != 1 or isinstance(
        getattr(base, "observation_type", None), MultiAgentObservation
    ):
        raise ValueError(
            "ScaleNetObservation needs a single-agent highway-env configuration; this one has "
            f"controlled_vehicles={controlled} and observation "
            f"{type(getattr(base, 'observation_type', None)).__name__}"
        )


def lane_count(road: Any, lane_index: tuple | None) -> int:
    """Lanes of the road segment of ``lane_index`` (``(from, to, i)``); 1 if it is unknown."""
    try:
        return max(len(road.network.graph[lane_index[0]][lane_index[1]]), 1)
    except (KeyError, TypeError, IndexError):
        return 1


def bumper_gap(center_distance: Any, length_a: float, length_b: float) -> Any:
    """Bumper-to-bumper gap [m] of two vehicles ``center_distance`` apart along their lane."""
    return center_distance - (length_a + length_b) / 2.0


def leader(road: Any, vehicle: Any) -> tuple[float, float]:
    """Gap [m] (bumper to bumper) and closing speed [m/s] to the leader on ``vehicle``'s lane.

    NaN, NaN without a lane or a leader.
    """
    lane_index = vehicle.lane_index
    if not lane_index:
        return math.nan, math.nan
    front, _ = road.neighbour_vehicles(vehicle, lane_index)
    if front is None:
        return math.nan, math.nan
    lane = road.network.get_lane(lane_index)
    s_ego = lane.local_coordinates(vehicle.position)[0]
    s_front = lane.local_coordinates(front.position)[0]
    gap = bumper_gap(s_front - s_ego, vehicle.LENGTH, front.LENGTH)
    heading = lane.heading_at(s_ego)
    direction = np.array([math.cos(heading), math.sin(heading)])
    closing = float(np.dot(vehicle.velocity, direction) - np.dot(front.velocity, direction))
    return float(gap), closing


def collision_partner(road: Any, ego: Any) -> Any | None:
    """The nearest crashed vehicle or object other than ``ego`` (any nearest, if none crashed)."""
    others = [o for o in list(road.vehicles) + list(road.objects) if o is not ego]
    crashed = [o for o in others if getattr(o, "crashed", False)] or others
    if not crashed:
        return None
    return min(crashed, key=lambda o: float(np.linalg.norm(o.position - ego.position)))


def vehicle_state(vehicle: Any) -> np.ndarray:
    """``[5]`` float64 (x, y, vx, vy, heading) of a highway-env vehicle, world frame."""
    x, y = vehicle.position
    vx, vy = vehicle.velocity
    return np.array([x, y, vx, vy, vehicle.heading], dtype=np.float64)


def vehicle_lane(vehicle: Any) -> int:
    """The lane number of ``vehicle``'s lane index, −1 without one."""
    return vehicle.lane_index[2] if vehicle.lane_index is not None else -1


class VehicleIds:
    """Stable integer ids for vehicle objects, in order of first sight (0, 1, 2, …).

    highway-env vehicles have no id. An object keeps its id while it lives; a new object gets a
    new id even if Python reuses a dead one's address (the object is held weakly).
    """

    def __init__(self) -> None:
        self._objects: dict[int, tuple[weakref.ref[Any], int]] = {}
        self._counter = itertools.count()

    def __call__(self, vehicle: Any) -> int:
        """The id of ``vehicle`` (assigned on first sight)."""
        key = id(vehicle)
        entry = self._objects.get(key)
        if entry is not None and entry[0]() is vehicle:
            return entry[1]
        new = next(self._counter)
        self._objects[key] = (weakref.ref(vehicle), new)
        return new

    def alias(self, vehicle: Any, like: Any) -> None:
        """Give ``vehicle`` the id of ``like`` (a stand-in that takes its place for a while)."""
        self._objects[id(vehicle)] = (weakref.ref(vehicle), self(like))

    def forget(self, keep: Iterable[int]) -> None:
        """Drop the objects that died or whose id is not in ``keep``."""
        keep = set(keep)
        objects = self._objects
        for key in [k for k, (ref, vid) in objects.items() if ref() is None or vid not in keep]:
            del objects[key]


# ---------------------------------------------------------------------- isolation


@contextlib.contextmanager
def frozen_rng(road: Any) -> Iterator[None]:
    """Restore the road's generator afterwards: route choices in a look-ahead draw from it."""
    state = road.np_random.bit_generator.state
    try:
        yield
    finally:
        road.np_random.bit_generator.state = state


_VEHICLE_MODULES = (
    "highway_env.vehicle.kinematics",
    "highway_env.vehicle.controller",
    "highway_env.vehicle.behavior",
    "highway_env.vehicle.objects",
)
_SIMPLE = (bool, int, float, str, tuple, list, type(None))


class _ClassConstants:
    """The simple class attributes of highway-env's vehicle classes, as first seen."""

    def __init__(self) -> None:
        self.saved: dict[type, dict[str, Any]] | None = None

    @staticmethod
    def _classes() -> list[type]:
        classes: dict[int, type] = {}
        for name in _VEHICLE_MODULES:
            module = importlib.import_module(name)
            for obj in vars(module).values():
                if isinstance(obj, type) and obj.__module__.startswith("highway_env"):
                    classes[id(obj)] = obj
        return list(classes.values())

    @staticmethod
    def _constants(cls: type) -> dict[str, Any]:
        return {
            k: copy.copy(v)
            for k, v in vars(cls).items()
            if not k.startswith("__") and isinstance(v, _SIMPLE)
        }

    def restore(self) -> None:
        if self.saved is None:
            self.saved = {cls: self._constants(cls) for cls in self._classes()}
            return
        for cls, saved in self.saved.items():
            now = self._constants(cls)
            for name in now.keys() - saved.keys():
                delattr(cls, name)
            for name, value in saved.items():
                if name not in now or now[name] != value:
                    setattr(cls, name, copy.copy(value))


_CONSTANTS = _ClassConstants()


def restore_vehicle_constants() -> None:
    """Put highway-env's vehicle class constants back as this process first saw them.

    highway-env's intersection envs rewrite ``IDMVehicle.DISTANCE_WANTED`` and the comfort
    accelerations on the classes, for the whole process: without this, an episode would depend on
    what its process ran before. The snapshot is taken by the first call of this function or of
    :func:`snapshot_vehicle_constants`, whichever comes first.
    """
    _CONSTANTS.restore()


def snapshot_vehicle_constants() -> None:
    """Record highway-env's vehicle class constants now, unless a snapshot exists already.

    Every ``scalenet_sim`` env calls it before its highway-env env is built, so the snapshot
    :func:`restore_vehicle_constants` returns to is the one from before any scalenet_sim
    intersection env could rewrite them (a bare highway-env intersection env built earlier in
    the process would still have).
    """
    if _CONSTANTS.saved is None:
        _CONSTANTS.restore()


def crashed_vehicle_ids(base: Any, vehicle_id: Callable[[Any], int]) -> set[int]:
    """The ids of the vehicles on the road whose ``crashed`` flag is set now (the ego included).

    Args:
        base: the highway-env env (``env.unwrapped``).
        vehicle_id: the stable id of a vehicle object (e.g. the wrapper's
            ``history.vehicle_id``, the ids of ``info["slot_vehicle_ids"]``).
    """
    return {vehicle_id(v) for v in base.road.vehicles if getattr(v, "crashed", False)}


# ---------------------------------------------------------------------- continuous control


def continuous_action_ranges(env: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(acceleration_range [m/s²], steering_range [rad])`` of the env's ``ContinuousAction``.

    highway-env maps each action component from [-1, 1] linearly onto these ranges, and the
    ego is then a plain kinematic vehicle (``Vehicle``: a bicycle model that holds the last
    command) — what a planner that commands acceleration and steering needs.

    Raises:
        TypeError: the env's action type is another one, controls only one of the two, or is
            ``dynamical`` (named, with the config that fixes it).
    """
    from highway_env.envs.common.action import ContinuousAction, DiscreteAction

    action_type = getattr(env.unwrapped, "action_type", None)
    fix = (
        "(set config={'action': {'type': 'ContinuousAction', 'longitudinal': True, "
        "'lateral': True, 'dynamical': False, 'acceleration_range': [...], "
        "'steering_range': [...]}})"
    )
    if not isinstance(action_type, ContinuousAction) or isinstance(action_type, DiscreteAction):
        raise TypeError(
            "this agent drives through highway-env's ContinuousAction; this env's action type is "
            f"{type(action_type).__name__} {fix}"
        )
    if not (action_type.longitudinal and action_type.lateral) or action_type.dynamical:
        raise TypeError(
            "this agent needs a ContinuousAction with both acceleration and steering and a "
            f"kinematic ego; got longitudinal={action_type.longitudinal}, "
            f"lateral={action_type.lateral}, dynamical={action_type.dynamical} {fix}"
        )
    acceleration = tuple(float(v) for v in action_type.acceleration_range)
    steering = tuple(float(v) for v in action_type.steering_range)
    return (acceleration[0], acceleration[1]), (steering[0], steering[1])


def is_kinematic_vehicle(vehicle: Any) -> bool:
    """Whether ``vehicle`` is a plain highway-env ``Vehicle`` (no controller of its own)."""
    from highway_env.vehicle.kinematics import Vehicle

    return type(vehicle) is Vehicle


def vehicle_size(vehicle: Any) -> tuple[float, float]:
    """``(length, width)`` [m] of a highway-env vehicle."""
    return float(vehicle.LENGTH), float(vehicle.WIDTH)


def side_lane_indexes(road: Any, lane_index: tuple) -> dict[str, tuple]:
    """``keep`` / ``left`` / ``right`` → the lane indexes on ``lane_index``'s road segment.

    highway-env numbers a segment's lanes from the left (``LANE_LEFT`` decrements the index);
    ``left`` / ``right`` are present only where that lane exists.
    """
    _from, _to, lane_id = lane_index
    lanes = lane_count(road, lane_index)
    out = {"keep": (_from, _to, lane_id)}
    if lane_id > 0:
        out["left"] = (_from, _to, lane_id - 1)
    if lane_id < lanes - 1:
        out["right"] = (_from, _to, lane_id + 1)
    return out


def lane_on_segment(road: Any, lane_index: tuple, like: tuple) -> tuple:
    """Lane number ``lane_index[2]`` on the road segment of ``like`` (clipped to its lanes).

    A lane target set on one segment is carried to the segment the vehicle has driven onto.
    """
    if tuple(lane_index[:2]) == tuple(like[:2]):
        return tuple(lane_index)
    lanes = lane_count(road, like)
    return (like[0], like[1], int(min(max(lane_index[2], 0), lanes - 1)))


def lane_local(
    road: Any, lane_index: tuple, points_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lane coordinates of world points on the lane ``lane_index``.

    Args:
        road: the road.
        lane_index: ``(from, to, i)``.
        points_world: ``[N, 2]`` positions [m].

    Returns:
        ``(s[N], d[N], heading[N])``: distance along the lane [m], lateral offset from its centre
        line [m] (positive in the sense of a positive heading: towards higher lane numbers on
        highway-env's highways), and the lane's heading at ``s`` [rad].
    """
    from highway_env.road.lane import StraightLane

    lane = road.network.get_lane(lane_index)
    points = np.asarray(points_world, dtype=float).reshape(-1, 2)
    if type(lane) is StraightLane:  # vectorised: the common case of highways
        delta = points - lane.start
        s = delta @ lane.direction
        d = delta @ lane.direction_lateral
        return s, d, np.full(len(points), float(lane.heading))
    coords = np.array([lane.local_coordinates(p) for p in points], dtype=float).reshape(-1, 2)
    headings = np.array([lane.heading_at(s) for s in coords[:, 0]], dtype=float)
    return coords[:, 0], coords[:, 1], headings


# ---------------------------------------------------------------------- inner observation


class _SkippedObservation:
    """Stands in for ``observation_type.observe``: returns one fixed, valid array."""

    def __init__(self, value: Any) -> None:
        self.value = value

    def __call__(self) -> Any:
        return self.value.copy()  # a new array per call, as Gymnasium asks


def skip_inner_observation(base: Any) -> None:
    """Stop the env computing its own observation (e.g. Kinematics) at every step.

    For agents that read only the wrapper's graph and predictions: highway-env builds its
    observation after every step (≈ 14 % of a highway-fast step); here ``observe`` returns one
    zero array of the observation space instead. Call it after every ``reset`` (highway-env
    rebuilds the observation type when it defines its spaces).

    Args:
        base: the highway-env env (``env.unwrapped``).
    """
    observation_type = base.observation_type
    if isinstance(observation_type.__dict__.get("observe"), _SkippedObservation):
        return
    space = observation_type.space()
    value = np.zeros(space.shape, dtype=space.dtype) if hasattr(space, "shape") else space.sample()
    observation_type.observe = _SkippedObservation(value)


def tolerate_continuous_actions(base: Any) -> None:
    """Let highway-env's merge scenario take a continuous action.

    highway-env's ``MergeEnv._rewards`` tests ``action in [0, 2]`` (the meta-action indexes of
    ``LANE_LEFT`` and ``LANE_RIGHT``), which raises on an array action; ``reset`` computes its
    ``info`` with a sampled action, so a ``ContinuousAction`` merge env cannot even be reset. For a
    continuous action the lane-change reward term is scored as for a meta-action that does not
    change lane; every other term does not read the action. A no-op for every other env and for
    discrete actions.
    """
    from highway_env.envs.merge_env import MergeEnv

    if not isinstance(base, MergeEnv) or "_rewards" in vars(base):
        return
    original = base._rewards

    def rewards(action: Any) -> dict[str, float]:
        if isinstance(action, (int, np.integer)):
            return original(action)
        return original(1)  # an index outside [0, 2]: no lane-change term

    base._rewards = rewards
