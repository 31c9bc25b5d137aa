"""``ScaleNetObservation``: highway-env scenes as SCALE-Net graphs with predicted trajectories.

At every reset and step the wrapper

1. records every vehicle at every *simulation frame* (a hook on the road's ``step``), so the
   history is right whatever the policy and simulation frequencies (:mod:`envs.history`);
2. takes the vehicles within ``radius`` of the ego now, samples their last T steps on the
   predictor's grid (3.5 s at 0.5 s for the shipped predictors), builds the scene graph
   (eqs. 1–5) and runs the predictor once for all of them;
3. returns a ``gymnasium.spaces.Dict`` observation (ego in slot 0, the ``max_vehicles`` nearest
   others in slots 1..M, every array in the ego frame *now*, and the ego's world pose under
   ``ego_pose``, so a consumer can put any of it back into the world without the simulator). The
   keys, shapes, frames, masks and bounds are declared once in :mod:`envs.spec` (its
   :func:`~envs.spec.markdown_table` is the table in the README). T, F and dt are the
   predictor's ``history_steps``, ``future_steps`` and ``dt`` (8, 8 and 0.5 s for the shipped
   checkpoints and the oracle); values are clipped to the declared bounds, so the observation
   always lies in its space.

``info`` gains ``prediction_ms`` (wall time of the predictor call), ``history_ms`` (recording
frames and sampling the grid) and ``graph_ms`` (building the graph), ``vehicles_in_range``,
``vehicles_dropped`` (in range beyond the M slots), ``slot_vehicle_ids`` (the history's stable ids,
−1 for empty slots) and ``measured_density`` (vehicles per km per lane: the vehicles within
``radius`` of the ego, the ego included, over ``2·radius`` of road and the ego's lane count).

``predictor="oracle"`` gives the true future instead: a deep copy of the environment is simulated
4 s ahead frame by frame with the ego holding its current action — privileged information, an upper
bound for what prediction can give an agent, never a predictor.

:meth:`ScaleNetObservation.truth` gives where vehicles (by the ids in ``info["slot_vehicle_ids"]``)
were at recent times: what the evaluator scores predictions against. Everything the wrapper needs
from highway-env's internals goes through :mod:`envs.highway`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from envs import spec
from envs.highway import (
    check_single_agent,
    fast_neighbours,
    frame_time,
    lane_count,
    observe_inner,
    on_frames,
    simulate_env_ahead,
    skip_inner_observation,
    warm_up,
)
from envs.history import VehicleHistory
from envs.registration import fit_simulation_frequency
from scalenet_sim.frames import Pose
from scalenet_sim.graph import SceneBuilder, normalize_edges
from scalenet_sim.predictors import ConstantVelocityPredictor, Predictor, load_predictor

__all__ = [
    "ORACLE",
    "PENDING",
    "PendingPrediction",
    "ScaleNetObservation",
    "WallTime",
    "fill_predictions",
    "find_wrapper",
]

ORACLE = "oracle"

#: ``info`` key of a deferred observation's :class:`PendingPrediction`.
PENDING = "scalenet_pending"


@dataclass(frozen=True)
class PendingPrediction:
    """The predictor's input of one observation whose prediction was deferred.

    What a deferring :class:`ScaleNetObservation` puts under ``info[PENDING]`` (small arrays, so
    it crosses a subprocess pipe cheaply) for :mod:`envs.vector` to predict in one batch.

    Attributes:
        states: ``states_world[T, K+1, 5]`` the ego (slot 0) and every vehicle in range.
        valid: ``[T, K+1]`` bool.
        slots: vehicles in the observation (ego included), ``min(K+1, M+1)``.
    """

    states: np.ndarray
    valid: np.ndarray
    slots: int


def fill_predictions(
    observation: dict[str, np.ndarray],
    slots: int,
    future: np.ndarray,
    predicted: np.ndarray,
    bounds: gym.spaces.Box,
) -> None:
    """Write a scene's predictions into an observation (in place), clipped to ``bounds``.

    Args:
        observation: the observation (or one sub-env's views of a vector observation).
        slots: vehicles in the observation, ego included.
        future: ``[K+1, F, 2]`` the predictor's future of the scene (ego-now frame).
        predicted: ``[K+1]`` bool, which rows are predictions.
        bounds: the ``predictions`` Box of the observation space.
    """
    rows = slice(0, slots - 1)
    observation[spec.PREDICTIONS][rows] = np.clip(
        future[1:slots], bounds.low[rows], bounds.high[rows]
    )
    observation[spec.PREDICTION_MASK][rows] = predicted[1:slots]


class WallTime(float):
    """A wall-clock measurement [ms] that compares equal to any other ``WallTime``.

    Timings differ from run to run by nature; the dynamics do not. Gymnasium's ``check_env``
    checks that two seeded runs give *equal* ``info`` dicts — with plain floats the timing in
    ``info`` would fail it for no fault of the environment. ``WallTime`` keeps the value (it is a
    float for every arithmetic and formatting purpose) and leaves it out of equality.
    """

    __slots__ = ()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, WallTime) or float.__eq__(self, other)

    def __ne__(self, other: object) -> bool:
        return not self.__eq__(other)

    __hash__ = float.__hash__


class ScaleNetObservation(gym.Wrapper):
    """Add the SCALE-Net graph and predicted trajectories to a highway-env observation.

    Args:
        env: a single-agent highway-env environment.
        predictor: a name or checkpoint path for :func:`scalenet_sim.load_predictor`, a
            :class:`~scalenet_sim.predictors.Predictor`, or ``"oracle"`` (privileged truth).
        max_vehicles: M, the number of non-ego slots.
        radius: sensing radius around the ego [m].
        warmup_s: [s] simulated at every reset before the first observation, the ego driven by
            IDM/MOBIL (:func:`envs.highway.warm_up`): traffic settles from its spawn transient
            and every vehicle has a full history; the episode's ``duration`` counts from after
            it, and ``info`` says ``warmup_s``, ``warmup_redraws`` and whether the ego crashed
            during it (``warmup_crashed``).
        warmup_redraws: at most this many times, a scene whose warm-up crashed the ego (the
            IDM/MOBIL stand-in, before any agent acts) is drawn anew (the env reset again
            without a seed: its generators go on, so the episode is still a function of the
            reset's seed) and warmed up again, so that no episode starts with a crash no agent
            could avoid. 0 keeps the crashed start (``info["warmup_crashed"]`` True).
        defer_prediction: build the scene and the graph but do not run the predictor:
            ``predictions`` and ``prediction_mask`` stay 0 and ``info[PENDING]`` holds the
            predictor's input, for a vector wrapper of :mod:`envs.vector` that predicts every
            sub-env in one pass (it switches this on itself, see :meth:`defer_predictions`).
        inner_observation: False: the wrapped env no longer computes its own observation
            (:func:`envs.highway.skip_inner_observation`): ``observation`` is a constant zero
            array of its space — for agents that read only the graph and the predictions.
        fast_neighbours: answer IDM/MOBIL's neighbour searches with
            :func:`envs.highway.fast_neighbours` (the same vehicles, so the same traffic, frame
            for frame; tested); False keeps highway-env's own loop.
        oracle_range: for ``predictor="oracle"``: None (default) simulates the whole road ahead
            (the exact truth); a distance [m] simulates only the vehicles within it of the
            tracked ones (``within`` of :func:`envs.highway.simulate_env_ahead`), several times
            faster on a crowded road, for training oracle agents.
    """

    def __init__(
        self,
        env: gym.Env,
        predictor: str | Predictor = "scalenet",
        max_vehicles: int = 16,
        radius: float = 50.0,
        warmup_s: float = 0.0,
        defer_prediction: bool = False,
        inner_observation: bool = True,
        warmup_redraws: int = 10,
        fast_neighbours: bool = True,
        oracle_range: float | None = None,
    ) -> None:
        check_single_agent(env)
        if not isinstance(inner_observation, bool):
            raise ValueError(f"inner_observation must be True or False; got {inner_observation!r}")
        if not isinstance(fast_neighbours, bool):
            raise ValueError(f"fast_neighbours must be True or False; got {fast_neighbours!r}")
        self.inner_observation = inner_observation
        self.fast_neighbours = fast_neighbours
        if oracle_range is not None and (
            isinstance(oracle_range, bool)
            or not isinstance(oracle_range, int | float)
            or not (0.0 < oracle_range < float("inf"))
        ):
            raise ValueError(
                f"oracle_range must be None (simulate every vehicle) or a distance > 0 [m]; "
                f"got {oracle_range!r}"
            )
        self.oracle_range = None if oracle_range is None else float(oracle_range)
        super().__init__(env)
        if isinstance(max_vehicles, bool) or not isinstance(max_vehicles, int) or max_vehicles < 1:
            raise ValueError(f"max_vehicles must be a positive integer; got {max_vehicles!r}")
        self.max_vehicles = max_vehicles
        self.radius = float(radius)
        if (
            isinstance(warmup_s, bool)
            or not isinstance(warmup_s, int | float)
            or not (0.0 <= warmup_s < float("inf"))
        ):
            raise ValueError(f"warmup_s must be a number of seconds >= 0; got {warmup_s!r}")
        self.warmup_s = float(warmup_s)
        if (
            isinstance(warmup_redraws, bool)
            or not isinstance(warmup_redraws, int)
            or (warmup_redraws < 0)
        ):
            raise ValueError(f"warmup_redraws must be an integer >= 0; got {warmup_redraws!r}")
        self.warmup_redraws = warmup_redraws
        self.oracle = isinstance(predictor, str) and predictor == ORACLE
        self._predictor_source = predictor
        self.defer_prediction = False
        self.predictor = None if self.oracle else load_predictor(predictor, radius=self.radius)
        model = self.predictor or ConstantVelocityPredictor(radius=self.radius)
        self.history_steps = model.history_steps
        self.future_steps = model.future_steps
        self.dt = model.dt
        # Builds the scenes the predictor reads, so on the predictor's own time grid (a
        # checkpoint may have been trained with T ≠ 8).
        self.scene_builder = SceneBuilder(self.history_steps, self.dt, self.radius, model.name)
        self.history = VehicleHistory(steps=self.history_steps, dt=self.dt)
        self._last_action: Any = None
        self._history_ms = 0.0
        self._last_obs: dict | None = None
        self.observation_spec = spec.ObservationSpec(
            max_vehicles, self.history_steps, self.future_steps, self.radius
        )
        self.observation_space = self.observation_spec.space(env.observation_space)
        self.defer_predictions(defer_prediction)

    def defer_predictions(self, on: bool = True) -> tuple[Any, float]:
        """Switch deferred prediction on or off (see ``defer_prediction``).

        Returns:
            ``(predictor, radius)`` as this wrapper was given them: what the vector wrapper
            loads to predict for it.

        Raises:
            ValueError: ``on`` is not a bool, or the predictor is the oracle (it simulates this
                env ahead: it cannot run anywhere else).
        """
        if not isinstance(on, bool):
            raise ValueError(f"defer_prediction must be True or False; got {on!r}")
        if on and self.oracle:
            raise ValueError(
                "oracle predictions simulate the env itself ahead and cannot be deferred to a "
                "vector wrapper; use predictor='oracle' without batched prediction"
            )
        self.defer_prediction = on
        return self._predictor_source, self.radius

    # ------------------------------------------------------------------ recording

    def _record_frame(self, now: float) -> None:
        """Subscriber of every simulation frame (:func:`envs.highway.on_frames`)."""
        started = time.perf_counter()
        self.history.record(now, self.env.unwrapped.road.vehicles)
        self._history_ms += (time.perf_counter() - started) * 1e3

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Reset the env and the history, and observe.

        Raises:
            ValueError: the env's config (perhaps changed by ``configure`` since it was made)
                gives policy steps that are not a whole number of simulation frames ≥ 1 — a
                frozen or mis-timed world (:func:`envs.registration.fit_simulation_frequency`).
        """
        config = self.env.unwrapped.config
        fit_simulation_frequency(config, user=config)  # refuses; never changes the config here
        self._history_ms = 0.0
        obs, info = self.env.reset(seed=seed, options=options)
        redraws = 0
        while True:
            obs, crashed = self._start_episode(obs)
            if not crashed or redraws >= self.warmup_redraws:
                break
            # the ego crashed before any agent acted: draw the scene anew (no seed: the env's
            # generators go on from this reset's, so the episode still follows from its seed)
            redraws += 1
            obs, info = self.env.reset(options=options)
        if self.warmup_s > 0:
            info = {
                **info,
                "warmup_s": self.warmup_s,
                "warmup_crashed": crashed,
                "warmup_redraws": redraws,
            }
        self._last_action = None
        return self._observe(obs, info)

    def _start_episode(self, obs: Any) -> tuple[Any, bool]:
        """Start the history and warm up after the env's reset.

        Returns:
            The inner observation, and whether the warm-up crashed the ego.
        """
        base = self.env.unwrapped
        if not self.inner_observation:
            skip_inner_observation(base)
            obs = observe_inner(base)
        self.history.reset()
        if self.fast_neighbours:
            fast_neighbours(base)
        on_frames(base, self._record_frame)
        self.history.record(frame_time(base), base.road.vehicles)
        if self.warmup_s <= 0:
            return obs, False
        ego = base.vehicle
        warm_up(base, self.warmup_s, lambda stand_in: self.history.alias(stand_in, ego))
        self.history.record(frame_time(base), base.road.vehicles)
        return observe_inner(base), bool(ego.crashed)

    def resync(self) -> tuple[dict, dict]:
        """Forget the history and observe the road as it is now (``observation`` left None).

        For scenes built or edited by hand after ``reset`` (tests, tools): the edited vehicles
        start with a one-frame history, as if they had just appeared.
        """
        base = self.env.unwrapped
        self.history.reset()
        self.history.record(frame_time(base), base.road.vehicles)
        return self._observe(None, {})

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        """Step the env (its frames are recorded as they are simulated), and observe."""
        self._last_action = action
        self._history_ms = 0.0
        obs, reward, terminated, truncated, info = self.env.step(action)
        # Frames came through the hook; a no-op if the last one is already there.
        base = self.env.unwrapped
        self.history.record(frame_time(base), base.road.vehicles)
        observation, info = self._observe(obs, info)
        # Some highway-env scenarios (merge-generic) return numpy bools; Gymnasium wants bool.
        return observation, reward, bool(terminated), bool(truncated), info

    # ------------------------------------------------------------------ observing

    def _in_range(self) -> tuple[int, list[int], dict[int, Any]]:
        base = self.env.unwrapped
        ego = base.vehicle
        ego_id = self.history.vehicle_id(ego)
        objects = {self.history.vehicle_id(v): v for v in base.road.vehicles}
        ego_position = np.asarray(ego.position, dtype=np.float64)
        near = []
        for vid, vehicle in objects.items():
            if vid == ego_id:
                continue
            distance = float(np.linalg.norm(np.asarray(vehicle.position) - ego_position))
            if distance <= self.radius:
                near.append((distance, vid))
        near.sort()
        return ego_id, [vid for _, vid in near], objects

    def _observe(self, obs: Any, info: dict) -> tuple[dict, dict]:
        m = self.max_vehicles
        started = time.perf_counter()
        ego_id, in_range, objects = self._in_range()
        ids = [ego_id, *in_range]
        states, valid = self.history.grid(ids)
        history_ms = self._history_ms + (time.perf_counter() - started) * 1e3
        started = time.perf_counter()
        scene, _ = self.scene_builder([states], [valid], [0])
        graph_ms = (time.perf_counter() - started) * 1e3
        started = time.perf_counter()
        future = None
        if self.oracle:
            future = self._oracle_future(ids, objects)
        elif not self.defer_prediction:
            assert self.predictor is not None
            with torch.inference_mode():
                future = self.predictor.predict_tensors(scene)[0].float().cpu().numpy()
        prediction_ms = (time.perf_counter() - started) * 1e3
        slots = min(len(ids), m + 1)
        graph_valid = scene.valid[0].numpy()  # [T, K+1]
        edges = normalize_edges(scene.edges[0, -1], scene.valid[0, -1]).numpy()
        observation = self.observation_spec.empty()
        observation[spec.NODES][:slots] = scene.nodes[0, -1, :slots].numpy()
        observation[spec.EDGES][:slots, :slots] = edges[:slots, :slots]
        observation[spec.NODE_MASK][:slots] = graph_valid[-1, :slots]
        observation[spec.HISTORY][:, :slots] = scene.states_last[0, :, :slots].numpy()
        observation[spec.HISTORY_MASK][:, :slots] = graph_valid[:, :slots]
        observation[spec.EGO_POSE][:] = Pose.of_vehicle(self.env.unwrapped.vehicle).as_array()
        observation = self.observation_spec.clip({spec.INNER: obs, **observation})
        if future is not None:
            predicted = scene.target[0].numpy()
            bounds = self.observation_space[spec.PREDICTIONS]
            fill_predictions(observation, slots, future, predicted, bounds)
        self._last_obs = observation
        slot_ids = np.full(m + 1, -1, dtype=np.int64)
        slot_ids[:slots] = ids[:slots]
        info = dict(info)
        info.update(
            prediction_ms=WallTime(prediction_ms),
            history_ms=WallTime(history_ms),
            graph_ms=WallTime(graph_ms),
            vehicles_in_range=len(in_range),
            vehicles_dropped=max(len(in_range) - m, 0),
            slot_vehicle_ids=slot_ids,
            measured_density=self._density(len(in_range) + 1),
        )
        if future is None:
            info[PENDING] = PendingPrediction(states, valid, slots)
        return observation, info

    def _density(self, vehicles: int) -> float:
        base = self.env.unwrapped
        lanes = lane_count(base.road, base.vehicle.lane_index)
        return vehicles / (2.0 * self.radius / 1000.0) / lanes

    # ------------------------------------------------------------------ truth

    @property
    def prediction_times(self) -> np.ndarray:
        """``[F]`` offsets [s] of the predictions from the observation's time: dt … F·dt."""
        return self.dt * np.arange(1, self.future_steps + 1)

    def truth(self, ids: Any, times: Any) -> tuple[np.ndarray, np.ndarray]:
        """Where vehicles were: world positions of ``ids`` at ``times`` (simulator clock [s]).

        What predictions are scored against: ``ids`` are the history's stable ids (as in
        ``info["slot_vehicle_ids"]``), ``times`` ascending and in the past. A time a vehicle was
        not on the road then, or older than the history keeps (:meth:`truth_retained`), is
        invalid.

        Returns:
            ``positions_world[len(ids), len(times), 2]`` and ``valid`` of the same leading shape.
        """
        states, valid = self.history.at([int(i) for i in ids], np.asarray(times, float))
        return states[..., :2].transpose(1, 0, 2), valid.T

    def truth_retained(self, time: float) -> bool:
        """Whether :meth:`truth` still knows ``time`` (the history keeps the last few seconds)."""
        return self.history.retained(time)

    # ------------------------------------------------------------------ rendering

    def render(self) -> Any:
        """The wrapped env's frame; in ``rgb_array`` mode with the predictions drawn on it.

        Each predicted trajectory is a green polyline from the vehicle to its +4 s position (dots
        every 0.5 s); with ``draw_history`` (an attribute, default True) the last 3.5 s of each
        slot are drawn in grey.
        """
        frame = self.env.render()
        if frame is None or self.env.render_mode != "rgb_array" or self._last_obs is None:
            return frame
        return self._draw(np.ascontiguousarray(frame))

    draw_history = True

    def _draw(self, frame: np.ndarray) -> np.ndarray:
        import pygame

        base = self.env.unwrapped
        viewer = getattr(base, "viewer", None)
        if viewer is None:
            return frame
        world_surface = viewer.sim_surface
        obs = self._last_obs
        pose = Pose.of(obs[spec.EGO_POSE])

        def to_pixels(points_ego: np.ndarray) -> list[tuple[int, int]]:
            world = pose.from_frame(np.asarray(points_ego, dtype=np.float64))
            return [world_surface.pos2pix(x, y) for x, y in world]

        surface = pygame.surfarray.make_surface(np.swapaxes(frame, 0, 1))
        if self.draw_history:
            for slot in range(obs[spec.NODES].shape[0]):
                seen = obs[spec.HISTORY_MASK][:, slot].astype(bool)
                if seen.sum() >= 2:
                    pygame.draw.lines(
                        surface,
                        (150, 150, 150),
                        False,
                        to_pixels(obs[spec.HISTORY][seen, slot, :2]),
                        2,
                    )
        for slot in np.flatnonzero(obs[spec.PREDICTION_MASK]):
            start = obs[spec.NODES][slot + 1, None, :2]
            points = to_pixels(np.concatenate([start, obs[spec.PREDICTIONS][slot]]))
            pygame.draw.lines(surface, (40, 180, 60), False, points, 2)
            for point in points[1:]:
                pygame.draw.circle(surface, (20, 120, 40), point, 2)
        return np.swapaxes(pygame.surfarray.array3d(surface), 0, 1)

    # ------------------------------------------------------------------ oracle

    def _oracle_future(self, ids: list[int], objects: dict[int, Any]) -> np.ndarray:
        """True positions at +dt … +F·dt of ``ids`` in the ego frame now, ``[K+1, F, 2]``.

        A copy of the environment is simulated frame by frame with the ego holding its current
        action (idle before the first step; :func:`envs.highway.simulate_env_ahead`).
        """
        base = self.env.unwrapped
        tracked = [objects[vid] for vid in ids]
        horizon = self.future_steps * self.dt
        frame_times, positions = simulate_env_ahead(
            base, tracked, self._last_action, horizon, self.oracle_range
        )
        targets = self.prediction_times
        world = np.stack(
            [
                np.stack(
                    [np.interp(targets, frame_times, positions[:, i, c]) for c in range(2)], -1
                )
                for i in range(len(ids))
            ]
        ).reshape(len(ids), len(targets), 2)  # [K+1, F, 2]
        return Pose.of_vehicle(base.vehicle).to_frame(world).astype(np.float32)


def find_wrapper(env: gym.Env) -> ScaleNetObservation:
    """The :class:`ScaleNetObservation` inside ``env`` (``gym.make`` adds layers around it).

    Raises:
        TypeError: ``env`` holds none (it was not made as ``scalenet_sim/<id>`` or wrapped).
    """
    layer: Any = env
    while layer is not None:
        if isinstance(layer, ScaleNetObservation):
            return layer
        layer = getattr(layer, "env", None)
    raise TypeError(
        f"{env} holds no envs.wrapper.ScaleNetObservation (make it with "
        "gym.make('scalenet_sim/<id>', ...) or wrap a highway-env env in ScaleNetObservation)"
    )
