"""One closed-loop episode, as a worker runs it: :func:`run_episode` (a pure function of the task).

The worker builds the agent by name, the env with the predictor that agent declares (``cv`` when
it declares none) and the agent's ``env_config`` under the cell's config (top-level keys of the
cell replace the agent's whole: highway-env config updates are shallow), resets both with the
task's seed and drives until the env terminates or truncates. Every simulation frame is recorded
through a hook on the road's ``step`` (installed after the wrapper's own), every observation
through ``info``; the predictions given to the agent at time t are scored at t + 4 s against
where each vehicle then was (:class:`envs.history.VehicleHistory` still holds t + 0.5 … t + 4 s).

What comes back is an :class:`EpisodeOutcome` — the row's identifying fields and the
:class:`~scalenet_sim.evaluation.metrics.EpisodeTrace` — and the metrics are computed by the
caller, so metrics registered there count whatever process ran the episode. An exception inside
the episode is caught and returned as a failed outcome with its traceback.

Determinism: before each episode the worker sets torch to one thread, seeds Python's, numpy's and
torch's global generators with the task seed, and restores the class constants of highway-env's
vehicle classes to the values they had before the process built its first env
(highway-env's intersection envs rewrite ``IDMVehicle.DISTANCE_WANTED`` and the comfort
accelerations for the whole process, which would make an episode depend on what its worker ran
before).
"""

from __future__ import annotations

import copy
import importlib
import math
import os
import random
import sys
import tempfile
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from envs.highway import frame_time, restore_vehicle_constants
from scalenet_sim.evaluation.audit import is_auditable
from scalenet_sim.evaluation.config import (
    NAMESPACE,
    EpisodeTask,
    density_key,
    format_agent_spec,
    parse_agent_spec,
)
from scalenet_sim.evaluation.metrics import EpisodeTrace, classify_collision
from scalenet_sim.frames import Pose

__all__ = ["EpisodeOutcome", "failed_outcome", "load_agent", "run_episode", "versions"]

_VERSIONS: dict[str, str] | None = None


@dataclass
class EpisodeOutcome:
    """What a worker returns for one task."""

    task: EpisodeTask
    status: str
    """``ok`` or ``failed``."""
    fields: dict[str, Any] = field(default_factory=dict)
    """Row fields that are not metrics: predictor, traffic actually configured, versions."""
    trace: EpisodeTrace | None = None
    error: str = ""
    """The traceback of a failed episode."""
    wall_s: float = 0.0
    video: bytes | None = None
    """A GIF of the episode (``task.video``)."""


def versions() -> dict[str, str]:
    """Versions of what produced a row (package, highway-env, gymnasium, torch, Python)."""
    global _VERSIONS
    if _VERSIONS is None:
        from importlib import metadata

        from scalenet_sim._version import __version__

        found = {"scalenet_sim_version": __version__}
        for column, dist in (
            ("highway_env_version", "highway-env"),
            ("gymnasium_version", "gymnasium"),
            ("torch_version", "torch"),
        ):
            try:
                found[column] = metadata.version(dist)
            except metadata.PackageNotFoundError:
                found[column] = ""
        found["python_version"] = ".".join(map(str, sys.version_info[:3]))
        _VERSIONS = found
    return dict(_VERSIONS)


def load_agent(spec: str) -> Any:
    """An agent from a spec: a registered name (``agents.load``) or a ``module:attr`` factory.

    The keyword arguments of ``NAME?KEY=VALUE&…`` are passed to its factory
    (:func:`~scalenet_sim.evaluation.config.parse_agent_spec`).

    Raises:
        ValueError: the factory takes no such keyword argument (naming the agent and it).
    """
    name, kwargs = parse_agent_spec(spec)
    if ":" in name:
        module, _, attr = name.partition(":")
        factory = getattr(importlib.import_module(module), attr)
    else:
        import agents

        def factory(**given: Any) -> Any:
            return agents.load(name, **given)

    try:
        return factory(**kwargs)
    except TypeError as error:
        if not kwargs or "argument" not in str(error):
            raise
        unknown = [k for k in kwargs if repr(k) in str(error) or f"'{k}'" in str(error)]
        named = f"parameter {unknown[0]!r}" if unknown else f"parameters {sorted(kwargs)}"
        raise ValueError(
            f"agent {format_agent_spec(name, kwargs)!r}: {name} does not take the {named} ({error})"
        ) from None


# ---------------------------------------------------------------------- process hygiene


def _prepare_process(seed: int) -> None:
    import torch

    torch.set_num_threads(1)
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002  (code we do not own may draw from it)
    torch.manual_seed(seed)
    restore_vehicle_constants()


# ---------------------------------------------------------------------- recording


def _wrapper(env: Any) -> Any:
    from envs.wrapper import find_wrapper

    return find_wrapper(env)


def _collision_kind(road: Any, ego: Any) -> str:
    """The side of the ego that its nearest crashed neighbour is on."""
    from envs.highway import collision_partner

    partner = collision_partner(road, ego)
    if partner is None:  # cannot happen in highway-env: a collision has a partner
        return "unknown"
    dx, dy = Pose.of_vehicle(ego).to_frame(np.asarray(partner.position, float))
    return classify_collision(
        dx, dy, (ego.LENGTH, ego.WIDTH), (partner.LENGTH, getattr(partner, "WIDTH", ego.WIDTH))
    )


def ego_to_world(points_ego: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Positions ``[..., 2]`` in the ego frame of ``pose`` (x, y, heading) → world frame.

    ``Pose.of(pose).from_frame(points_ego)`` (:class:`scalenet_sim.frames.Pose`).
    """
    return Pose.of(pose).from_frame(np.asarray(points_ego, dtype=np.float64))


class _Recorder:
    """Frames, observations and prediction scores of one episode.

    It reads the simulator only through :mod:`envs.highway` (the ego's frames, its leader, the
    collision partner) and the wrapper only through its public truth API
    (:meth:`~envs.wrapper.ScaleNetObservation.truth`): the predictions an observation carries are
    put into the world with the observation's own ``ego_pose``.
    """

    def __init__(self, wrapper: Any) -> None:
        self.wrapper = wrapper
        self.base = wrapper.env.unwrapped
        self.frequency = float(self.base.config["simulation_frequency"])
        self.frames: dict[str, list] = {
            k: []
            for k in ("time", "position", "speed", "lane", "on_road", "crashed", "gap", "closing")
        }
        self.collision_kind = ""
        self.observations: dict[str, list] = {
            "prediction_ms": [],
            "measured_density": [],
            "vehicles_in_range": [],
        }
        self.offsets = wrapper.prediction_times  # [F] s after the observation
        self.pending: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self.errors: list[np.ndarray] = []
        self.crashed: list[np.ndarray] = []  # [P] per scored prediction
        self.made: list[np.ndarray] = []  # [P] the time of the observation that carried it
        self.ids: list[np.ndarray] = []  # [P] the predicted vehicle's id
        self.crash_time: dict[int, float] = {}  # vehicle id → first frame seen crashed [s]
        self.unscored = 0
        self.score = wrapper.history_steps >= len(self.offsets)

    def hook(self) -> None:
        """Record every simulation frame of this episode (after the wrapper's own subscriber)."""
        from envs.highway import frame_time, on_frames

        on_frames(self.base, self.frame)
        self.frame(frame_time(self.base))

    def frame(self, now: float) -> None:
        from envs.highway import leader

        base = self.base
        ego = base.vehicle
        f = self.frames
        was_crashed = bool(f["crashed"][-1]) if f["crashed"] else False
        crashed = was_crashed or bool(ego.crashed)
        if crashed and not was_crashed:
            self.collision_kind = _collision_kind(base.road, ego)
        gap, closing = leader(base.road, ego)
        f["time"].append(now)
        f["position"].append(np.array(ego.position, dtype=np.float64))
        f["speed"].append(float(ego.speed))
        f["lane"].append(tuple(ego.lane_index) if ego.lane_index else None)
        f["on_road"].append(bool(ego.on_road))
        f["crashed"].append(crashed)
        f["gap"].append(gap)
        f["closing"].append(closing)
        if self.score:
            from envs.highway import crashed_vehicle_ids

            # the wrapper's subscriber ran first: every vehicle of this frame has its id
            for vid in crashed_vehicle_ids(base, self.wrapper.history.vehicle_id):
                self.crash_time.setdefault(vid, now)

    def observe(self, observation: dict, info: dict) -> None:
        """Record one observation; queue its predictions; score those now 4 s old."""
        from envs import spec
        from envs.highway import frame_time

        o = self.observations
        o["prediction_ms"].append(float(info.get("prediction_ms", math.nan)))
        o["measured_density"].append(float(info.get("measured_density", math.nan)))
        o["vehicles_in_range"].append(float(info.get("vehicles_in_range", math.nan)))
        now = frame_time(self.base)
        if not self.score:
            return
        mask = np.asarray(observation[spec.PREDICTION_MASK], bool)
        ids = np.asarray(info["slot_vehicle_ids"])[1:][mask]
        pose = Pose.of(observation[spec.EGO_POSE])
        world = pose.from_frame(np.asarray(observation[spec.PREDICTIONS], np.float64)[mask])
        self._score_due(now)
        if ids.size:
            self.pending.append((now, ids, world))

    def _score_due(self, now: float) -> None:
        horizon = float(self.offsets[-1])
        tolerance = 1e-6
        back = float(self.offsets[0]) * np.arange(len(self.offsets) - 1, -1, -1)
        while self.pending and self.pending[0][0] + horizon <= now + tolerance:
            made, ids, world = self.pending.popleft()
            times = (made + horizon) - back  # made + dt … made + F·dt
            if not self.wrapper.truth_retained(float(times[0])):
                self.unscored += len(ids)
                continue
            future, valid = self.wrapper.truth(ids, times)  # [K, F, 2], [K, F]
            seen = valid.all(axis=1)
            self.unscored += int((~seen).sum())
            if seen.any():
                self.errors.append(np.linalg.norm(world[seen] - future[seen], axis=-1))
                end = float(times[-1]) + tolerance
                self.crashed.append(
                    np.array([self.crash_time.get(int(v), math.inf) <= end for v in ids[seen]])
                )
                self.made.append(np.full(int(seen.sum()), made))
                self.ids.append(np.asarray(ids[seen], np.int64))

    def trace(
        self, rewards: list[float], env_step_s: list[float], agent_s: list[float]
    ) -> EpisodeTrace:
        f, o = self.frames, self.observations
        self.unscored += sum(len(ids) for _, ids, _ in self.pending)
        errors = np.concatenate(self.errors) if self.errors else np.zeros((0, len(self.offsets)))
        crashed = np.concatenate(self.crashed) if self.crashed else np.zeros(0, bool)
        return EpisodeTrace(
            frame_dt=1.0 / self.frequency,
            time=np.asarray(f["time"], float),
            position=np.asarray(f["position"], float).reshape(-1, 2),
            speed=np.asarray(f["speed"], float),
            lane=list(f["lane"]),
            on_road=np.asarray(f["on_road"], bool),
            crashed=np.asarray(f["crashed"], bool),
            gap=np.asarray(f["gap"], float),
            closing_speed=np.asarray(f["closing"], float),
            collision_kind=self.collision_kind,
            rewards=np.asarray(rewards, float),
            env_step_s=np.asarray(env_step_s, float),
            agent_s=np.asarray(agent_s, float),
            prediction_ms=np.asarray(o["prediction_ms"], float),
            measured_density=np.asarray(o["measured_density"], float),
            vehicles_in_range=np.asarray(o["vehicles_in_range"], float),
            prediction_errors=errors,
            prediction_dt=float(self.offsets[0]),
            predictions_unscored=int(self.unscored),
            prediction_crashed=crashed.astype(bool),
            prediction_made=np.concatenate(self.made) if self.made else np.zeros(0),
            prediction_ids=np.concatenate(self.ids) if self.ids else np.zeros(0, np.int64),
        )


class _Auditor:
    """The per-decision audit of an auditable agent (:mod:`scalenet_sim.evaluation.audit`).

    After every step the agent's new decisions are queued; one whose last plan time has passed
    is re-scored by the agent against the true positions of the vehicles it checked (the
    wrapper's :meth:`~envs.wrapper.ScaleNetObservation.truth`, as for prediction scoring) and
    audited. Decisions whose truth never comes (the end of the episode) or is no longer retained
    are counted as unaudited.
    """

    def __init__(self, wrapper: Any, agent: Any) -> None:
        self.wrapper = wrapper
        self.agent = agent
        self.pending: list[Any] = []
        self.scores: list[Any] = []
        self.unaudited = 0

    def collect(self, now: float) -> None:
        """Queue the decisions made since the last call; audit those whose truth is known."""
        self.pending.extend(self.agent.pop_decisions())
        tolerance = 1e-6
        waiting = []
        for decision in self.pending:
            times = np.asarray(decision.times, float)
            if times.size and times[-1] > now + tolerance:
                waiting.append(decision)
            elif times.size == 0 or not self.wrapper.truth_retained(float(times[0])):
                self.unaudited += 1
            else:
                self.scores.append(self._audit(decision, times))
        self.pending = waiting

    def _audit(self, decision: Any, times: np.ndarray) -> Any:
        from scalenet_sim.evaluation.audit import audit_decision

        positions, valid = self.wrapper.truth(decision.ids, times)  # [J, K, 2], [J, K]
        return audit_decision(decision, self.agent.rescore(decision, positions, valid))

    def finish(self) -> dict[str, Any]:
        """The trace fields of the audit (the decisions still waiting: unaudited)."""
        self.pending.extend(self.agent.pop_decisions())
        self.unaudited += len(self.pending)
        self.pending = []
        return {
            "auditable": True,
            "audit_predicted_safe": np.array([s.predicted_safe for s in self.scores], bool),
            "audit_true_safe": np.array([s.true_safe for s in self.scores], bool),
            "audit_regret": np.array([s.regret for s in self.scores], float),
            "decisions_unaudited": int(self.unaudited),
        }


# ---------------------------------------------------------------------- the episode


def _gif(frames: list[np.ndarray], fps: int) -> bytes:
    from envs.video import write_clip

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "episode.gif"
        write_clip([f for f in frames if f is not None], path, fps=fps)
        return path.read_bytes()


def _simulate(task: EpisodeTask, fields: dict[str, Any]) -> tuple[EpisodeTrace, bytes | None]:
    import gymnasium as gym

    import scalenet_sim  # noqa: F401  (registers the ids)

    agent = load_agent(task.agent)
    predictor = getattr(agent, "predictor", None) or "cv"
    config = {**copy.deepcopy(getattr(agent, "env_config", None) or {}), **task.config}
    fields["predictor"] = str(predictor)
    env = gym.make(
        f"{NAMESPACE}/{task.env}",
        config=config,
        predictor=predictor,
        max_vehicles=task.max_vehicles,
        radius=task.radius,
        render_mode="rgb_array" if task.video else None,
    )
    try:
        wrapper = _wrapper(env)
        base = env.unwrapped
        agent.attach(env)
        observation, info = env.reset(seed=task.seed)
        # read after the reset: a random-density env draws them there (again on a redraw)
        fields["vehicles_count"] = base.config.get("vehicles_count", "")
        fields["vehicles_density"] = base.config.get("vehicles_density", "")
        fields["policy_frequency"] = base.config.get("policy_frequency", "")
        fields["traffic"] = str(info.get("traffic", "default"))
        fields["warmup_redraws"] = info.get("warmup_redraws", "")
        agent.reset(seed=task.seed)
        recorder = _Recorder(wrapper)
        recorder.hook()
        recorder.observe(observation, info)
        auditor = _Auditor(wrapper, agent) if is_auditable(agent) else None
        frames = [env.render()] if task.video else []
        rewards: list[float] = []
        env_step_s: list[float] = []
        agent_s: list[float] = []
        done = False
        while not done:
            started = time.perf_counter()
            action = agent.act(observation, info)
            acted = time.perf_counter()
            observation, reward, terminated, truncated, info = env.step(action)
            env_step_s.append(time.perf_counter() - acted)
            agent_s.append(acted - started)
            rewards.append(float(reward))
            recorder.observe(observation, info)
            if auditor is not None:
                auditor.collect(frame_time(base))
            if task.video:
                frames.append(env.render())
            done = bool(terminated or truncated)
        trace = recorder.trace(rewards, env_step_s, agent_s)
        if auditor is not None:
            for name, value in auditor.finish().items():
                setattr(trace, name, value)
        video = None
        if task.video:
            video = _gif(frames, fps=2 * max(1, round(float(base.config["policy_frequency"]))))
        return trace, video
    finally:
        env.close()


def _row_fields(task: EpisodeTask) -> dict[str, Any]:
    """The fields of a row known before the episode runs (the rest are filled while it runs)."""
    return {
        "density": density_key(task.density),
        "seed": task.seed,
        "config_hash": task.config_hash,
        "predictor": "",
        "traffic": "",
        "warmup_redraws": "",
        "vehicles_count": "",
        "vehicles_density": "",
        "policy_frequency": "",
        **versions(),
        "host": os.uname().nodename if hasattr(os, "uname") else "",
    }


def failed_outcome(task: EpisodeTask, error: str, wall_s: float = 0.0) -> EpisodeOutcome:
    """The outcome of an episode that did not return one itself (its worker died or hung)."""
    return EpisodeOutcome(
        task=task, status="failed", fields=_row_fields(task), error=error, wall_s=wall_s
    )


def run_episode(task: EpisodeTask) -> EpisodeOutcome:
    """Run one episode; never raises for a failure inside the episode (it is returned).

    An exception, and a ``sys.exit()`` called by the agent or the env, both become a failed
    outcome (the exit code named in ``error``); only ``KeyboardInterrupt`` propagates.

    Args:
        task: what to run (built by :meth:`SweepConfig.tasks`).

    Returns:
        An :class:`EpisodeOutcome` with the trace (``status="ok"``) or the traceback
        (``status="failed"``).
    """
    started = time.perf_counter()
    outcome = EpisodeOutcome(task=task, status="failed", fields=_row_fields(task))
    try:
        _prepare_process(task.seed)
        outcome.trace, outcome.video = _simulate(task, outcome.fields)
        outcome.status = "ok"
    except Exception:
        outcome.error = traceback.format_exc()
    except SystemExit as exit_:
        outcome.error = (
            f"the episode called sys.exit({exit_.code!r}) (the agent or the env tried to end the "
            "process):\n" + traceback.format_exc()
        )
    outcome.wall_s = time.perf_counter() - started
    return outcome
