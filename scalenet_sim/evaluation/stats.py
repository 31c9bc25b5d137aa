"""Aggregation: means with bootstrap CIs, rates with Wilson CIs, paired differences on common seeds.

Every interval is a 95 % two-sided interval from :mod:`scipy.stats`:

* a mean: ``scipy.stats.bootstrap`` of the sample mean, percentile method, 9999 resamples, with a
  generator seeded from the sweep seed and the group's name (a summary is reproducible);
* a rate (a metric that is 0 or 1 per episode, e.g. ``collided``): the Wilson score interval of
  ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``;
* a paired difference ``B − A`` of two agents in one (env, density) cell: the bootstrap CI of the
  mean of the per-seed differences over the episodes both finished.

NaN values (a metric undefined in an episode, e.g. ``time_to_first_collision`` without a
collision) are left out of that metric's sample; ``n`` says how many remain. With fewer than two
values, or all values equal, the interval collapses to the mean (NaN for none).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "CONFIDENCE",
    "GROUP_KEYS",
    "bootstrap_mean_ci",
    "paired_differences",
    "summarize",
    "wilson_ci",
]

CONFIDENCE = 0.95
N_RESAMPLES = 9999
#: Columns that define one summary group.
GROUP_KEYS = ("env", "agent", "density")


def _rng(seed: int, *labels: Any) -> np.random.Generator:
    text = "|".join([str(int(seed)), *map(str, labels)])
    return np.random.default_rng(int(hashlib.sha256(text.encode()).hexdigest()[:16], 16))


def bootstrap_mean_ci(
    values: Iterable[float], rng: np.random.Generator | int = 0
) -> tuple[float, float, float, int]:
    """Mean of the finite values and its 95 % bootstrap CI.

    Args:
        values: the sample (NaN values are dropped).
        rng: a generator or a seed for the resampling.

    Returns:
        ``(mean, low, high, n)``.
    """
    from scipy import stats

    x = np.asarray(list(values), dtype=float)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return math.nan, math.nan, math.nan, 0
    mean = float(x.mean())
    if n < 2 or np.all(x == x[0]):
        return mean, mean, mean, n
    generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    result = stats.bootstrap(
        (x,),
        np.mean,
        confidence_level=CONFIDENCE,
        n_resamples=N_RESAMPLES,
        method="percentile",
        rng=generator,
    )
    interval = result.confidence_interval
    return mean, float(interval.low), float(interval.high), n


def wilson_ci(successes: int, trials: int) -> tuple[float, float, float]:
    """Proportion ``k/n`` and its 95 % Wilson score interval (``binomtest(...).proportion_ci``)."""
    from scipy import stats

    if trials <= 0:
        return math.nan, math.nan, math.nan
    interval = stats.binomtest(int(successes), int(trials)).proportion_ci(
        confidence_level=CONFIDENCE, method="wilson"
    )
    return successes / trials, float(interval.low), float(interval.high)


def _number(value: Any) -> float:
    if value is None or value == "":
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _ok(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if r.get("status", "ok") == "ok"]


def _ordered(values: Iterable[Any]) -> list[Any]:
    return list(dict.fromkeys(values))


def _density_order(value: str) -> float:
    number = _number(value)
    return -math.inf if math.isnan(number) else number


def summarize(
    rows: Sequence[dict[str, Any]], metrics: dict[str, Any] | None = None, seed: int = 0
) -> list[dict[str, Any]]:
    """One summary row per (env, agent, density, metric) over the finished episodes.

    Args:
        rows: episode rows (``episodes.csv``); failed rows are counted, not averaged.
        metrics: the registry to summarise (default :data:`~scalenet_sim.evaluation.METRICS`);
            metrics that are not columns of ``rows`` are skipped.
        seed: seeds the bootstrap generators.

    Returns:
        Dicts with ``env, agent, density, metric, unit, aggregate, n, mean, ci_low, ci_high,
        finished, failed``: ``n`` values entered the metric, out of ``finished`` episodes
        (``failed`` more failed); the ``mean`` of a rate is the proportion.
    """
    if metrics is None:
        from scalenet_sim.evaluation.metrics import METRICS

        metrics = METRICS
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for row in rows:
        key = tuple(str(row.get(k, "")) for k in GROUP_KEYS)
        groups.setdefault(key, []).append(row)
    columns = set().union(*(r.keys() for r in rows)) if rows else set()
    envs = _ordered(k[0] for k in groups)
    agents = _ordered(k[1] for k in groups)
    order = sorted(
        groups, key=lambda k: (envs.index(k[0]), agents.index(k[1]), _density_order(k[2]))
    )
    out = []
    for key in order:
        members = groups[key]
        # Episode order, whatever order the rows came in: the bootstrap sample is reproducible.
        finished = sorted(_ok(members), key=lambda r: int(float(r.get("episode", 0) or 0)))
        failed = len(members) - len(finished)
        for name, metric in metrics.items():
            if name not in columns or metric.aggregate == "category":
                continue
            values = np.array([_number(r.get(name)) for r in finished])
            if metric.aggregate == "rate":
                values = values[np.isfinite(values)]
                mean, low, high = wilson_ci(int(np.sum(values > 0.5)), int(values.size))
                n = int(values.size)
            else:
                mean, low, high, n = bootstrap_mean_ci(values, _rng(seed, *key, name))
            out.append(
                {
                    "env": key[0],
                    "agent": key[1],
                    "density": key[2],
                    "metric": name,
                    "unit": metric.unit,
                    "aggregate": metric.aggregate,
                    "n": n,
                    "mean": mean,
                    "ci_low": low,
                    "ci_high": high,
                    "finished": len(finished),
                    "failed": failed,
                }
            )
    return out


def paired_differences(
    rows: Sequence[dict[str, Any]],
    metrics: Sequence[str] | None = None,
    pairs: Sequence[tuple[str, str]] | None = None,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Per-seed differences ``B − A`` between agents in each (env, density) cell, with CIs.

    Episodes are matched on their seed (every agent meets the same seeds); only seeds both agents
    finished, with both values finite, enter a metric's difference.

    Args:
        rows: episode rows.
        metrics: metric columns to compare (default: every non-category metric present).
        pairs: ``(A, B)`` agent pairs (default: every pair, A before B in order of appearance).
        seed: seeds the bootstrap generators.

    Returns:
        Dicts with ``env, density, agent_a, agent_b, metric, n, mean_diff, ci_low, ci_high``.
    """
    from scalenet_sim.evaluation.metrics import METRICS

    finished = _ok(rows)
    if metrics is None:
        columns = set().union(*(r.keys() for r in finished)) if finished else set()
        metrics = [m for m, d in METRICS.items() if d.aggregate != "category" and m in columns]
    agents = _ordered(str(r["agent"]) for r in finished)
    if pairs is None:
        pairs = [(a, b) for i, a in enumerate(agents) for b in agents[i + 1 :]]
    by_cell: dict[tuple[str, str], dict[str, dict[str, dict[str, Any]]]] = {}
    for row in finished:
        cell = by_cell.setdefault((str(row["env"]), str(row["density"])), {})
        cell.setdefault(str(row["agent"]), {})[str(row["seed"])] = row
    out = []
    for (env, density), by_agent in sorted(
        by_cell.items(), key=lambda kv: (kv[0][0], _density_order(kv[0][1]))
    ):
        for a, b in pairs:
            if a not in by_agent or b not in by_agent:
                continue
            seeds = sorted(set(by_agent[a]) & set(by_agent[b]), key=int)
            for name in metrics:
                diffs = np.array(
                    [
                        _number(by_agent[b][s].get(name)) - _number(by_agent[a][s].get(name))
                        for s in seeds
                    ]
                )
                mean, low, high, n = bootstrap_mean_ci(diffs, _rng(seed, env, density, a, b, name))
                out.append(
                    {
                        "env": env,
                        "density": density,
                        "agent_a": a,
                        "agent_b": b,
                        "metric": name,
                        "n": n,
                        "mean_diff": mean,
                        "ci_low": low,
                        "ci_high": high,
                    }
                )
    return out
