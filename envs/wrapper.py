"""``ScaleNetObservation``: highway-env scenes as SCALE-Net graphs with predicted trajectories.

At every reset and step the wrapper

1. records every vehicle at every *simulation frame* (a hook on the road's ``step``), so the
   history is right whatever the policy and simulation frequencies (:mod:`envs.history`);
2. takes the vehicles within ``radius`` of the ego now, samples their last T steps on the
   predictor's grid (3.5 s at 0.5 s for the shipped predictors), builds the scene graph
   (eqs. 1–5) and runs the predictor once for all of them;
3. returns a ``gymnasium.spaces.Dict`` observation (ego in slot 0, the ``max_vehicles`` nearest
   others in slots 1..M, every array in the ego frame *now*):

   ==================== ================ =====================================================
   key                  shape, dtype     content
   ==================== ================ =====================================================
   ``observation``      wrapped env's    the wrapped env's own observation, unchanged
   ``nodes``            [M+1, 5] f32     X (eq. 1) now: x, y [m], vx, vy [m/s], heading [rad]
   ``edges``            [M+1, M+1, 4]    Ê now, row-normalised over *every* vehicle in range
   ``node_mask``        [M+1] int8       slot holds a vehicle
   ``history``          [T, M+1, 5] f32  the slots over the last (T − 1)·dt s (3.5 s)
   ``history_mask``     [T, M+1] int8    observed then
   ``predictions``      [M, F, 2] f32    slot 1..M's predicted positions at +dt … +F·dt [m]
   ``prediction_mask``  [M] int8         slot has a prediction
   ==================== ================ =====================================================

   T, F and dt are the predictor's ``history_steps``, ``future_steps`` and ``dt`` (8, 8 and
   0.5 s for the shipped checkpoints and the oracle). Values are clipped to the declared bounds
   (positions ±(radius + 320) m, velocities ±80 m/s, headings ±π), so the observation always lies
   in its space.

``info`` gains ``prediction_ms`` (wall time of the predictor call), ``history_ms`` (recording
frames and sampling the grid) and ``graph_ms`` (building the graph), ``vehicles_in_range``,
``vehicles_dropped`` (in range beyond the M slots), ``slot_vehicle_ids`` (the history's stable ids,
−1 for empty slots) and ``measured_density`` (vehicles per km per lane: the vehicles within
``radius`` of the ego, the ego included, over ``2·radius`` of road and the ego's lane count).

``predictor="oracle"`` gives the true future instead: a deep copy of the environment is simulated
4 s ahead frame by frame with the ego holding its current action — privileged information, an upper
bound for what prediction can give an agent, never a predictor.
"""

from __future__ import annotations

import copy
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from envs.history import VehicleHistory
from envs.registration import fit_simulation_frequency
from scalenet_sim.graph import normalize_edges, positions_to_frame
from scalenet_sim.predictors import ConstantVelocityPredictor, Predictor, load_predictor

__all__ = ["ORACLE", "ScaleNetObservation", "WallTime", "find_wrapper"]

ORACLE = "oracle"
_VELOCITY_BOUND = 80.0  # [m/s] beyond any highway-env speed
_MOTION_BOUND = 320.0  # [m] 4 s at 80 m/s, relative to the ego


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


def _check_highway_env(env: gym.Env) -> None:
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


class ScaleNetObservation(gym.Wrapper):
    """Add the SCALE-Net graph and predicted trajectories to a highway-env observation.

    Args:
        env: a single-agent highway-env environment.
        predictor: a name or checkpoint path for :func:`scalenet_sim.load_predictor`, a
            :class:`~scalenet_sim.predictors.Predictor`, or ``"oracle"`` (privileged truth).
        max_vehicles: M, the number of non-ego slots.
        radius: sensing radius around the ego [m].
    """

    def __init__(
        self,
        env: gym.Env,
        predictor: str | Predictor = "scalenet",
        max_vehicles: int = 16,
        radius: float = 50.0,
    ) -> None:
        _check_highway_env(env)
        super().__init__(env)
        if isinstance(max_vehicles, bool) or not isinstance(max_vehicles, int) or max_vehicles < 1:
            raise ValueError(f"max_vehicles must be a positive integer; got {max_vehicles!r}")
        self.max_vehicles = max_vehicles
        self.radius = float(radius)
        self.oracle = isinstance(predictor, str) and predictor == ORACLE
        self.predictor = None if self.oracle else load_predictor(predictor, radius=self.radius)
        model = self.predictor or ConstantVelocityPredictor(radius=self.radius)
        self.history_steps = model.history_steps
        self.future_steps = model.future_steps
        self.dt = model.dt
        # Builds the scenes the predictor reads, so on the predictor's own time grid (a
        # checkpoint may have been trained with T ≠ 8).
        self.scene_builder = ConstantVelocityPredictor(
            radius=self.radius,
            history_steps=self.history_steps,
            future_steps=self.future_steps,
            dt=self.dt,
        )
        self.history = VehicleHistory(steps=self.history_steps, dt=self.dt)
        self._last_action: Any = None
        self._history_ms = 0.0
        self._last_obs: dict | None = None
        self._last_pose = (0.0, 0.0, 0.0)
        m = max_vehicles
        position = self.radius + _MOTION_BOUND
        state_low = np.array(
            [-position, -position, -_VELOCITY_BOUND, -_VELOCITY_BOUND, -np.pi], dtype=np.float32
        )
        self._state_low, self._state_high = state_low, -state_low
        self._position_bound = np.float32(position)
        self.observation_space = spaces.Dict(
            {
                "observation": env.observation_space,
                "nodes": spaces.Box(
                    np.tile(state_low, (m + 1, 1)),
                    np.tile(-state_low, (m + 1, 1)),
                    dtype=np.float32,
                ),
                "edges": spaces.Box(0.0, 1.0, (m + 1, m + 1, 4), dtype=np.float32),
                "node_mask": spaces.MultiBinary(m + 1),
                "history": spaces.Box(
                    np.tile(state_low, (self.history_steps, m + 1, 1)),
                    np.tile(-state_low, (self.history_steps, m + 1, 1)),
                    dtype=np.float32,
                ),
                "history_mask": spaces.MultiBinary((self.history_steps, m + 1)),
                "predictions": spaces.Box(
                    -position, position, (m, self.future_steps, 2), dtype=np.float32
                ),
                "prediction_mask": spaces.MultiBinary(m),
            }
        )

    # ------------------------------------------------------------------ recording

    @property
    def _clock(self) -> float:
        base = self.env.unwrapped
        return base.steps / base.config["simulation_frequency"]

    def _hook_road(self) -> None:
        """Record every simulation frame: wrap this episode's ``road.step``."""
        base = self.env.unwrapped
        road = base.road
        original = type(road).step.__get__(road)
        frequency = base.config["simulation_frequency"]

        def step(dt: float) -> None:
            original(dt)
            started = time.perf_counter()
            # AbstractEnv._simulate increments ``steps`` after ``road.step``.
            self.history.record((base.steps + 1) / frequency, road.vehicles)
            self._history_ms += (time.perf_counter() - started) * 1e3

        road.step = step

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Reset the env and the history, and observe.

        Raises:
            ValueError: the env's config (perhaps changed by ``configure`` since it was made)
                gives policy steps that are not a whole number of simulation frames ≥ 1 — a
                frozen or mis-timed world (:func:`envs.registration.fit_simulation_frequency`).
        """
        config = self.env.unwrapped.config
        fit_simulation_frequency(config, user=config)  # refuses; never changes the config here
        obs, info = self.env.reset(seed=seed, options=options)
        self.history.reset()
        self._hook_road()
        self.history.record(self._clock, self.env.unwrapped.road.vehicles)
        self._last_action = None
        return self._observe(obs, info)

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        """Step the env (its frames are recorded as they are simulated), and observe."""
        self._last_action = action
        self._history_ms = 0.0
        obs, reward, terminated, truncated, info = self.env.step(action)
        # Frames came through the hook; a no-op if the last one is already there.
        self.history.record(self._clock, self.env.unwrapped.road.vehicles)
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
        scene, _ = self.scene_builder.scene_tensors([states], [valid], [0])
        graph_ms = (time.perf_counter() - started) * 1e3
        started = time.perf_counter()
        if self.oracle:
            future = self._oracle_future(ids, objects)
        else:
            assert self.predictor is not None
            with torch.inference_mode():
                future = self.predictor.predict_tensors(scene)[0].float().cpu().numpy()
        prediction_ms = (time.perf_counter() - started) * 1e3
        slots = min(len(ids), m + 1)
        graph_valid = scene.valid[0].numpy()  # [T, K+1]
        edges = normalize_edges(scene.edges[0, -1], scene.valid[0, -1]).numpy()
        nodes = np.zeros((m + 1, 5), np.float32)
        nodes[:slots] = scene.nodes[0, -1, :slots].numpy()
        edge_obs = np.zeros((m + 1, m + 1, 4), np.float32)
        edge_obs[:slots, :slots] = edges[:slots, :slots]
        node_mask = np.zeros(m + 1, np.int8)
        node_mask[:slots] = graph_valid[-1, :slots]
        history = np.zeros((self.history_steps, m + 1, 5), np.float32)
        history[:, :slots] = scene.states_last[0, :, :slots].numpy()
        history_mask = np.zeros((self.history_steps, m + 1), np.int8)
        history_mask[:, :slots] = graph_valid[:, :slots]
        predictions = np.zeros((m, self.future_steps, 2), np.float32)
        prediction_mask = np.zeros(m, np.int8)
        predicted = scene.target[0].numpy()
        predictions[: slots - 1] = future[1:slots]
        prediction_mask[: slots - 1] = predicted[1:slots]
        observation = {
            "observation": obs,
            "nodes": np.clip(nodes, self._state_low, self._state_high),
            "edges": np.clip(edge_obs, 0.0, 1.0),
            "node_mask": node_mask,
            "history": np.clip(history, self._state_low, self._state_high),
            "history_mask": history_mask,
            "predictions": np.clip(predictions, -self._position_bound, self._position_bound),
            "prediction_mask": prediction_mask,
        }
        ego = self.env.unwrapped.vehicle
        self._last_obs = observation
        self._last_pose = (float(ego.position[0]), float(ego.position[1]), float(ego.heading))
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
        return observation, info

    def _density(self, vehicles: int) -> float:
        base = self.env.unwrapped
        lane_index = base.vehicle.lane_index
        try:
            lanes = len(base.road.network.graph[lane_index[0]][lane_index[1]])
        except (KeyError, TypeError):
            lanes = 1
        return vehicles / (2.0 * self.radius / 1000.0) / max(lanes, 1)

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
        ego_x, ego_y, ego_heading = self._last_pose
        cos, sin = np.cos(ego_heading), np.sin(ego_heading)

        def to_pixels(points: np.ndarray) -> list[tuple[int, int]]:
            world_x = ego_x + cos * points[:, 0] - sin * points[:, 1]
            world_y = ego_y + sin * points[:, 0] + cos * points[:, 1]
            return [world_surface.pos2pix(x, y) for x, y in zip(world_x, world_y, strict=True)]

        surface = pygame.surfarray.make_surface(np.swapaxes(frame, 0, 1))
        obs = self._last_obs
        if self.draw_history:
            for slot in range(obs["nodes"].shape[0]):
                seen = obs["history_mask"][:, slot].astype(bool)
                if seen.sum() >= 2:
                    pygame.draw.lines(
                        surface,
                        (150, 150, 150),
                        False,
                        to_pixels(obs["history"][seen, slot, :2]),
                        2,
                    )
        for slot in np.flatnonzero(obs["prediction_mask"]):
            start = obs["nodes"][slot + 1, None, :2]
            points = to_pixels(np.concatenate([start, obs["predictions"][slot]]))
            pygame.draw.lines(surface, (40, 180, 60), False, points, 2)
            for point in points[1:]:
                pygame.draw.circle(surface, (20, 120, 40), point, 2)
        return np.swapaxes(pygame.surfarray.array3d(surface), 0, 1)

    # ------------------------------------------------------------------ oracle

    def _oracle_future(self, ids: list[int], objects: dict[int, Any]) -> np.ndarray:
        """True positions at +dt … +F·dt of ``ids`` in the ego frame now, ``[K+1, F, 2]``.

        A deep copy of the environment is simulated frame by frame with the ego holding its
        current action (idle before the first step); a vehicle that leaves the road in the copy
        keeps its last position.
        """
        base = self.env.unwrapped
        sim = copy.deepcopy(base)
        sim.road.__dict__.pop("step", None)  # the copy must not feed this wrapper's history
        order = {id(v): i for i, v in enumerate(base.road.vehicles)}
        tracked = [sim.road.vehicles[order[id(objects[vid])]] for vid in ids]
        frequency = sim.config["simulation_frequency"]
        per_step = int(frequency // sim.config["policy_frequency"])
        horizon = self.future_steps * self.dt
        n_frames = int(np.ceil(horizon * frequency - 1e-9))
        positions = np.zeros((n_frames + 1, len(ids), 2))
        positions[0] = [v.position for v in tracked]
        action = self._last_action
        for frame in range(1, n_frames + 1):
            if action is not None and sim.steps % per_step == 0:
                sim.action_type.act(action)
            sim.road.act()
            sim.road.step(1.0 / frequency)
            sim.steps += 1
            on_road = {id(v) for v in sim.road.vehicles}
            positions[frame] = [
                v.position if id(v) in on_road else positions[frame - 1, i]
                for i, v in enumerate(tracked)
            ]
        frame_times = np.arange(n_frames + 1) / frequency
        targets = self.dt * np.arange(1, self.future_steps + 1)
        world = np.stack(
            [
                np.stack(
                    [np.interp(targets, frame_times, positions[:, i, c]) for c in range(2)], -1
                )
                for i in range(len(ids))
            ]
        )  # [K+1, F, 2]
        ego = base.vehicle
        pose = np.array([*ego.position, ego.heading])
        return positions_to_frame(world, pose).astype(np.float32)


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
