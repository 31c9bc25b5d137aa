"""The per-decision audit, crashed-vehicle and warm-up handling of prediction scores, near misses.

Two real short highway-env episodes: a fake auditable agent whose predicted and "true" verdicts
are fixed by its decision index (so the audit's counts are known exactly), and an agent that
crashes one NPC on purpose (so the predictions of that vehicle must be left out of the scores).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_evaluation import make_trace

from agents.simple import ConstantAgent
from envs.highway import frame_time
from scalenet_sim.evaluation import EpisodeTask, MetricParams, compute_metrics
from scalenet_sim.evaluation.audit import (
    Decision,
    PlanScore,
    audit_decision,
    is_auditable,
)
from scalenet_sim.evaluation.episode import run_episode

K = 8  # plan knots: +0.5 … +4 s


def _plans() -> dict[str, np.ndarray]:
    return {"keep": np.zeros((K, 4)), "brake": np.zeros((K, 4))}


class FakeAuditable(ConstantAgent):
    """Idles; records one decision per step whose verdicts depend only on its index k.

    Predicted: ``keep`` (always chosen) is safe when k is even. True: ``keep`` is unsafe when k is
    a multiple of 3, and costs 2.0 instead of 1.0 when k is a multiple of 4 (``brake`` costs 1.2),
    so the regret is 0.8 there and 0 elsewhere.
    """

    name = "fake-auditable"

    def reset(self, seed: int | None = None) -> None:
        self.k = 0
        self.decisions: list[Decision] = []
        self.rescored: list[tuple[Decision, np.ndarray, np.ndarray]] = []

    def act(self, observation, info):
        now = frame_time(self._base())
        ids = np.asarray(info["slot_vehicle_ids"])[1:]
        predicted = {"keep": PlanScore(self.k % 2 == 0, 1.0), "brake": PlanScore(True, 1.5)}
        self.decisions.append(
            Decision(
                now,
                now + 0.5 * np.arange(1, K + 1),
                ids[ids >= 0],
                _plans(),
                predicted,
                "keep",
                extra={"k": self.k},
            )
        )
        self.k += 1
        return 1

    def pop_decisions(self) -> list[Decision]:
        out, self.decisions = self.decisions, []
        return out

    def rescore(self, decision, others, valid):
        self.rescored.append((decision, others, valid))
        k = decision.extra["k"]
        return {
            "keep": PlanScore(k % 3 != 0, 2.0 if k % 4 == 0 else 1.0),
            "brake": PlanScore(True, 1.2),
        }


LAST: dict[str, FakeAuditable] = {}


def fake_auditable() -> FakeAuditable:
    """The ``module:attr`` factory the episode runner builds (the instance kept for the test)."""
    LAST["agent"] = FakeAuditable()
    return LAST["agent"]


CRASH_STEP = 2


class CrashesAnNpc(ConstantAgent):
    """Idles, and at its third step sets the crashed flag of the nearest other vehicle."""

    name = "crashes-an-npc"

    def reset(self, seed: int | None = None) -> None:
        self.steps = 0
        self.victim: int | None = None
        self.crash_time = math.nan

    def act(self, observation, info):
        if self.steps == CRASH_STEP:
            base = self._base()
            ego = base.vehicle
            others = [v for v in base.road.vehicles if v is not ego]
            victim = min(others, key=lambda v: float(np.linalg.norm(v.position - ego.position)))
            victim.crashed = True  # highway-env stops a crashed vehicle dead
            slot_ids = np.asarray(info["slot_vehicle_ids"])
            from envs.wrapper import find_wrapper

            self.victim = find_wrapper(self.env).history.vehicle_id(victim)
            assert self.victim in slot_ids
            self.crash_time = frame_time(base)
            LAST["crasher"] = self
        self.steps += 1
        return 1


def _task(agent: str, env: str = "highway-v0", duration: int = 8, **config) -> EpisodeTask:
    return EpisodeTask(
        env=env,
        agent=agent,
        density=None,
        episode=0,
        seed=5,
        config={"vehicles_count": 6, "duration": duration, **config},
    )


# ---------------------------------------------------------------------- unit


def test_audit_decision_false_safe_and_regret() -> None:
    decision = Decision(
        0.0,
        0.5 * np.arange(1, K + 1),
        [3, 4],
        _plans(),
        {"keep": PlanScore(True, 1.0), "brake": PlanScore(True, 3.0)},
        "keep",
    )
    truth = {"keep": PlanScore(False, 5.0), "brake": PlanScore(True, 2.0)}
    score = audit_decision(decision, truth)
    assert score.false_safe and not score.true_safe and score.regret == pytest.approx(3.0)
    truth = {"keep": PlanScore(True, 1.0), "brake": PlanScore(True, 2.0)}
    assert audit_decision(decision, truth).regret == 0.0
    with pytest.raises(ValueError, match="no plan named"):
        audit_decision(decision, {"keep": PlanScore(True, 1.0)})
    with pytest.raises(ValueError, match="not among the plans"):
        Decision(0.0, [0.5], [], {"a": np.zeros((1, 4))}, {"a": PlanScore(True, 0)}, "b")
    assert is_auditable(FakeAuditable()) and not is_auditable(ConstantAgent())


def test_audit_metrics_of_a_trace() -> None:
    trace = make_trace(
        auditable=True,
        audit_predicted_safe=np.array([True, True, False, True]),
        audit_true_safe=np.array([False, True, False, True]),
        audit_regret=np.array([1.0, 0.0, np.nan, 0.5]),
        decisions_unaudited=3,
    )
    values = compute_metrics(trace)
    assert values["decisions_audited"] == 4 and values["decisions_unaudited"] == 3
    assert values["false_safe_rate"] == 0.25  # one false-safe of four audited
    assert values["unsafe_decision_rate"] == 0.5
    assert values["mean_regret"] == pytest.approx(0.5)  # (1 + 0 + 0.5) / 3: the NaN left out
    for name in (
        "decisions_audited",
        "decisions_unaudited",
        "false_safe_rate",
        "unsafe_decision_rate",
        "mean_regret",
    ):
        assert math.isnan(compute_metrics(make_trace())[name]), name  # not auditable: empty


def test_near_misses_are_events_per_km_with_configurable_thresholds() -> None:
    n = 101  # 10 s at 20 m/s: 200 m
    gap = np.full(n, 100.0)
    closing = np.zeros(n)
    gap[10:15] = 20.0  # closing at 20 m/s: TTC 1 s < 1.5 s (one event of 5 frames)
    closing[10:15] = 20.0
    gap[40:43] = 8.0  # time gap 0.4 s < 0.5 s, not closing (a second event)
    gap[60:62] = 12.0  # time gap 0.6 s: only with near_miss_headway 0.7
    trace = make_trace(n, gap=gap, closing_speed=closing)
    values = compute_metrics(trace)
    assert values["near_misses"] == 2
    assert values["near_misses_per_km"] == pytest.approx(2 / 0.2)
    wider = compute_metrics(trace, MetricParams(near_miss_headway=0.7))
    assert wider["near_misses"] == 3
    assert compute_metrics(trace, MetricParams(near_miss_ttc=0.5))["near_misses"] == 1
    # An event already under way at the first frame counts; no leader (NaN gap) never does.
    gap[0:3] = 1.0
    assert compute_metrics(make_trace(n, gap=gap, closing_speed=closing))["near_misses"] == 3
    assert compute_metrics(make_trace(n))["near_misses"] == 0


def test_prediction_scores_leave_crashed_vehicles_out() -> None:
    errors = np.ones((3, 8))
    errors[1] = 9.0  # the crashed vehicle's huge error
    trace = make_trace(prediction_errors=errors, prediction_crashed=np.array([False, True, False]))
    values = compute_metrics(trace)
    assert values["pred_rmse_4s"] == 1.0 and values["pred_ade"] == 1.0
    assert values["pred_count"] == 3
    assert values["pred_scored_targets"] == 2 and values["pred_crashed_targets"] == 1


# ---------------------------------------------------------------------- real episodes


@pytest.mark.slow
def test_fake_auditable_agent_is_audited_exactly() -> None:
    outcome = run_episode(_task("test_audit:fake_auditable"))
    assert outcome.status == "ok", outcome.error
    trace, agent = outcome.trace, LAST["agent"]
    frequency = float(outcome.fields["policy_frequency"])
    steps = trace.steps
    # Decision k is made at t0 + k/f; its last plan time t0 + k/f + 4 s has passed by the end
    # (t0 + steps/f) iff k <= steps - 4 f.
    audited = max(0, steps - round(4 * frequency) + 1)
    values = compute_metrics(trace)
    assert values["decisions_audited"] == audited > 0
    assert values["decisions_unaudited"] == steps - audited
    k = np.arange(audited)
    assert values["false_safe_rate"] == pytest.approx(np.mean((k % 2 == 0) & (k % 3 == 0)))
    assert values["unsafe_decision_rate"] == pytest.approx(np.mean(k % 3 == 0))
    assert values["mean_regret"] == pytest.approx(0.8 * np.mean(k % 4 == 0))
    # rescore was given the true positions [J, K, 2] at the decision's times: the NPCs move on.
    assert len(agent.rescored) == audited
    for decision, others, valid in agent.rescored:
        assert others.shape == (decision.ids.size, K, 2) and valid.shape == (decision.ids.size, K)
        both = valid[:, 1:] & valid[:, :-1]
        assert np.all(np.diff(others[..., 0], axis=1)[both] > 0)
    assert outcome.fields["traffic"] == "default"


@pytest.mark.slow
def test_crashed_npc_is_left_out_and_warm_up_is_not_scored() -> None:
    outcome = run_episode(
        _task("test_audit:CrashesAnNpc", env="highway-interactive-v0", duration=10)
    )
    assert outcome.status == "ok", outcome.error
    trace, crasher = outcome.trace, LAST["crasher"]
    assert outcome.fields["traffic"] == "heterogeneous"
    # The observations start after the env's 5 s warm-up: the first frame, and every scored
    # prediction, is at or after it.
    assert trace.time[0] == pytest.approx(5.0)
    assert trace.prediction_made.min() >= trace.time[0] - 1e-9
    values = compute_metrics(trace)
    assert values["pred_count"] == values["pred_scored_targets"] + values["pred_crashed_targets"]
    horizon = 4.0
    # Every prediction of the victim whose horizon reaches its crash is left out, no other one.
    expected = (trace.prediction_ids == crasher.victim) & (
        trace.prediction_made + horizon >= crasher.crash_time - 1e-6
    )
    assert expected.sum() > 0
    np.testing.assert_array_equal(trace.prediction_crashed, expected)
    assert values["pred_crashed_targets"] == expected.sum()
    assert math.isnan(values["decisions_audited"])  # not auditable
