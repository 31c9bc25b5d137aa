"""Per-episode metrics: what was recorded (:class:`EpisodeTrace`) and the registry that scores it.

An episode is recorded at every *simulation frame* (10 Hz by default: the frames the ego's
dynamics are integrated on), plus one entry per observation (reset and each policy step) and one
per scored prediction. Every metric is a pure function of the trace and the sweep's
:class:`~scalenet_sim.evaluation.config.MetricParams`, registered once under a unique name with
its unit, its group and its exact definition (``METRICS[name].doc``): the table in the README is
generated from the same text.

Conventions used in the definitions:

* *pre-collision frames*: the frames before the ego's first collision (all frames if none). After
  a collision highway-env stops the vehicle dead; the comfort and surrogate-safety metrics are
  taken over the pre-collision frames only.
* *leader*: the vehicle (or object) ahead of the ego on the ego's lane (highway-env's
  ``road.neighbour_vehicles``); *gap* is the bumper-to-bumper distance along the lane and the
  *closing speed* the ego's speed along the lane minus the leader's.
* *TTC*: ``gap / closing speed`` where the closing speed is positive, else undefined; undefined
  and larger values count as ``time_cap`` (10 s by default).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scalenet_sim.evaluation.config import MetricParams

__all__ = [
    "COLLISION_KINDS",
    "METRICS",
    "EpisodeTrace",
    "Metric",
    "classify_collision",
    "compute_metrics",
    "register_metric",
]

#: How the ego's first collision happened (``""``: no collision).
COLLISION_KINDS = ("front", "rear", "side")

#: Horizons [s] at which the prediction RMSE is reported.
RMSE_HORIZONS = (1, 2, 3, 4)


@dataclass
class EpisodeTrace:
    """What one episode recorded. Arrays over frames have length F, over observations S + 1.

    The ego's signals are world-frame; frame 0 is the reset.
    """

    frame_dt: float
    """Seconds between simulation frames."""
    time: np.ndarray
    """``[F]`` frame times [s]."""
    position: np.ndarray
    """``[F, 2]`` ego position [m]."""
    speed: np.ndarray
    """``[F]`` ego speed [m/s] (highway-env's longitudinal speed)."""
    lane: list[tuple[Any, Any, int]]
    """``[F]`` ego lane index (from node, to node, lane id)."""
    on_road: np.ndarray
    """``[F]`` bool: the ego is on a lane of the road."""
    crashed: np.ndarray
    """``[F]`` bool: the ego has collided (stays True)."""
    gap: np.ndarray
    """``[F]`` bumper-to-bumper distance to the leader [m]; NaN without a leader."""
    closing_speed: np.ndarray
    """``[F]`` ego speed minus leader speed along the lane [m/s]; NaN without a leader."""
    collision_kind: str = ""
    """``front`` / ``rear`` / ``side`` (:func:`classify_collision`), ``""`` without collision."""
    rewards: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``[S]`` reward of each policy step."""
    env_step_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``[S]`` wall seconds of each ``env.step`` (simulation + wrapper + predictor)."""
    agent_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``[S]`` wall seconds of each ``agent.act``."""
    prediction_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``[S+1]`` the wrapper's predictor wall time of each observation [ms]."""
    measured_density: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``[S+1]`` the wrapper's measured density of each observation [veh/km/lane]."""
    vehicles_in_range: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``[S+1]`` vehicles within the sensing radius at each observation."""
    prediction_errors: np.ndarray = field(default_factory=lambda: np.zeros((0, 8)))
    """``[P, H]`` displacement error [m] of each prediction with a complete true future at
    +dt … +H·dt (those of vehicles that crashed included: see ``prediction_crashed``)."""
    prediction_dt: float = 0.5
    """Seconds between prediction horizons."""
    predictions_unscored: int = 0
    """Predictions that could not be scored (the vehicle left, or the episode ended first)."""
    prediction_crashed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    """``[P]`` bool: the predicted vehicle's ``crashed`` flag was set at some time up to the end
    of that prediction's horizon (empty: none did)."""
    prediction_made: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``[P]`` the time [s] (simulator clock) of the observation that carried each prediction."""
    prediction_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """``[P]`` the predicted vehicle's stable id (as in ``info["slot_vehicle_ids"]``)."""
    auditable: bool = False
    """The agent recorded its decisions for the per-decision audit
    (:mod:`~scalenet_sim.evaluation.audit`)."""
    audit_predicted_safe: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    """``[D]`` bool, per audited decision: the agent's own predictions called its choice safe."""
    audit_true_safe: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    """``[D]`` bool: the chosen plan is safe against the true futures."""
    audit_regret: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``[D]`` the chosen plan's true cost minus the lowest true cost of the candidates."""
    decisions_unaudited: int = 0
    """Decisions whose true future was not (fully) known: made in the last seconds of the
    episode, or older than the history keeps when they came due."""

    @property
    def steps(self) -> int:
        """Policy steps taken."""
        return len(self.rewards)

    @property
    def first_crash(self) -> int | None:
        """Index of the first frame at which the ego had collided, or None."""
        hits = np.flatnonzero(np.asarray(self.crashed, bool))
        return int(hits[0]) if hits.size else None

    @property
    def pre_collision(self) -> slice:
        """The pre-collision frames."""
        first = self.first_crash
        return slice(0, len(self.time) if first is None else first)

    @property
    def scored_errors(self) -> np.ndarray:
        """``[P', H]`` the rows of ``prediction_errors`` of vehicles that did not crash."""
        errors = np.asarray(self.prediction_errors, float)
        crashed = np.asarray(self.prediction_crashed, bool)
        if crashed.size == 0:
            return errors
        return errors[~crashed]


@dataclass(frozen=True)
class Metric:
    """One registered metric.

    Attributes:
        name: column name in ``episodes.csv``.
        fn: ``fn(trace, params) -> float`` (or ``str`` for a ``category``).
        unit: unit of the value (``1`` for counts and fractions).
        doc: the exact definition.
        group: ``safety``, ``efficiency``, ``comfort``, ``traffic``, ``prediction``,
            ``throughput`` (or a group of your own).
        aggregate: ``mean`` (bootstrap CI of the mean), ``rate`` (a 0/1 value: proportion with a
            Wilson CI) or ``category`` (a label, counted, not averaged).
        deterministic: False for wall-clock measurements, which differ between runs.
    """

    name: str
    fn: Callable[[EpisodeTrace, MetricParams], Any]
    unit: str
    doc: str
    group: str
    aggregate: str = "mean"
    deterministic: bool = True


#: Every metric by name, in registration (= column) order.
METRICS: dict[str, Metric] = {}


def register_metric(
    name: str,
    fn: Callable[[EpisodeTrace, MetricParams], Any],
    unit: str,
    doc: str,
    group: str,
    aggregate: str = "mean",
    deterministic: bool = True,
) -> Metric:
    """Add a metric to :data:`METRICS` (a new column of every sweep run afterwards).

    Metrics are computed in the process that runs the sweep (from the traces the workers send
    back), so one registered before :func:`~scalenet_sim.evaluation.run_sweep` is used with any
    backend.

    Raises:
        ValueError: the name is taken, not a valid column name, or ``aggregate`` is unknown.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"metric names are identifiers (CSV columns); got {name!r}")
    if name in METRICS:
        raise ValueError(f"a metric named {name!r} is registered already")
    if aggregate not in ("mean", "rate", "category"):
        raise ValueError(f"aggregate must be 'mean', 'rate' or 'category'; got {aggregate!r}")
    metric = Metric(name, fn, unit, " ".join(doc.split()), group, aggregate, deterministic)
    METRICS[name] = metric
    return metric


def compute_metrics(trace: EpisodeTrace, params: MetricParams | None = None) -> dict[str, Any]:
    """Every registered metric of one episode, by name."""
    params = params or MetricParams()
    values: dict[str, Any] = {}
    for name, metric in METRICS.items():
        value = metric.fn(trace, params)
        values[name] = value if metric.aggregate == "category" else float(value)
    return values


def classify_collision(
    dx: float, dy: float, ego_size: tuple[float, float], other_size: tuple[float, float]
) -> str:
    """Which side of the ego a collision partner is on.

    Args:
        dx: partner's centre ahead of the ego's centre along the ego's heading [m].
        dy: partner's centre to the ego's left [m].
        ego_size: ego (length, width) [m].
        other_size: partner (length, width) [m].

    Returns:
        ``front`` (the ego ran into something ahead) or ``rear`` (the ego was hit from behind)
        when the offset, in units of the half-sizes added together, is mostly longitudinal
        (``|dx|/L ≥ |dy|/W`` with ``L = (l_ego + l_other)/2``, ``W = (w_ego + w_other)/2``);
        ``side`` otherwise.
    """
    length = (ego_size[0] + other_size[0]) / 2.0
    width = (ego_size[1] + other_size[1]) / 2.0
    if abs(dx) / length >= abs(dy) / width:
        return "front" if dx > 0 else "rear"
    return "side"


# ---------------------------------------------------------------------- helpers


def _ttc(trace: EpisodeTrace, params: MetricParams) -> np.ndarray:
    """``[pre-collision frames]`` TTC [s], capped at ``time_cap`` (also where undefined)."""
    window = trace.pre_collision
    gap = np.asarray(trace.gap, float)[window]
    closing = np.asarray(trace.closing_speed, float)[window]
    ttc = np.full(gap.shape, params.time_cap)
    closing_in = np.isfinite(gap) & np.isfinite(closing) & (closing > 0)
    ttc[closing_in] = np.maximum(gap[closing_in], 0.0) / closing[closing_in]
    return np.minimum(ttc, params.time_cap)


def _acceleration(trace: EpisodeTrace) -> np.ndarray:
    """``[pre-collision frames − 1]`` longitudinal acceleration [m/s²]: Δspeed / Δt."""
    speed = np.asarray(trace.speed, float)[trace.pre_collision]
    return np.diff(speed) / trace.frame_dt


def _distance(trace: EpisodeTrace) -> float:
    position = np.asarray(trace.position, float)
    if len(position) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(position, axis=0), axis=1).sum())


def _lane_changes(trace: EpisodeTrace) -> int:
    lanes = trace.lane[trace.pre_collision]
    return sum(
        1
        for a, b in itertools.pairwise(lanes)
        if a is not None and b is not None and tuple(a[:2]) == tuple(b[:2]) and a[2] != b[2]
    )


def _mean(values: np.ndarray) -> float:
    values = np.asarray(values, float)
    return float(values.mean()) if values.size else math.nan


def _rmse_at(horizon: float) -> Callable[[EpisodeTrace, MetricParams], float]:
    def rmse(trace: EpisodeTrace, params: MetricParams) -> float:
        errors = trace.scored_errors
        index = round(horizon / trace.prediction_dt) - 1
        if errors.shape[0] == 0 or index >= errors.shape[1]:
            return math.nan
        return float(np.sqrt(np.mean(errors[:, index] ** 2)))

    return rmse


# ---------------------------------------------------------------------- safety

register_metric(
    "collided",
    lambda t, p: float(t.first_crash is not None),
    "1",
    "1 if the ego collided with a vehicle or an object during the episode, else 0.",
    "safety",
    aggregate="rate",
)
for _kind, _text in (
    ("front", "the ego ran into a vehicle or object ahead of it"),
    ("rear", "the ego was hit from behind"),
    ("side", "the contact was on the ego's side"),
):
    register_metric(
        f"collision_{_kind}",
        lambda t, p, _k=_kind: float(t.collision_kind == _k),
        "1",
        f"1 if the ego's first collision was '{_kind}' ({_text}; see collision_kind), else 0.",
        "safety",
        aggregate="rate",
    )
register_metric(
    "collision_kind",
    lambda t, p: t.collision_kind,
    "-",
    "front, rear or side: where the nearest crashed vehicle (or object) was at the ego's first "
    "collision. Its centre's offset (dx ahead, dy left) in the ego frame, in units of the summed "
    "half-lengths L and half-widths W: front if |dx|/L ≥ |dy|/W and dx > 0, rear if dx < 0, "
    "else side (unknown if no partner is found). Empty without a collision.",
    "safety",
    aggregate="category",
)
register_metric(
    "time_to_first_collision",
    lambda t, p: (
        float(t.time[t.first_crash] - t.time[0]) if t.first_crash is not None else math.nan
    ),
    "s",
    "Simulated time from the first observation (the reset, or the end of a warm-up) to the "
    "first frame at which the ego had collided; NaN (left out of the mean) without a collision.",
    "safety",
)
register_metric(
    "min_ttc",
    lambda t, p: float(_ttc(t, p).min()) if _ttc(t, p).size else p.time_cap,
    "s",
    "Minimum over the pre-collision frames of the time-to-collision to the leader, gap / closing "
    "speed where the closing speed is positive; frames without a closing leader, and values "
    "above it, count as time_cap (10 s).",
    "safety",
)
register_metric(
    "ttc_below_frac",
    lambda t, p: float(np.mean(_ttc(t, p) < p.ttc_threshold)) if _ttc(t, p).size else 0.0,
    "1",
    "Fraction of the pre-collision frames whose TTC to the leader is below ttc_threshold (3 s).",
    "safety",
)


def _min_headway(trace: EpisodeTrace, params: MetricParams) -> float:
    window = trace.pre_collision
    gap = np.asarray(trace.gap, float)[window]
    speed = np.asarray(trace.speed, float)[window]
    moving = np.isfinite(gap) & (speed > 0.1)
    if not moving.any():
        return params.time_cap
    return float(min(np.min(np.maximum(gap[moving], 0.0) / speed[moving]), params.time_cap))


register_metric(
    "min_headway",
    _min_headway,
    "s",
    "Minimum over the pre-collision frames of the time headway gap / ego speed (frames with a "
    "leader and the ego moving faster than 0.1 m/s), capped at time_cap (10 s), which is also the "
    "value when no such frame exists.",
    "safety",
)
register_metric(
    "offroad_time",
    lambda t, p: float(np.sum(~np.asarray(t.on_road, bool)[1:]) * t.frame_dt),
    "s",
    "Simulated time the ego spent off the road: frames after the reset at which it is on no lane, "
    "times the frame period.",
    "safety",
)


def _near_miss_frames(trace: EpisodeTrace, params: MetricParams) -> np.ndarray:
    """``[pre-collision frames]`` bool: TTC < near_miss_ttc or time gap < near_miss_headway."""
    window = trace.pre_collision
    gap = np.asarray(trace.gap, float)[window]
    closing = np.asarray(trace.closing_speed, float)[window]
    speed = np.asarray(trace.speed, float)[window]
    led = np.isfinite(gap)
    bumper = np.where(led, np.maximum(np.nan_to_num(gap), 0.0), np.inf)
    closing_in = led & np.isfinite(closing) & (closing > 0)
    ttc_low = closing_in & (bumper < params.near_miss_ttc * np.where(closing_in, closing, 0.0))
    headway_low = led & (speed > 0.1) & (bumper < params.near_miss_headway * speed)
    return ttc_low | headway_low


def _near_misses(trace: EpisodeTrace, params: MetricParams) -> int:
    near = _near_miss_frames(trace, params)
    return int(np.sum(near & ~np.concatenate([[False], near[:-1]])))


def _near_misses_per_km(trace: EpisodeTrace, params: MetricParams) -> float:
    position = np.asarray(trace.position, float)[trace.pre_collision]
    distance = (
        float(np.linalg.norm(np.diff(position, axis=0), axis=1).sum()) if len(position) > 1 else 0.0
    )
    if distance < 1.0:
        return math.nan
    return _near_misses(trace, params) / (distance / 1000.0)


register_metric(
    "near_misses",
    lambda t, p: float(_near_misses(t, p)),
    "1",
    "Near-miss events over the pre-collision frames: maximal runs of frames in which the TTC to "
    "the leader is below near_miss_ttc (1.5 s) or the time gap to it (bumper gap / ego speed, "
    "ego faster than 0.1 m/s) is below near_miss_headway (0.5 s); an event counts where its run "
    "starts. A collision is counted by collided, not here.",
    "safety",
)
register_metric(
    "near_misses_per_km",
    _near_misses_per_km,
    "1/km",
    "near_misses per km of the distance driven in the pre-collision frames; NaN below 1 m.",
    "safety",
)

# ---------------------------------------------------------------------- per-decision audit


def _audited(trace: EpisodeTrace) -> int:
    return int(np.size(trace.audit_true_safe))


def _audit_rate(values: np.ndarray, trace: EpisodeTrace) -> float:
    if not trace.auditable or _audited(trace) == 0:
        return math.nan
    return float(np.mean(values))


register_metric(
    "decisions_audited",
    lambda t, p: float(_audited(t)) if t.auditable else math.nan,
    "1",
    "Decisions of an auditable agent (one that records them: scalenet_sim.evaluation.audit) "
    "re-scored against the true futures of the vehicles it checked, read from the recorded "
    "trajectories once its plan's last time had passed. Empty (NaN) for other agents.",
    "audit",
)
register_metric(
    "decisions_unaudited",
    lambda t, p: float(t.decisions_unaudited) if t.auditable else math.nan,
    "1",
    "Decisions that could not be audited: their plans reach past the end of the episode (the "
    "last 4 s), or the truth was no longer retained when they came due. NaN for agents that "
    "are not auditable.",
    "audit",
)
register_metric(
    "false_safe_rate",
    lambda t, p: _audit_rate(
        np.asarray(t.audit_predicted_safe, bool) & ~np.asarray(t.audit_true_safe, bool), t
    ),
    "1",
    "False-safe decisions over all audited decisions: the agent's own predictions called the "
    "chosen plan safe, the true futures make it unsafe. The denominator is every audited "
    "decision (not only those predicted safe), so it does not depend on the agent's own "
    "verdicts and unsafe_decision_rate = false_safe_rate + the rate of knowingly unsafe choices. "
    "NaN without audited decisions.",
    "audit",
)
register_metric(
    "unsafe_decision_rate",
    lambda t, p: _audit_rate(~np.asarray(t.audit_true_safe, bool), t),
    "1",
    "Audited decisions whose chosen plan is unsafe under the true futures (whatever the "
    "predictions said), over all audited decisions; NaN without audited decisions.",
    "audit",
)
register_metric(
    "mean_regret",
    lambda t, p: (
        _mean(np.asarray(t.audit_regret, float)[np.isfinite(t.audit_regret)])
        if t.auditable and _audited(t)
        else math.nan
    ),
    "1",
    "Mean over the audited decisions of the regret: the chosen plan's cost under the true "
    "futures minus the lowest true cost among the candidates (≥ 0; in the agent's cost units). "
    "Decisions without a finite regret are left out; NaN without any.",
    "audit",
)

# ---------------------------------------------------------------------- efficiency

register_metric(
    "distance",
    lambda t, p: _distance(t),
    "m",
    "Path length of the ego: the sum of its frame-to-frame displacements.",
    "efficiency",
)
register_metric(
    "mean_speed",
    lambda t, p: _mean(t.speed),
    "m/s",
    "Mean of the ego's speed over all frames (a time average: frames are equally spaced).",
    "efficiency",
)
register_metric(
    "min_speed",
    lambda t, p: float(np.min(t.speed)),
    "m/s",
    "Minimum of the ego's speed over all frames.",
    "efficiency",
)
register_metric(
    "duration",
    lambda t, p: float(t.time[-1] - t.time[0]),
    "s",
    "Simulated time from the reset to the end of the episode (termination or truncation).",
    "efficiency",
)
register_metric(
    "episode_return",
    lambda t, p: float(np.sum(t.rewards)),
    "1",
    "Sum of the env's rewards over the policy steps (highway-env's reward, as configured).",
    "efficiency",
)
register_metric(
    "steps",
    lambda t, p: float(t.steps),
    "1",
    "Policy steps taken.",
    "efficiency",
)

# ---------------------------------------------------------------------- comfort


def _jerk_rms(trace: EpisodeTrace, params: MetricParams) -> float:
    jerk = np.diff(_acceleration(trace)) / trace.frame_dt
    return float(np.sqrt(np.mean(jerk**2))) if jerk.size else math.nan


def _hard_brakes(trace: EpisodeTrace, params: MetricParams) -> float:
    braking = _acceleration(trace) < params.hard_brake
    starts = braking & ~np.concatenate([[False], braking[:-1]])
    return float(starts.sum())


def _lane_changes_per_km(trace: EpisodeTrace, params: MetricParams) -> float:
    window = trace.pre_collision
    position = np.asarray(trace.position, float)[window]
    distance = (
        float(np.linalg.norm(np.diff(position, axis=0), axis=1).sum()) if len(position) > 1 else 0.0
    )
    if distance < 1.0:
        return math.nan
    return _lane_changes(trace) / (distance / 1000.0)


register_metric(
    "jerk_rms",
    _jerk_rms,
    "m/s³",
    "Root mean square of the longitudinal jerk over the pre-collision frames: acceleration "
    "a_k = (v_{k+1} − v_k)/Δt from the ego's speed, jerk j_k = (a_{k+1} − a_k)/Δt, Δt the frame "
    "period.",
    "comfort",
)
register_metric(
    "hard_brakes",
    _hard_brakes,
    "1",
    "Number of hard-braking events over the pre-collision frames: maximal runs of frames whose "
    "acceleration a_k is below hard_brake (−4 m/s²).",
    "comfort",
)
register_metric(
    "lane_changes_per_km",
    _lane_changes_per_km,
    "1/km",
    "Lane changes (the ego's lane id changing within one road segment between frames) over the "
    "pre-collision frames, per km of the distance driven in them; NaN below 1 m.",
    "comfort",
)

# ---------------------------------------------------------------------- traffic

register_metric(
    "measured_density",
    lambda t, p: _mean(t.measured_density),
    "veh/km/lane",
    "Mean over the observations of the wrapper's measured density: the vehicles within the "
    "sensing radius (ego included) over 2·radius of road and the ego's lane count.",
    "traffic",
)
register_metric(
    "vehicles_in_range",
    lambda t, p: _mean(t.vehicles_in_range),
    "1",
    "Mean over the observations of the number of other vehicles within the sensing radius.",
    "traffic",
)

# ---------------------------------------------------------------------- prediction

for _h in RMSE_HORIZONS:
    register_metric(
        f"pred_rmse_{_h}s",
        _rmse_at(float(_h)),
        "m",
        f"RMSE at +{_h} s of the predictions the agent was given: the square root of the mean "
        "squared distance between each predicted position and where that vehicle then was, over "
        "every (observation, vehicle) whose vehicle stayed recorded for the next 4 s and did not "
        "crash by then (pred_scored_targets); NaN if none. Observations start after the env's "
        "warm-up (warmup_s), so nothing of it is scored.",
        "prediction",
    )
register_metric(
    "pred_ade",
    lambda t, p: _mean(t.scored_errors) if np.size(t.scored_errors) else math.nan,
    "m",
    "Average displacement error: the mean distance over every scored prediction (as for the "
    "RMSE: crashed vehicles left out) and every horizon +0.5 … +4 s.",
    "prediction",
)
register_metric(
    "pred_fde",
    lambda t, p: _mean(t.scored_errors[:, -1]) if np.size(t.scored_errors) else math.nan,
    "m",
    "Final displacement error: the mean distance at +4 s over every scored prediction.",
    "prediction",
)
register_metric(
    "pred_count",
    lambda t, p: float(np.shape(t.prediction_errors)[0]),
    "1",
    "Number of predictions (observation, vehicle) whose vehicle stayed recorded for the next "
    "4 s: pred_scored_targets + pred_crashed_targets.",
    "prediction",
)
register_metric(
    "pred_scored_targets",
    lambda t, p: float(np.shape(t.scored_errors)[0]),
    "1",
    "Number of (observation, vehicle) predictions that entered the RMSE, ADE and FDE: the "
    "vehicle stayed recorded for the next 4 s and did not crash.",
    "prediction",
)
register_metric(
    "pred_crashed_targets",
    lambda t, p: float(np.sum(np.asarray(t.prediction_crashed, bool))),
    "1",
    "Predictions left out of the scores because the predicted vehicle's crashed flag was set "
    "at some time before the end of the prediction's 4 s horizon (a crashed vehicle stops dead: "
    "a different regime).",
    "prediction",
)
register_metric(
    "pred_unscored",
    lambda t, p: float(t.predictions_unscored),
    "1",
    "Predictions given to the agent that could not be scored: the vehicle left the simulation "
    "within 4 s, or the episode ended first.",
    "prediction",
)
register_metric(
    "pred_latency_median",
    lambda t, p: float(np.median(t.prediction_ms)) if np.size(t.prediction_ms) else math.nan,
    "ms",
    "Median over the observations of the predictor's wall time (the wrapper's prediction_ms).",
    "prediction",
    deterministic=False,
)
register_metric(
    "pred_latency_p95",
    lambda t, p: (
        float(np.percentile(t.prediction_ms, 95)) if np.size(t.prediction_ms) else math.nan
    ),
    "ms",
    "95th percentile over the observations of the predictor's wall time.",
    "prediction",
    deterministic=False,
)

# ---------------------------------------------------------------------- throughput

register_metric(
    "env_steps_per_s",
    lambda t, p: float(t.steps / np.sum(t.env_step_s)) if np.sum(t.env_step_s) > 0 else math.nan,
    "1/s",
    "Policy steps per wall second spent in env.step (simulation, history, graph and predictor; "
    "the agent's own time excluded).",
    "throughput",
    deterministic=False,
)
register_metric(
    "agent_ms",
    lambda t, p: float(np.median(t.agent_s) * 1e3) if np.size(t.agent_s) else math.nan,
    "ms",
    "Median wall time of the agent's act() per policy step.",
    "throughput",
    deterministic=False,
)
