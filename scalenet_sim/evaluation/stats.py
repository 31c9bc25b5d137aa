"""Aggregation: means with bootstrap CIs, rates with Wilson CIs, paired differences on common seeds.

Every interval is a 95 % two-sided interval from :mod:`scipy.stats`:

* a mean: ``scipy.stats.bootstrap`` of the sample mean, percentile method, 9999 resamples, with a
  generator seeded from the sweep seed and the group's name (a summary is reproducible);
* a rate (a metric that is 0 or 1 per episode, e.g. ``collided``): the Wilson score interval of
  ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``;
* a paired difference ``B − A`` of two agents in one (env, density) cell: the bootstrap CI of the
  mean of the per-seed differences over the episodes both finished.

Power analysis (per paired difference): the observed standard deviation ``sd`` of the per-seed
differences gives the episodes needed for a 95 % CI half-width ``w`` by the normal approximation,
``n = ⌈(z · sd / w)²⌉`` with ``z = 1.96`` (:func:`episodes_needed`); the target ``w`` is set per
metric (:func:`target_width`), and the measured wall time of both agents' episodes turns ``n``
into core-hours.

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
    "episodes_needed",
    "frontier_areas",
    "frontier_points",
    "paired_differences",
    "summarize",
    "target_width",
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


#: The normal quantile of a two-sided 95 % interval.
Z_95 = 1.959963984540054


def episodes_needed(sd: float, width: float, z: float = Z_95) -> float:
    """Paired episodes for a CI half-width ``width``: ``⌈(z · sd / width)²⌉`` (at least 2).

    NaN when it cannot be estimated: ``sd`` or ``width`` not finite, ``width <= 0``, or
    ``sd == 0`` (no variation observed yet — e.g. no collision in either agent's episodes — says
    nothing about the variance of a rare event).
    """
    if not (math.isfinite(sd) and math.isfinite(width)) or width <= 0 or sd <= 0:
        return math.nan
    return float(max(2, math.ceil((z * sd / width) ** 2 - 1e-9)))


def _is_fraction(name: str, metric: Any) -> bool:
    """A rate (0/1 per episode) or a fraction of decisions or frames (``*_rate``, ``*_frac``)."""
    if metric is None:
        return False
    return metric.aggregate == "rate" or (metric.unit == "1" and name.endswith(("_rate", "_frac")))


def target_width(
    name: str,
    baseline_mean: float,
    width: float = 0.05,
    widths: dict[str, float] | None = None,
    relative: float = 0.1,
) -> float:
    """The target 95 % CI half-width of the paired difference of metric ``name``.

    ``widths[name]`` if given; else ``width`` for rates and fractions (``collided``,
    ``false_safe_rate``, ``ttc_below_frac``, …); else ``relative × |baseline_mean|`` (the
    baseline agent's mean in the cell; NaN when that is 0 or undefined).
    """
    from scalenet_sim.evaluation.metrics import METRICS

    if widths and name in widths:
        return float(widths[name])
    if _is_fraction(name, METRICS.get(name)):
        return float(width)
    scale = abs(float(baseline_mean)) if math.isfinite(baseline_mean) else math.nan
    return relative * scale if scale > 0 else math.nan


def _mean_of(by_seed: dict[str, dict[str, Any]], seeds: Sequence[str], column: str) -> float:
    values = np.array([_number(by_seed[s].get(column)) for s in seeds])
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else math.nan


def paired_differences(
    rows: Sequence[dict[str, Any]],
    metrics: Sequence[str] | None = None,
    pairs: Sequence[tuple[str, str]] | None = None,
    seed: int = 0,
    power: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Per-seed differences ``B − A`` between agents in each (env, density) cell, with CIs.

    Episodes are matched on their seed (every agent meets the same seeds); only seeds both agents
    finished, with both values finite, enter a metric's difference.

    Args:
        rows: episode rows.
        metrics: metric columns to compare (default: every non-category metric present).
        pairs: ``(A, B)`` agent pairs (default: every pair, A before B in order of appearance).
        seed: seeds the bootstrap generators.
        power: the targets of the power analysis, keyword arguments of :func:`target_width`
            (``width``, ``widths``, ``relative``; a sweep's ``power_width``, ``power_widths``,
            ``power_relative``).

    Returns:
        Dicts with ``env, density, agent_a, agent_b, metric, n, mean_diff, ci_low, ci_high``
        and the power analysis: ``sd`` (of the per-seed differences, ``ddof=1``),
        ``half_width`` (of the CI now), ``target_width``, ``n_needed``
        (:func:`episodes_needed`: seeds, each run by both agents), ``wall_s_per_pair`` (the
        mean wall time of A's plus B's episode on a seed) and ``core_hours_needed``
        (``n_needed × wall_s_per_pair / 3600``).
    """
    power = dict(power or {})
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
                finite = np.isfinite(diffs)
                sd = float(np.std(diffs[finite], ddof=1)) if finite.sum() >= 2 else math.nan
                used = [s for s, ok in zip(seeds, finite, strict=True) if ok]
                baseline = _mean_of(by_agent[a], used, name)
                wall = _mean_of(by_agent[a], used, "wall_s") + _mean_of(by_agent[b], used, "wall_s")
                target = target_width(name, baseline, **power)
                needed = episodes_needed(sd, target)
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
                        "sd": sd,
                        "half_width": (high - low) / 2.0 if n else math.nan,
                        "target_width": target,
                        "n_needed": needed,
                        "wall_s_per_pair": wall,
                        "core_hours_needed": needed * wall / 3600.0,
                    }
                )
    return out


# ---------------------------------------------------------------------- frontiers

#: Bootstrap resamples of a frontier area (each resample recomputes every point of two curves).
FRONTIER_RESAMPLES = 1999


def _curve_area(xa: np.ndarray, ya: np.ndarray, xb: np.ndarray, yb: np.ndarray) -> tuple:
    """``(∫ (y_B − y_A) dx, low, high)`` over the x range both curves cover.

    Linear between points, each curve sorted by x; a NaN area where they share no range.
    """
    oa, ob = np.argsort(xa), np.argsort(xb)
    xa, ya, xb, yb = xa[oa], ya[oa], xb[ob], yb[ob]
    low, high = max(xa[0], xb[0]), min(xa[-1], xb[-1])
    if not (np.all(np.isfinite([low, high])) and high > low):
        return math.nan, float(low), float(high)  # the frontiers share no x range
    grid = np.linspace(low, high, 201)
    gap = np.interp(grid, xb, yb) - np.interp(grid, xa, ya)
    return float(np.sum((gap[1:] + gap[:-1]) / 2 * np.diff(grid))), float(low), float(high)


def frontier_points(
    rows: Sequence[dict[str, Any]], x: str = "mean_speed", y: str = "near_misses_per_km"
) -> dict[tuple[str, str, str], dict[str, dict[str, dict[str, float]]]]:
    """Safety–efficiency frontiers: ``(env, density, family) → agent spec → {seed: x, y}``.

    A *family* is an agent name swept over keyword arguments (``lattice-cv?time_gap=1.0``,
    ``lattice-cv?time_gap=1.5``, … are the family ``lattice-cv``); families with fewer than two
    specs are no frontier and left out.
    """
    from scalenet_sim.evaluation.config import parse_agent_spec

    out: dict[tuple[str, str, str], dict[str, dict[str, dict[str, float]]]] = {}
    for row in _ok(rows):
        family, kwargs = parse_agent_spec(str(row["agent"]))
        if not kwargs:
            continue
        key = (str(row["env"]), str(row["density"]), family)
        point = {"x": _number(row.get(x)), "y": _number(row.get(y))}
        out.setdefault(key, {}).setdefault(str(row["agent"]), {})[str(row["seed"])] = point
    return {k: v for k, v in out.items() if len(v) >= 2}


def frontier_areas(
    rows: Sequence[dict[str, Any]],
    x: str = "mean_speed",
    y: str = "near_misses_per_km",
    seed: int = 0,
    resamples: int = FRONTIER_RESAMPLES,
) -> list[dict[str, Any]]:
    """The area between every two families' frontiers in each (env, density) cell, with a CI.

    Each spec of a family is a point (mean ``x``, mean ``y``) over the seeds that every spec of
    both families finished with finite values; the frontier joins a family's points in order of
    ``x``. The area is ``∫ (y_B − y_A) dx`` over the ``x`` range both frontiers cover — with the
    defaults, near misses per km × m/s: negative when B has fewer near misses at the same mean
    speed — and ``mean_gap`` the area over that range's width. Its 95 % CI is a percentile
    bootstrap over seeds (paired: one resample of seeds serves every point of both curves).

    Returns:
        Dicts with ``env, density, family_a, family_b, n, area, ci_low, ci_high, x_low, x_high,
        mean_gap`` (family A before B in order of appearance).
    """
    frontiers = frontier_points(rows, x, y)
    cells: dict[tuple[str, str], list[str]] = {}
    for env, density, family in frontiers:
        cells.setdefault((env, density), []).append(family)
    out = []
    for (env, density), families in cells.items():
        for i, a in enumerate(families):
            for b in families[i + 1 :]:
                specs = {**frontiers[env, density, a], **frontiers[env, density, b]}
                seeds = sorted(
                    set.intersection(
                        *(
                            {s for s, p in by.items() if math.isfinite(p["x"] + p["y"])}
                            for by in specs.values()
                        )
                    ),
                    key=lambda s: int(float(s)),
                )
                n = len(seeds)
                if n == 0:
                    continue
                names_a = list(frontiers[env, density, a])
                names_b = list(frontiers[env, density, b])
                values = {
                    name: np.array([[specs[name][s]["x"], specs[name][s]["y"]] for s in seeds])
                    for name in specs
                }  # [n, 2] per spec

                def area(index: np.ndarray, values=values, names_a=names_a, names_b=names_b):
                    ma = np.array([values[s][index].mean(axis=0) for s in names_a])
                    mb = np.array([values[s][index].mean(axis=0) for s in names_b])
                    return _curve_area(ma[:, 0], ma[:, 1], mb[:, 0], mb[:, 1])

                value, low_x, high_x = area(np.arange(n))
                generator = _rng(seed, env, density, a, b, "frontier")
                draws = np.array(
                    [area(generator.integers(0, n, n))[0] for _ in range(resamples if n > 1 else 0)]
                )
                draws = draws[np.isfinite(draws)]
                if not math.isfinite(value):  # no shared range: no area, so no interval either
                    ci_low = ci_high = math.nan
                elif draws.size >= 2:
                    ci_low, ci_high = np.percentile(draws, [2.5, 97.5])
                else:
                    ci_low = ci_high = value
                width = high_x - low_x
                out.append(
                    {
                        "env": env,
                        "density": density,
                        "family_a": a,
                        "family_b": b,
                        "n": n,
                        "area": value,
                        "ci_low": float(ci_low),
                        "ci_high": float(ci_high),
                        "x_low": low_x,
                        "x_high": high_x,
                        "mean_gap": value / width if math.isfinite(value) else math.nan,
                    }
                )
    return out
