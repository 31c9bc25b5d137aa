"""Rule-based agents: highway-env's own IDM/MOBIL driver, and a prediction-aware planner.

Both read the simulator (``env.unwrapped``) through :mod:`envs.highway` and act through
highway-env's ``DiscreteMetaAction`` (``LANE_LEFT``, ``IDLE``, ``LANE_RIGHT``, ``FASTER``,
``SLOWER``). Neither touches the environment's random generator or its vehicles: the IDM driver
evaluates a stand-in vehicle (:func:`envs.highway.idm_decision`), the planner rolls stand-ins of
the ego forward on their own (:func:`envs.highway.rollout_ego`) and reads the other vehicles from
the observation (keys of :mod:`envs.spec`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import BaseAgent
from envs import spec
from envs.highway import (
    bumper_gap,
    idm_decision,
    interpolate,
    lane_count,
    meta_action_indexes,
    rollout_ego,
)
from scalenet_sim.frames import Pose

__all__ = ["IDMAgent", "PlannerConfig", "PredictivePlanner", "meta_actions"]

_LENGTH = 5.0  # [m] highway-env vehicle length
_WIDTH = 2.0  # [m] highway-env vehicle width


def meta_actions(env: gym.Env) -> dict[str, int]:
    """Label → index of the env's ``DiscreteMetaAction``; a clear error for other action types."""
    return meta_action_indexes(env)


def _speed_action(
    target_speeds: np.ndarray, speed: float, current_target: float, desired: float, idx: dict
) -> int:
    """FASTER / SLOWER / IDLE: the set-point move that brings the set-point closest to ``desired``.

    ``MDPVehicle`` moves its set-point one step from the set-point nearest its *current speed*;
    ``IDLE`` keeps the set-point it has (``current_target``).
    """
    nearest = int(np.argmin(np.abs(target_speeds - speed)))
    top = target_speeds.size - 1
    options = {
        "IDLE": float(current_target),
        "FASTER": float(target_speeds[min(nearest + 1, top)]),
        "SLOWER": float(target_speeds[max(nearest - 1, 0)]),
    }
    best, best_error = "IDLE", np.inf  # IDLE first: it wins ties
    for label, value in options.items():
        error = abs(value - desired)
        if label in idx and error < best_error:
            best, best_error = label, error
    return idx[best]


class IDMAgent(BaseAgent):
    """The ego drives like highway-env's traffic: IDM longitudinally, MOBIL for lane changes.

    At each step an ``IDMVehicle`` stand-in is created at the ego's state and evaluated in the ego's
    place on the road (the ego is swapped out of ``road.vehicles`` for the call, then back). Its
    MOBIL decision becomes ``LANE_LEFT`` / ``LANE_RIGHT``; otherwise its IDM acceleration ``a`` sets
    the desired speed ``v + a·τ`` with the look-ahead ``τ = max(lookahead, T)`` (T = one policy
    period), and the agent moves the cruise set-point towards it (``FASTER`` / ``SLOWER`` /
    ``IDLE``: the set-point nearest the desired speed). A commanded deceleration harder than
    ``brake_threshold`` takes precedence over a lane change.

    Why a look-ahead and not one policy period: with set-points 5 m/s apart, ``v + a·T`` only
    reaches the next set-point when ``a·T > 2.5 m/s``; on a free road IDM's ``a`` at 25 m/s
    (target 30) is ≈ 1.5 m/s², so at 1 Hz the ego stayed at 25 m/s and at 2 Hz at 15 m/s. With
    τ = 2 s the choice no longer depends on the policy frequency: the set-point moves up whenever
    IDM would gain more than half a set-point spacing within 2 s (up to the top set-point on a
    free road), and down as soon as IDM brakes harder than 1.25 m/s² (more responsive braking
    than before at 1 Hz, where it took 2.5 m/s²).

    Args:
        desired_speed: IDM's target speed [m/s]; None takes the top meta-action set-point.
        brake_threshold: [m/s²] deceleration that pre-empts a lane change.
        lookahead: [s] the look-ahead τ of the desired speed (at least one policy period).
    """

    name = "idm"
    predictor = None

    def __init__(
        self,
        desired_speed: float | None = None,
        brake_threshold: float = 3.0,
        lookahead: float = 2.0,
    ) -> None:
        super().__init__()
        if (
            isinstance(lookahead, bool)
            or not isinstance(lookahead, int | float)
            or not (0.0 <= lookahead < float("inf"))
        ):
            raise ValueError(
                f"IDMAgent lookahead must be a number of seconds >= 0; got {lookahead!r}"
            )
        self.desired_speed = desired_speed
        self.brake_threshold = float(brake_threshold)
        self.lookahead = float(lookahead)
        self._index: dict[str, int] = {}

    def attach(self, env: gym.Env) -> None:
        """Check the env's action type."""
        super().attach(env)
        self._index = meta_actions(env)

    def decide(self) -> tuple[str, float]:
        """MOBIL's lane choice (``LEFT`` / ``RIGHT`` / ``KEEP``) and IDM's acceleration now."""
        base = self._base()
        ego = base.vehicle
        wanted, acceleration = idm_decision(base, self.desired_speed)
        lane = "KEEP"
        changing = ego.lane_index != ego.target_lane_index  # already changing lane
        if not changing and wanted[:2] == ego.lane_index[:2] and wanted[2] != ego.lane_index[2]:
            lane = "LEFT" if wanted[2] < ego.lane_index[2] else "RIGHT"
        return lane, acceleration

    def act(self, observation: Any, info: dict) -> int:
        """The meta-action that expresses IDM/MOBIL's decision."""
        base = self._base()
        lane, acceleration = self.decide()
        idx = self._index
        if lane != "KEEP" and acceleration > -self.brake_threshold:
            label = "LANE_LEFT" if lane == "LEFT" else "LANE_RIGHT"
            if label in idx and idx[label] in base.action_type.get_available_actions():
                return idx[label]
        ego = base.vehicle
        period = max(1.0 / base.config["policy_frequency"], self.lookahead)
        desired = max(float(ego.speed) + acceleration * period, 0.0)
        return _speed_action(
            np.asarray(ego.target_speeds, float),
            float(ego.speed),
            float(ego.target_speed),
            desired,
            idx,
        )


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Scoring of :class:`PredictivePlanner` (units in brackets).

    A candidate meta-action is rolled out for ``horizon`` seconds and sampled every ``resolution``
    seconds, along with every other vehicle's predicted trajectory (linear between the 0.5 s
    prediction points, starting from its position now). In the ego's own frame at each instant,
    a vehicle *conflicts* when it is closer than ``length + longitudinal_margin`` along the ego's
    heading and ``width + lateral_margin`` across it; both margins grow by ``margin_growth`` per
    second of look-ahead, since predictions get less certain. An action is *safe* when no vehicle
    conflicts within the horizon. Among safe actions the planner maximises

        score = w_speed · mean speed / top set-point
              − w_headway · mean over time of max over leaders of (1 − gap / (v · headway))₊²
              − w_lane_change · [action changes lane]
              + w_right_lane · final lane index / (lanes − 1)

    where a leader is a vehicle ahead within ``lane_half_width`` across, and ``gap`` is
    bumper to bumper. If no action is safe, it takes the one whose first conflict comes latest
    (ties broken by score) — the time-to-collision criterion.
    """

    horizon: float = 4.0  # [s]
    resolution: float = 0.1  # [s]
    longitudinal_margin: float = 1.5  # [m]
    lateral_margin: float = 0.4  # [m]
    margin_growth: float = 0.25  # [m/s]
    headway: float = 1.2  # [s]
    lane_half_width: float = 2.0  # [m]
    w_speed: float = 1.0
    w_headway: float = 2.0
    w_lane_change: float = 0.05
    w_right_lane: float = 0.02

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"PlannerConfig.{field.name} must be finite and >= 0; got {value}")
        if self.horizon <= 0 or self.resolution <= 0 or self.headway <= 0:
            raise ValueError("PlannerConfig.horizon, resolution and headway must be > 0")


class PredictivePlanner(BaseAgent):
    """Score every available meta-action against the predicted trajectories in the observation.

    The ego is rolled forward with highway-env's own vehicle model (a fresh ``MDPVehicle`` at the
    ego's state, given the meta-action and then held, frame by frame at the simulation frequency),
    and scored by :class:`PlannerConfig`'s rule against ``observation["predictions"]`` — so
    ``planner-cv``, ``planner-vlstm``, ``planner-scalenet`` and ``planner-oracle`` are this one
    planner on envs wrapped with those predictors (``oracle``: the true futures, privileged — an
    upper bound). Vehicles in a slot without a prediction are extrapolated at constant velocity.

    Args:
        predictor: the predictions to ask the wrapper for (``"cv"``, ``"scalenet"``, ``"oracle"``…).
        config: scoring parameters.
    """

    name = "planner"

    def __init__(self, predictor: str | None = "scalenet", config: PlannerConfig | None = None):
        super().__init__()
        self.predictor = predictor
        self.name = f"planner-{predictor}" if predictor else "planner"
        self.config = config or PlannerConfig()
        self._index: dict[str, int] = {}
        self.last_scores: dict[str, dict[str, float]] = {}
        self._prediction_dt = 0.5  # [s] the wrapper's prediction grid; attach() reads it

    def attach(self, env: gym.Env) -> None:
        """Check the env's action type, and the time grid of its predictions."""
        super().attach(env)
        self._index = meta_actions(env)
        from envs.wrapper import find_wrapper

        wrapper = find_wrapper(env)  # the planner reads its predictions
        offsets = wrapper.prediction_times
        self._prediction_dt = float(offsets[0])
        reach = float(offsets[-1])
        if self.config.horizon > reach + 1e-9:
            raise ValueError(
                f"PlannerConfig.horizon is {self.config.horizon} s but the predictions reach "
                f"{reach} s ({len(offsets)} steps of {self._prediction_dt} s)"
            )

    # ------------------------------------------------------------------ roll-outs

    def _times(self) -> np.ndarray:
        steps = round(self.config.horizon / self.config.resolution)
        return np.arange(steps + 1) * self.config.resolution

    def rollout(self, label: str) -> np.ndarray:
        """Ego pose ``[K+1, 4]`` (x, y [m] and heading [rad] in the ego frame now, speed [m/s]).

        Sampled at :meth:`_times`, holding ``label`` from now on.
        """
        base = self._base()
        ego = base.vehicle
        frame_times, poses = rollout_ego(base, label, self.config.horizon)
        times = self._times()
        sampled = interpolate(times, frame_times, poses)
        sampled[:, :2] = Pose.of_vehicle(ego).to_frame(sampled[:, :2])  # world → ego frame now
        sampled[:, 2] -= ego.heading
        return sampled

    def others(self, observation: dict) -> np.ndarray:
        """Other vehicles' positions ``[J, K+1, 2]`` (ego frame now) at :meth:`_times`."""
        nodes = np.asarray(observation[spec.NODES], dtype=float)
        present = np.asarray(observation[spec.NODE_MASK], dtype=bool)[1:]
        predicted = np.asarray(observation[spec.PREDICTION_MASK], dtype=bool)
        predictions = np.asarray(observation[spec.PREDICTIONS], dtype=float)
        times = self._times()
        future_steps = predictions.shape[1]
        knots = np.arange(future_steps + 1) * self._prediction_dt
        tracks = []
        for slot in np.flatnonzero(present):
            start = nodes[slot + 1, :2]
            if predicted[slot]:
                points = np.concatenate([start[None], predictions[slot]])
                track = np.stack([np.interp(times, knots, points[:, c]) for c in range(2)], -1)
            else:  # no prediction for this slot: constant velocity from its state now
                track = start[None] + times[:, None] * nodes[slot + 1, None, 2:4]
            tracks.append(track)
        return np.asarray(tracks).reshape(len(tracks), times.size, 2)

    # ------------------------------------------------------------------ scoring

    def evaluate(self, label: str, ego: np.ndarray, others: np.ndarray) -> dict[str, float]:
        """Safety and score of one rolled-out action (see :class:`PlannerConfig`)."""
        c = self.config
        base = self._base()
        times = self._times()
        top = float(np.max(getattr(base.vehicle, "target_speeds", [30.0])))
        first_conflict = np.inf
        headway_cost = 0.0
        if others.shape[0]:
            rel = others - ego[None, :, :2]  # [J, K, 2] ego frame now
            cos, sin = np.cos(ego[:, 2]), np.sin(ego[:, 2])
            along = cos[None] * rel[..., 0] + sin[None] * rel[..., 1]  # ego's own frame at t
            across = -sin[None] * rel[..., 0] + cos[None] * rel[..., 1]
            grow = c.margin_growth * times[None]
            conflict = (np.abs(along) < _LENGTH + c.longitudinal_margin + grow) & (
                np.abs(across) < _WIDTH + c.lateral_margin + grow
            )
            hits = np.flatnonzero(conflict.any(axis=0))
            if hits.size:
                first_conflict = float(times[hits[0]])
            leaders = (along > 0) & (np.abs(across) < c.lane_half_width)
            gap = bumper_gap(along, _LENGTH, _LENGTH)
            wanted = np.maximum(ego[None, :, 3], 1.0) * c.headway
            shortfall = np.where(leaders, np.clip(1.0 - gap / wanted, 0.0, None), 0.0)
            headway_cost = float(np.mean(np.max(shortfall, axis=0) ** 2))
        lanes_count, lane_index = self._final_lane(label)
        score = (
            c.w_speed * float(np.mean(ego[:, 3])) / max(top, 1e-6)
            - c.w_headway * headway_cost
            - c.w_lane_change * float(label in ("LANE_LEFT", "LANE_RIGHT"))
            + c.w_right_lane * (lane_index / (lanes_count - 1) if lanes_count > 1 else 0.0)
        )
        return {
            "safe": float(first_conflict == np.inf),
            "first_conflict": first_conflict,
            "score": score,
            "headway_cost": headway_cost,
        }

    def _final_lane(self, label: str) -> tuple[int, int]:
        base = self._base()
        ego = base.vehicle
        index = int(ego.target_lane_index[2])
        lanes = lane_count(base.road, ego.target_lane_index)
        if label == "LANE_LEFT":
            index = max(index - 1, 0)
        elif label == "LANE_RIGHT":
            index = min(index + 1, lanes - 1)
        return lanes, index

    def act(self, observation: dict, info: dict) -> int:
        """The best safe meta-action; if none is safe, the one whose first conflict is latest."""
        base = self._base()
        labels = {v: k for k, v in self._index.items()}
        available = [labels[a] for a in base.action_type.get_available_actions() if a in labels]
        others = self.others(observation)
        scores = {label: self.evaluate(label, self.rollout(label), others) for label in available}
        self.last_scores = scores
        safe = [label for label in available if scores[label]["safe"]]
        if safe:
            best = max(safe, key=lambda label: scores[label]["score"])
        else:
            best = max(
                available,
                key=lambda label: (scores[label]["first_conflict"], scores[label]["score"]),
            )
        return self._index[best]
