"""A committed trajectory planner: lane target × acceleration profile, checked against predictions.

:class:`TrajectoryPlanner` drives the way a comfortable vehicle must, so that hazards have to be
foreseen rather than braked away at the last moment:

- **braking** is limited to ``comfort_brake`` (3.5 m/s²); plans that hold ``-emergency_brake``
  (7 m/s²) are weighed only when no comfort plan is safe;
- **a lane change cannot be aborted**: once the lane target differs from the lane the ego is in,
  every candidate keeps that target until the ego is within ``lane_tolerance`` of its centre line;
- **decision latency**: for the first ``latency`` seconds every candidate still executes the
  previously committed plan (its acceleration and its lane target).

It re-plans at every policy step. Candidates are lane target (``keep`` / ``left`` / ``right``
where the road has the lane) × a held acceleration (``-comfort_brake``, ``accelerations``, and
the emergency hold), labelled ``"keep/-3.5"``, ``"left/+1.0"``, … Each candidate is rolled out
``horizon`` seconds, frame by frame at the simulation frequency, with *exactly* the commands the
planner would send: one (acceleration, steering) pair per policy step, integrated with
highway-env's kinematic bicycle model, so a plan is what the ego will do if it stays committed.
The steering of each step comes from a lateral controller towards the target lane's centre line
(:func:`lateral_command`). The env must use highway-env's ``ContinuousAction``
(:attr:`TrajectoryPlanner.env_config` selects it), which makes the ego a plain kinematic
vehicle that holds each command for the policy step.

Every plan is checked against the *time-indexed* trajectory of every other vehicle in the
observation (its position now, then its predicted positions at the 0.5 s knots, linear between
them, sampled at every simulation frame; a slot without a prediction moves at constant velocity),
and scored by :func:`score_plans` — one function for the agent's own decision and for the
per-decision audit (:meth:`TrajectoryPlanner.rescore`, the protocol of
:mod:`scalenet_sim.evaluation.audit`).

**Margins from the predictor's measured error.** The ego footprint is inflated by

    margin_long(t) = base_length_margin + k · rmse(t)
    margin_lat(t)  = base_width_margin  + k · lateral_rmse_share · rmse(t)

with ``k = rmse_gain`` (1.0; 0 gives every predictor the same margins) and ``rmse(t)`` the
predictor's validation RMSE at horizon t, linear between (0 s, 0 m), (1 s, r₁) … (4 s, r₄):
for a checkpoint, ``metadata["val"]["rmse"]`` of its ``config.json`` (recorded by training on the
validation split); for constant velocity, :data:`CV_RMSE` (no checkpoint: measured with
``scalenet-sim evaluate-predictors`` on the validation split of the shipped checkpoints'
dataset, ``data/mixed200``); for the oracle, 0. ``LatticeConfig.rmse`` overrides it.
The RMSE is a 2-D error, mostly along the lane on highways, hence the smaller lateral share (a
full share would make every vehicle in the next lane a conflict at 4 s for constant velocity).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import BaseAgent
from envs import spec
from envs.highway import (
    continuous_action_ranges,
    frame_time,
    is_kinematic_vehicle,
    lane_count,
    lane_local,
    lane_on_segment,
    side_lane_indexes,
    vehicle_size,
)
from scalenet_sim.evaluation.audit import Decision, PlanScore
from scalenet_sim.frames import Pose, wrap_angle

__all__ = [
    "CV_RMSE",
    "LatticeConfig",
    "TrajectoryPlanner",
    "lateral_command",
    "predictor_rmse",
    "score_plans",
]

#: Constant velocity's RMSE [m] at 1, 2, 3, 4 s on the validation split of ``data/mixed200``, the
#: split the shipped checkpoints record their validation RMSE on (every window:
#: ``scalenet-sim evaluate-predictors --data data/mixed200 --split val --predictors cv``).
CV_RMSE = (0.575, 1.363, 2.320, 3.432)

_HORIZONS = (1.0, 2.0, 3.0, 4.0)  # [s] of the RMSE tables


@dataclasses.dataclass(frozen=True)
class LatticeConfig:
    """Candidates, driving limits, safety test and cost of :class:`TrajectoryPlanner`.

    The cost of a plan, averaged over its samples after now (see :func:`score_plans`)::

        cost = w_speed · mean |v_desired − v| / v_desired
             + w_time_gap · mean (1 − time gap / time_gap)₊²        (worst leader at each t)
             + w_ttc · mean (1 − TTC / ttc_threshold)₊²             (worst leader at each t)
             + w_accel · mean over steps (a / comfort_brake)²
             + w_change · ((a₀ − a_committed) / comfort_brake)²
             + w_lane_change · [starts a lane change] + w_keep_right · lanes to its right
             + w_emergency · [emergency plan]
             + w_conflict · (2 − t_conflict / horizon)              (unsafe plans only)

    A *leader* is a vehicle ahead of the ego's plan within ``lane_half_width`` across it; its gap
    is bumper to bumper less the longitudinal margin.
    """

    horizon: float = 4.0
    """[s] how far every candidate is rolled out and checked (≤ the predictions' reach)."""
    accelerations: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    """[m/s²] held accelerations of the comfort candidates (``-comfort_brake`` is added)."""
    comfort_brake: float = 3.5
    """[m/s²] the hardest braking of a comfort plan."""
    emergency_brake: float = 7.0
    """[m/s²] the braking of the emergency plans, weighed only when no comfort plan is safe."""
    desired_speed: float = 30.0
    """[m/s] the speed the progress cost asks for."""
    max_speed: float = 30.0
    """[m/s] no plan accelerates beyond it (speeds stay in [0, max_speed])."""
    latency: float = 0.2
    """[s] every candidate follows the committed plan for this long (decision latency)."""
    lane_tolerance: float = 0.3
    """[m] a lane change is over (and may be followed by another) within this of the centre."""
    lateral_time_constant: float = 0.6
    """[s] of the lateral controller's (critically damped) closed loop."""
    max_heading: float = 0.2
    """[rad] the largest heading relative to the lane the controller commands."""
    steering_limit: float = 0.5
    """[rad] the steering range the planner's ``env_config`` asks highway-env for."""
    base_length_margin: float = 1.0
    """[m] added in front of and behind the ego's footprint."""
    base_width_margin: float = 0.3
    """[m] added to each side of the ego's footprint."""
    rmse_gain: float = 1.0
    """k of the margin rule; 0 gives every predictor the same margins."""
    lateral_rmse_share: float = 0.25
    """the share of the RMSE added to the lateral margin."""
    rmse: tuple[float, ...] | None = None
    """[m] the RMSE at 1, 2, 3, 4 s to use instead of the predictor's recorded one."""
    time_gap: float = 1.5
    """[s] the time gap below which following costs."""
    ttc_threshold: float = 4.0
    """[s] the time to collision below which closing in costs."""
    lane_half_width: float = 2.0
    """[m] a vehicle this close across the ego's heading, ahead, is a leader."""
    w_speed: float = 1.0
    """weight of the speed shortfall (progress)."""
    w_time_gap: float = 1.0
    """weight of the time-gap penalty."""
    w_ttc: float = 1.0
    """weight of the TTC penalty."""
    w_accel: float = 0.05
    """weight of the acceleration magnitude."""
    w_change: float = 0.05
    """weight of the change of acceleration against the committed plan."""
    w_lane_change: float = 0.04
    """cost of starting a lane change."""
    w_keep_right: float = 0.05
    """cost per lane to the ego's right (keep right when it is free)."""
    w_emergency: float = 1.0
    """cost of an emergency plan."""
    w_conflict: float = 10.0
    """cost of a footprint conflict (earlier conflicts cost more, up to twice)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("accelerations", "rmse"):
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"LatticeConfig.{f.name} must be a number; got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"LatticeConfig.{f.name} must be finite and >= 0; got {value!r}")
        for name in (
            "horizon", "comfort_brake", "desired_speed", "max_speed", "lateral_time_constant",
            "max_heading", "steering_limit", "time_gap", "ttc_threshold", "lane_tolerance",
        ):  # fmt: skip
            if getattr(self, name) <= 0:
                raise ValueError(f"LatticeConfig.{name} must be > 0; got {getattr(self, name)!r}")
        if self.emergency_brake <= self.comfort_brake:
            raise ValueError(
                f"LatticeConfig.emergency_brake ({self.emergency_brake}) must exceed "
                f"comfort_brake ({self.comfort_brake})"
            )
        if self.latency >= self.horizon:
            raise ValueError(
                f"LatticeConfig.latency ({self.latency} s) must be shorter than the horizon "
                f"({self.horizon} s)"
            )
        values = tuple(self.accelerations)
        if not values or not all(
            isinstance(a, int | float) and not isinstance(a, bool) and math.isfinite(a)
            for a in values
        ):
            raise ValueError(
                f"LatticeConfig.accelerations must be a non-empty tuple of finite numbers [m/s²]; "
                f"got {self.accelerations!r}"
            )
        if min(values) < -self.comfort_brake:
            raise ValueError(
                f"LatticeConfig.accelerations must not brake harder than comfort_brake "
                f"({self.comfort_brake} m/s²); got {min(values)}"
            )
        if self.rmse is not None and (
            len(self.rmse) != len(_HORIZONS)
            or not all(
                isinstance(r, int | float) and math.isfinite(r) and r >= 0 for r in self.rmse
            )
        ):
            raise ValueError(
                "LatticeConfig.rmse must be None or 4 finite values >= 0 [m] (RMSE at 1, 2, 3, "
                f"4 s); got {self.rmse!r}"
            )

    @property
    def comfort_holds(self) -> tuple[float, ...]:
        """[m/s²] the held accelerations of the comfort candidates, ascending."""
        return tuple(sorted({-float(self.comfort_brake), *map(float, self.accelerations)}))


# ---------------------------------------------------------------------- margins


def predictor_rmse(wrapper: Any) -> tuple[tuple[float, ...], str]:
    """The RMSE [m] at 1, 2, 3, 4 s of the wrapper's predictions, and where it comes from.

    The oracle: 0. A checkpoint: its validation RMSE (``metadata["val"]["rmse"]``). Constant
    velocity, or a predictor that records none: :data:`CV_RMSE`.
    """
    if getattr(wrapper, "oracle", False):
        return (0.0,) * len(_HORIZONS), "oracle"
    predictor = wrapper.predictor
    info = getattr(predictor, "info", None)
    recorded = ((getattr(info, "metadata", None) or {}).get("val") or {}).get("rmse") or {}
    try:
        values = tuple(float(recorded[f"{h:g}s"]) for h in _HORIZONS)
    except (KeyError, TypeError, ValueError):
        values = ()
    if values and all(math.isfinite(v) and v >= 0 for v in values):
        return values, f"{getattr(predictor, 'name', 'checkpoint')} validation RMSE"
    return CV_RMSE, "constant-velocity table"


def _margins(
    config: LatticeConfig, rmse: tuple[float, ...], times: np.ndarray, gain: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(margin_long[K], margin_lat[K])`` [m] at ``times`` [s after the decision]."""
    k = config.rmse_gain if gain is None else float(gain)
    error = np.interp(times, (0.0, *_HORIZONS), (0.0, *rmse))
    return (
        config.base_length_margin + k * error,
        config.base_width_margin + k * config.lateral_rmse_share * error,
    )


# ---------------------------------------------------------------------- lateral control


def lateral_command(
    offset: np.ndarray,
    heading: np.ndarray,
    speed: np.ndarray,
    period: float,
    length: float,
    time_constant: float,
    max_heading: float,
) -> np.ndarray:
    """The heading change [rad] over one policy step that steers towards a lane's centre line.

    highway-env holds a continuous command for the whole policy step, so the controller is
    designed in discrete time: with a steady steering over a step of ``period`` T at mean
    speed v, the heading relative to the lane ψ grows by u and the lateral offset d by
    ``v·T·(ψ + c·u)``, ``c = 1/2 + L/(2·v·T)`` (the bicycle model's slip angle adds the second
    term). ``u = −k_d·d/(v·T) − k_ψ·ψ`` with ``k_d = (1 − p)²``, ``k_ψ = 2 − 2p − k_d·c`` puts
    both closed-loop poles at ``p = exp(−T/time_constant)``: the same critically damped response
    at any policy frequency. The heading it leads to is clipped to ±``max_heading``.

    Args:
        offset: d [m], lateral offset from the target lane's centre line.
        heading: ψ [rad], heading relative to the lane.
        speed: v [m/s], mean speed over the step.
        period: T [s].
        length: L [m], the vehicle's length.
        time_constant: [s] of the closed loop.
        max_heading: [rad].
    """
    v = np.maximum(np.asarray(speed, float), 1.0)
    vt = v * period
    p = math.exp(-period / time_constant)
    c = 0.5 + length / (2.0 * vt)
    k_d = (1.0 - p) ** 2
    k_psi = 2.0 - 2.0 * p - k_d * c
    u = -k_d * np.asarray(offset, float) / vt - k_psi * np.asarray(heading, float)
    target = np.clip(heading + u, -max_heading, max_heading)
    return np.where(np.asarray(speed) < 0.5, 0.0, target - heading)


def _steering(change: np.ndarray, travelled: np.ndarray, length: float, limit: float) -> np.ndarray:
    """Steering [rad] that turns the bicycle model by ``change`` over ``travelled`` metres."""
    sin_beta = np.clip(change * (length / 2.0) / np.maximum(travelled, 1e-3), -0.99, 0.99)
    return np.clip(np.arctan(2.0 * np.tan(np.arcsin(sin_beta))), -limit, limit)


# ---------------------------------------------------------------------- scoring


def _track_headings(others: np.ndarray, valid: np.ndarray, fallback: float) -> np.ndarray:
    """Headings [rad] ``[J, K]`` of world tracks from their displacements (``fallback`` if none)."""
    heading = np.full(valid.shape, float(fallback))
    if others.shape[1] < 2:
        return heading
    step = others[:, 1:] - others[:, :-1]
    ok = valid[:, 1:] & valid[:, :-1] & (np.linalg.norm(step, axis=-1) > 1e-2)
    angle = np.arctan2(step[..., 1], step[..., 0])
    have = np.zeros(valid.shape, bool)
    heading[:, 1:] = np.where(ok, angle, heading[:, 1:])  # backward difference
    have[:, 1:] = ok
    first = ok & ~have[:, :-1]
    heading[:, :-1] = np.where(first, angle, heading[:, :-1])  # forward, where no backward
    return heading


def _track_velocities(others: np.ndarray, valid: np.ndarray, dt: float) -> np.ndarray:
    """Velocities [m/s] ``[J, K, 2]`` of world tracks (0 where a neighbour is invalid)."""
    velocity = np.zeros(others.shape)
    if others.shape[1] < 2:
        return velocity
    step = (others[:, 1:] - others[:, :-1]) / dt
    ok = (valid[:, 1:] & valid[:, :-1])[..., None]
    velocity[:, 1:] = np.where(ok, step, 0.0)
    velocity[:, 0] = velocity[:, 1]
    return velocity


def score_plans(
    plans: np.ndarray,
    times: np.ndarray,
    others: np.ndarray,
    valid: np.ndarray,
    static_cost: np.ndarray,
    margins: tuple[np.ndarray, np.ndarray],
    size: tuple[float, float],
    config: LatticeConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Safety and cost of ego plans against other vehicles' world trajectories.

    The footprints are oriented rectangles (length × width; the other vehicles' headings from
    their displacements); the ego's is inflated by the margins at each time. A plan is *unsafe*
    when its footprint overlaps any vehicle's at a valid sample after now (separating-axis test).

    Args:
        plans: ``[C, K, 4]`` world (x, y [m], heading [rad], speed [m/s]) at ``times``.
        times: ``[K]`` [s] after the decision, ``times[0] == 0``, evenly spaced.
        others: ``[J, K, 2]`` world positions at ``times``.
        valid: ``[J, K]`` the point is known (an invalid one never conflicts nor costs).
        static_cost: ``[C]`` the cost terms that do not depend on the others.
        margins: ``(margin_long[K], margin_lat[K])`` [m].
        size: ``(length, width)`` [m] of every vehicle.
        config: weights and thresholds (:class:`LatticeConfig`).

    Returns:
        ``(safe[C], cost[C], first_conflict[C])`` — the last [s], ``inf`` for a safe plan.
    """
    c = config
    length, width = size
    times = np.asarray(times, float)
    dt = float(times[1] - times[0]) if times.size > 1 else 1.0
    speed = plans[:, 1:, 3]
    progress = np.mean(np.abs(c.desired_speed - speed), axis=1) / c.desired_speed
    cost = np.asarray(static_cost, float) + c.w_speed * progress
    first = np.full(plans.shape[0], np.inf)
    if others.shape[0] == 0:
        return np.ones(plans.shape[0], bool), cost, first
    valid = np.asarray(valid, bool)
    fallback = float(plans[0, 0, 2])
    other_heading = _track_headings(others, valid, fallback)[None, :, 1:]  # [1, J, K-1]
    other_velocity = _track_velocities(others, valid, dt)[None, :, 1:]  # [1, J, K-1, 2]
    ego = plans[:, None, 1:]  # [C, 1, K-1, 4]
    cos, sin = np.cos(ego[..., 2]), np.sin(ego[..., 2])
    rel = others[None, :, 1:] - ego[..., :2]  # [C, J, K-1, 2]
    along = cos * rel[..., 0] + sin * rel[..., 1]
    across = -sin * rel[..., 0] + cos * rel[..., 1]
    m_long, m_lat = (np.asarray(m, float)[1:] for m in margins)
    ex, ey = length / 2.0 + m_long, width / 2.0 + m_lat  # [K-1]
    ox, oy = length / 2.0, width / 2.0
    phi = other_heading - ego[..., 2]
    ac, as_ = np.abs(np.cos(phi)), np.abs(np.sin(phi))
    overlap = (
        (np.abs(along) < ex + ox * ac + oy * as_)
        & (np.abs(across) < ey + ox * as_ + oy * ac)
        & (np.abs(along * np.cos(phi) + across * np.sin(phi)) < ox + ex * ac + ey * as_)
        & (np.abs(-along * np.sin(phi) + across * np.cos(phi)) < oy + ex * as_ + ey * ac)
    )
    conflict = (overlap & valid[None, :, 1:]).any(axis=1)  # [C, K-1]
    hit = conflict.any(axis=1)
    first[hit] = times[1:][np.argmax(conflict[hit], axis=1)]
    # time gap and TTC to the leaders
    leader = (along > 0) & (np.abs(across) < c.lane_half_width) & valid[None, :, 1:]
    gap = np.maximum(along - length - m_long, 0.0)
    ego_speed = np.maximum(ego[..., 3], 1.0)
    time_gap = gap / ego_speed
    gap_penalty = np.clip(1.0 - time_gap / c.time_gap, 0.0, None) ** 2
    other_along = cos * other_velocity[..., 0] + sin * other_velocity[..., 1]
    closing = ego[..., 3] - other_along
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing > 1e-3, gap / np.maximum(closing, 1e-3), np.inf)
    ttc_penalty = np.clip(1.0 - ttc / c.ttc_threshold, 0.0, None) ** 2
    gap_cost = np.mean(np.max(np.where(leader, gap_penalty, 0.0), axis=1), axis=1)
    ttc_cost = np.mean(np.max(np.where(leader, ttc_penalty, 0.0), axis=1), axis=1)
    cost = cost + c.w_time_gap * gap_cost + c.w_ttc * ttc_cost
    horizon = float(times[-1]) if times[-1] > 0 else 1.0
    cost = cost + np.where(hit, c.w_conflict * (2.0 - np.where(hit, first, 0.0) / horizon), 0.0)
    return ~hit, cost, first


# ---------------------------------------------------------------------- the planner


@dataclasses.dataclass(frozen=True)
class _Candidate:
    label: str
    lane: str  # keep / left / right
    target: tuple
    hold: float  # [m/s²]
    emergency: bool


class TrajectoryPlanner(BaseAgent):
    """Lane target × acceleration profile over 4 s, checked against time-indexed predictions.

    See the module docstring for the candidates, the commitment rules and the margin rule, and
    :func:`score_plans` for the safety test and the cost. The choice: the cheapest safe comfort
    plan; if none is safe, the cheapest safe emergency plan; if none is safe either, the cheapest
    plan of all (the conflict cost makes that the one whose first conflict comes latest).

    The plans of every decision are kept for the per-decision audit
    (:mod:`scalenet_sim.evaluation.audit`): :meth:`pop_decisions` and :meth:`rescore`.

    Args:
        predictor: the predictions to ask the wrapper for (``"cv"``, ``"scalenet"``, ``"oracle"``…).
        config: the planner's parameters.
    """

    name = "lattice"

    def __init__(self, predictor: str | None = "scalenet", config: LatticeConfig | None = None):
        super().__init__()
        self.predictor = predictor
        self.name = f"lattice-{predictor}" if predictor else "lattice"
        self.config = config or LatticeConfig()
        if not isinstance(self.config, LatticeConfig):
            raise TypeError(f"config must be a LatticeConfig; got {type(self.config).__name__}")
        c = self.config
        self.env_config = {
            "action": {
                "type": "ContinuousAction",
                "acceleration_range": [-c.emergency_brake, max(max(c.comfort_holds), 1.0)],
                "steering_range": [-c.steering_limit, c.steering_limit],
                "longitudinal": True,
                "lateral": True,
                "dynamical": False,
                "clip": True,
            }
        }
        self.rmse: tuple[float, ...] = CV_RMSE if c.rmse is None else tuple(c.rmse)
        self.rmse_source = "constant-velocity table" if c.rmse is None else "config"
        self._ranges = ((-c.emergency_brake, 1.0), (-c.steering_limit, c.steering_limit))
        self._knots = np.arange(9) * 0.5
        self._decisions: list[Decision] = []
        self._target: tuple | None = None
        self._committed_accel = 0.0
        self.last_choice: dict[str, Any] = {}

    @classmethod
    def from_params(
        cls, predictor: str | None = "scalenet", config: LatticeConfig | None = None, **params: Any
    ) -> TrajectoryPlanner:
        """A planner whose :class:`LatticeConfig` fields ``params`` replace the defaults.

        What a sweep's agent spec passes (``lattice-cv?time_gap=1.0``: the safety–efficiency
        frontier over one parameter).

        Raises:
            ValueError: a parameter that is not a field of :class:`LatticeConfig`.
        """
        if params:
            names = {f.name for f in dataclasses.fields(LatticeConfig)}
            unknown = sorted(set(params) - names)
            if unknown:
                raise ValueError(
                    f"lattice planner: unknown parameter(s) {', '.join(map(repr, unknown))}; "
                    f"the parameters are the fields of LatticeConfig: {', '.join(sorted(names))}"
                )
            for key in ("accelerations", "rmse"):
                if isinstance(params.get(key), list):
                    params[key] = tuple(params[key])
            config = dataclasses.replace(config or LatticeConfig(), **params)
        return cls(predictor=predictor, config=config)

    # ------------------------------------------------------------------ protocol

    def attach(self, env: gym.Env) -> None:
        """Check the action type and its ranges, the predictions' reach; read their RMSE."""
        from envs.wrapper import find_wrapper

        super().attach(env)
        c = self.config
        (a_low, a_high), steering = continuous_action_ranges(env)
        if a_low > -c.emergency_brake + 1e-9 or a_high < max(c.comfort_holds) - 1e-9:
            raise ValueError(
                f"the env's ContinuousAction acceleration_range is [{a_low}, {a_high}] m/s²; "
                f"the planner needs [-{c.emergency_brake}, {max(c.comfort_holds)}] at least "
                "(use agent.env_config)"
            )
        self._ranges = ((a_low, a_high), steering)
        wrapper = find_wrapper(env)
        offsets = np.asarray(wrapper.prediction_times, float)
        if c.horizon > float(offsets[-1]) + 1e-9:
            raise ValueError(
                f"LatticeConfig.horizon is {c.horizon} s but the predictions reach "
                f"{float(offsets[-1])} s"
            )
        self._knots = np.concatenate([[0.0], offsets])
        if c.rmse is None:
            self.rmse, self.rmse_source = predictor_rmse(wrapper)

    def reset(self, seed: int | None = None) -> None:
        """Forget the committed plan and the recorded decisions."""
        self._decisions = []
        self._target = None
        self._committed_accel = 0.0
        self.last_choice = {}

    def pop_decisions(self) -> list[Decision]:
        """The decisions made since the last call (and forget them)."""
        out, self._decisions = self._decisions, []
        return out

    def margins(
        self, times: np.ndarray, gain: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(margin_long[K], margin_lat[K])`` [m] at ``times`` [s after a decision].

        ``gain`` overrides ``config.rmse_gain`` (k) — e.g. 0 to audit with the base margins.
        """
        return _margins(self.config, self.rmse, np.asarray(times, float), gain)

    def rescore(
        self,
        decision: Decision,
        others: np.ndarray,
        valid: np.ndarray,
        rmse_gain: float | None = 0.0,
    ) -> dict[str, PlanScore]:
        """Every plan of ``decision`` scored against world trajectories ``others[J, K, 2]``.

        The same rule as the decision itself (:func:`score_plans`). By default with the *base*
        margins (k = 0): the audit gives it the true futures, which have no prediction error,
        and every predictor's plans must be judged by one rule — margins widened by CV's larger
        error would otherwise count more of CV's plans as truly unsafe. ``rmse_gain=None`` uses
        the planner's own margins (rescoring the predictions then reproduces the decision).
        Invalid points never conflict nor cost.
        """
        times = np.asarray(decision.times, float)
        others = np.asarray(others, float).reshape(-1, times.size, 2)
        valid = np.asarray(valid, bool).reshape(others.shape[:2])
        labels = list(decision.plans)
        plans = np.stack([np.asarray(decision.plans[label], float) for label in labels])
        static = np.array([decision.extra["static_cost"][label] for label in labels], float)
        relative = times - float(decision.time)
        safe, cost, _ = score_plans(
            plans,
            relative,
            others,
            valid,
            static,
            self.margins(relative, rmse_gain),
            decision.extra["size"],
            self.config,
        )
        return {
            label: PlanScore(bool(s), float(v))
            for label, s, v in zip(labels, safe, cost, strict=True)
        }

    # ------------------------------------------------------------------ candidates

    def _candidates(self, base: Any) -> tuple[list[_Candidate], tuple, bool]:
        """The candidates, the current lane target, and whether a lane change is under way."""
        c = self.config
        ego = base.vehicle
        road = base.road
        current = tuple(ego.lane_index)
        target = current if self._target is None else lane_on_segment(road, self._target, current)
        _, offset, _ = lane_local(road, target, np.asarray(ego.position, float)[None])
        changing = abs(float(offset[0])) > c.lane_tolerance
        lanes = {"keep": target} if changing else side_lane_indexes(road, target)
        candidates = []
        for lane, index in lanes.items():
            for hold in c.comfort_holds:
                candidates.append(_Candidate(f"{lane}/{hold:+.1f}", lane, index, hold, False))
            emergency = -float(c.emergency_brake)
            candidates.append(_Candidate(f"{lane}/{emergency:+.1f}", lane, index, emergency, True))
        return candidates, target, changing

    # ------------------------------------------------------------------ roll-out

    def _times(self, base: Any) -> tuple[np.ndarray, int, float]:
        frequency = float(base.config["simulation_frequency"])
        per_step = max(int(frequency // base.config["policy_frequency"]), 1)
        frames = math.ceil(self.config.horizon * frequency - 1e-9)
        return np.arange(frames + 1) / frequency, per_step, 1.0 / frequency

    def rollout(
        self, base: Any, candidates: list[_Candidate], committed_target: tuple
    ) -> tuple[np.ndarray, np.ndarray]:
        """Plans ``[C, K, 4]`` (world x, y, heading, speed) and commands ``[C, S, 2]``.

        The commands (acceleration [m/s²], steering [rad]) of every policy step of the horizon,
        integrated frame by frame exactly as highway-env's kinematic ``Vehicle.step`` does.
        """
        c = self.config
        ego = base.vehicle
        road = base.road
        length, _ = vehicle_size(ego)
        times, per_step, dt = self._times(base)
        period = per_step * dt
        n = len(candidates)
        x = np.full(n, float(ego.position[0]))
        y = np.full(n, float(ego.position[1]))
        heading = np.full(n, float(ego.heading))
        speed = np.full(n, float(ego.speed))
        holds = np.array([k.hold for k in candidates])
        targets = [k.target for k in candidates]
        plans = np.zeros((n, times.size, 4))
        plans[:, 0] = np.stack([x, y, heading, speed], -1)
        steps = math.ceil((times.size - 1) / per_step)
        commands = np.zeros((n, steps, 2))
        frame = 0
        for step in range(steps):
            share = float(np.clip((c.latency - step * period) / period, 0.0, 1.0))
            accel = share * self._committed_accel + (1.0 - share) * holds
            low = -speed / period
            high = np.maximum((c.max_speed - speed) / period, 0.0)
            accel = np.clip(accel, low, high)
            mean_speed = speed + accel * (period - dt) / 2.0
            change = self._heading_change(road, targets, x, y, heading, mean_speed, period, length)
            if share > 0.0:
                kept = self._heading_change(
                    road, [committed_target] * n, x, y, heading, mean_speed, period, length
                )
                change = share * kept + (1.0 - share) * change
            steering = _steering(change, mean_speed * period, length, self._ranges[1][1])
            commands[:, step] = np.stack([accel, steering], -1)
            beta = np.arctan(0.5 * np.tan(steering))
            for _ in range(per_step):
                if frame >= times.size - 1:
                    break
                x = x + speed * np.cos(heading + beta) * dt
                y = y + speed * np.sin(heading + beta) * dt
                heading = heading + speed * np.sin(beta) / (length / 2.0) * dt
                speed = speed + accel * dt
                frame += 1
                plans[:, frame] = np.stack([x, y, heading, speed], -1)
        return plans, commands

    def _heading_change(
        self,
        road: Any,
        targets: list[tuple],
        x: np.ndarray,
        y: np.ndarray,
        heading: np.ndarray,
        speed: np.ndarray,
        period: float,
        length: float,
    ) -> np.ndarray:
        c = self.config
        offset = np.zeros(len(targets))
        relative = np.zeros(len(targets))
        points = np.stack([x, y], -1)
        for target in set(targets):
            rows = np.array([t == target for t in targets])
            _, d, lane_heading = lane_local(road, target, points[rows])
            offset[rows] = d
            relative[rows] = wrap_angle(heading[rows] - lane_heading)
        return lateral_command(
            offset, relative, speed, period, length, c.lateral_time_constant, c.max_heading
        )

    # ------------------------------------------------------------------ others

    def others(
        self, observation: dict, info: dict, times: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World positions ``[J, K, 2]`` of the other vehicles at ``times``, valid, stable ids.

        From the observation (ego frame now, put into the world with its ``ego_pose``): the
        position now, then the predicted positions at the knots, linear between them; slots
        without a prediction move at constant velocity.
        """
        nodes = np.asarray(observation[spec.NODES], float)
        present = np.asarray(observation[spec.NODE_MASK], bool)[1:]
        predicted = np.asarray(observation[spec.PREDICTION_MASK], bool)
        predictions = np.asarray(observation[spec.PREDICTIONS], float)
        slots = np.flatnonzero(present)
        tracks = np.zeros((slots.size, times.size, 2))
        for row, slot in enumerate(slots):
            start = nodes[slot + 1, :2]
            if predicted[slot]:
                points = np.concatenate([start[None], predictions[slot]])
                knots = self._knots[: points.shape[0]]
                tracks[row] = np.stack(
                    [np.interp(times, knots, points[:, k]) for k in range(2)], -1
                )
            else:
                tracks[row] = start[None] + times[:, None] * nodes[slot + 1, None, 2:4]
        world = Pose.of(observation[spec.EGO_POSE]).from_frame(tracks)
        slot_ids = info.get("slot_vehicle_ids")
        if slot_ids is None:
            ids = np.full(slots.size, -1, np.int64)
        else:
            ids = np.asarray(slot_ids, np.int64)[1:][slots]
        return world.reshape(slots.size, times.size, 2), np.ones(world.shape[:2], bool), ids

    # ------------------------------------------------------------------ deciding

    def _static_costs(
        self, base: Any, candidates: list[_Candidate], commands: np.ndarray, target: tuple
    ) -> np.ndarray:
        c = self.config
        lanes = lane_count(base.road, target)
        accel = commands[..., 0]
        comfort = c.w_accel * np.mean((accel / c.comfort_brake) ** 2, axis=1)
        change = c.w_change * ((accel[:, 0] - self._committed_accel) / c.comfort_brake) ** 2
        lane_terms = np.array(
            [
                c.w_lane_change * (k.target != target)
                + c.w_keep_right * (lanes - 1 - int(k.target[2]))
                + c.w_emergency * k.emergency
                for k in candidates
            ],
            float,
        )
        return comfort + change + lane_terms

    def act(self, observation: dict, info: dict) -> tuple[float, float]:
        """Re-plan, commit to the chosen plan, and send its first (acceleration, steering).

        The action is a pair of floats in [-1, 1] (highway-env's normalised ``ContinuousAction``),
        a tuple rather than an array: highway-env's merge reward tests ``action in [0, 2]``, which
        an array makes ambiguous.
        """
        base = self._base()
        ego = base.vehicle
        if not is_kinematic_vehicle(ego):
            raise TypeError(
                f"the lattice planner commands a plain kinematic ego; this env's ego is a "
                f"{type(ego).__name__} (use agent.env_config)"
            )
        c = self.config
        candidates, target, changing = self._candidates(base)
        plans, commands = self.rollout(base, candidates, target)
        times, _, _ = self._times(base)
        others, valid, ids = self.others(observation, info, times)
        static = self._static_costs(base, candidates, commands, target)
        size = vehicle_size(ego)
        safe, cost, first = score_plans(
            plans, times, others, valid, static, self.margins(times), size, c
        )
        emergency = np.array([k.emergency for k in candidates])
        tiers = (safe & ~emergency, safe & emergency, np.ones_like(safe))
        pool = next(tier for tier in tiers if tier.any())
        chosen = int(np.flatnonzero(pool)[np.argmin(cost[pool])])
        pick = candidates[chosen]
        labels = [k.label for k in candidates]
        now = frame_time(base)
        self._decisions.append(
            Decision(
                time=now,
                times=now + times,
                ids=ids,
                plans={label: plans[i] for i, label in enumerate(labels)},
                predicted={
                    label: PlanScore(bool(safe[i]), float(cost[i]))
                    for i, label in enumerate(labels)
                },
                chosen=pick.label,
                extra={
                    "static_cost": {label: float(static[i]) for i, label in enumerate(labels)},
                    "first_conflict": {label: float(first[i]) for i, label in enumerate(labels)},
                    "size": size,
                    "changing_lane": changing,
                    "rmse_source": self.rmse_source,
                },
            )
        )
        self.last_choice = {
            "label": pick.label,
            "safe": bool(safe[chosen]),
            "emergency": pick.emergency,
            "changing_lane": changing,
            "commands": commands[chosen].copy(),
            "plan": plans[chosen].copy(),
            "safe_comfort": bool(tiers[0].any()),
        }
        self._target = pick.target
        self._committed_accel = float(commands[chosen, min(1, commands.shape[1] - 1), 0])
        accel, steering = commands[chosen, 0]
        return self._normalise(float(accel), float(steering))

    def _normalise(self, accel: float, steering: float) -> np.ndarray:
        """highway-env's ``ContinuousAction`` maps [-1, 1] linearly onto its ranges."""
        out = np.zeros(2, dtype=np.float32)
        for i, (value, (low, high)) in enumerate(zip((accel, steering), self._ranges, strict=True)):
            scaled = 2.0 * (value - low) / (high - low) - 1.0 if high > low else 0.0
            out[i] = np.clip(np.float32(scaled), -1.0, 1.0)
        return out
