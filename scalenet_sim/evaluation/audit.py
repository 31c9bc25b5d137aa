"""Per-decision audits: every decision a planning agent made, re-scored against the true futures.

A collision is one bit per episode; a planner makes a decision every policy step. An agent that
can be audited records, at each decision, the candidate plans it weighed and what its own
predictions said of each (:class:`Decision`), and can score any plan against given trajectories of
the other vehicles (:meth:`Auditable.rescore`). Once the true futures are known (4 s later, read
from the wrapper's history), the evaluator re-scores the same candidates against them:

* **false-safe**: the agent's predictions called the chosen plan safe, the truth makes it unsafe;
* **unsafe**: the chosen plan is unsafe under the truth (whatever the predictions said);
* **regret**: the chosen plan's cost under the truth minus the lowest true cost among the
  candidates (0 when the agent chose what it would have chosen knowing the future).

The protocol is duck-typed so that this package never imports ``agents``: an agent is auditable
when it has ``pop_decisions()`` and ``rescore()``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Auditable", "Decision", "DecisionScore", "PlanScore", "audit_decision", "is_auditable"]


@dataclass(frozen=True)
class PlanScore:
    """One plan's verdict: safe (no footprint conflict within the horizon) and its cost."""

    safe: bool
    cost: float


@dataclass
class Decision:
    """One decision as the agent made it.

    Attributes:
        time: simulator time of the decision [s] (``envs.highway.frame_time``).
        times: absolute simulator times [s] ``[K]`` at which the plans are sampled (ascending,
            ``times[0] >= time``).
        ids: the other vehicles' stable ids (as in ``info["slot_vehicle_ids"]``) that the agent
            checked its plans against.
        plans: label → the ego's plan, world frame, ``[K, 4]`` (x, y, heading, speed) at ``times``.
        predicted: label → the agent's own verdict on that plan, from its predictions.
        chosen: the label of the plan the agent committed to.
    """

    time: float
    times: np.ndarray
    ids: np.ndarray
    plans: dict[str, np.ndarray]
    predicted: dict[str, PlanScore]
    chosen: str
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64)
        self.ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        if self.chosen not in self.plans or self.chosen not in self.predicted:
            raise ValueError(
                f"Decision.chosen {self.chosen!r} is not among the plans {sorted(self.plans)}"
            )
        for label, plan in self.plans.items():
            if np.shape(plan) != (self.times.size, 4):
                raise ValueError(
                    f"Decision plan {label!r} has shape {np.shape(plan)}; expected "
                    f"({self.times.size}, 4) — (x, y, heading, speed) at each of the times"
                )


@runtime_checkable
class Auditable(Protocol):
    """What the evaluator needs from an agent to audit its decisions."""

    def pop_decisions(self) -> list[Decision]:
        """The decisions made since the last call (and forget them)."""

    def rescore(
        self, decision: Decision, others: np.ndarray, valid: np.ndarray
    ) -> dict[str, PlanScore]:
        """Every plan of ``decision`` scored against the others' true world positions.

        ``others[J, K, 2]`` at ``decision.times`` (``valid[J, K]``: the vehicle was on the road
        then; an invalid point must not count as a conflict).
        """


def is_auditable(agent: Any) -> bool:
    """Whether the agent records decisions that can be audited."""
    return callable(getattr(agent, "pop_decisions", None)) and callable(
        getattr(agent, "rescore", None)
    )


@dataclass(frozen=True)
class DecisionScore:
    """The audit of one decision."""

    time: float
    predicted_safe: bool
    true_safe: bool
    regret: float

    @property
    def false_safe(self) -> bool:
        """The predictions called the chosen plan safe; the truth makes it unsafe."""
        return self.predicted_safe and not self.true_safe


def audit_decision(decision: Decision, truth: dict[str, PlanScore]) -> DecisionScore:
    """Compare what the agent believed of its choice with what the truth says of every plan."""
    missing = set(decision.plans) - set(truth)
    if missing:
        raise ValueError(f"the truth scores no plan named {sorted(missing)}")
    chosen = truth[decision.chosen]
    costs: Sequence[float] = [s.cost for s in truth.values() if math.isfinite(s.cost)]
    best = min(costs) if costs else math.nan
    regret = chosen.cost - best if math.isfinite(chosen.cost) and costs else math.nan
    return DecisionScore(
        time=float(decision.time),
        predicted_safe=bool(decision.predicted[decision.chosen].safe),
        true_safe=bool(chosen.safe),
        regret=float(max(regret, 0.0)) if math.isfinite(regret) else math.nan,
    )
