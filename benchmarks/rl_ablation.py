"""The RL ablation across training seeds (issue 16): what the representation and predictions add.

Reads a sweep of the ablation's agents (``study-rl``: every training seed of every agent on the
same seeded episodes) and reports each agent kind (``dqn-kinematics``, ``dqn-graph``,
``dqn-pred``, …) across its **training seeds**: for each seed the rate over its episodes, then
the mean over seeds with a Student-t 95 % CI over seeds (n − 1 degrees of freedom). A training
seed is the unit: a CI over the episodes of one seed would say how well that one network is
measured, not how reliably training produces it.

Comparisons (``other − base``): the difference of the seed means with a Welch 95 % CI, and
whether the two agents' seed CIs overlap (the issue's criterion). Beside them, for reference,
the episode-paired difference of the kind means (every agent met the same traffic on episode k;
bootstrap over episodes): it is narrower, and says only whether *these* networks differ.

The learning curves (``curve.csv`` of each shipped agent: evaluation return and collision rate
against steps) are drawn per kind, every seed and their mean (``curves.png``); each seed's
collision rate against its mean speed per density, the trade-off each run settled on
(``speed_risk.png``).

    python benchmarks/rl_ablation.py benchmarks/results/study/rl --out benchmarks/results/rl

One variant's 2–4 training seeds leave a t-interval with 1–3 degrees of freedom; the pooled
table (:func:`pooled`) asks the same question across the recipes: each recipe's pair of final
models at one training seed is a pair, and the pairs' differences are summarised over the pairs,
over the recipes and by their signs.

How many seeds a next recipe needs (:func:`sizing`): each kind's seed spread is split into the
part its evaluation episodes give (the seed × episode residual) and the part between the networks
(:func:`spread_components`),
and the seeds that the goal's test needs for 80 % power are found by simulation for a given
effect at 50 and at 200 evaluation episodes per density (:func:`seeds_needed`).

Episodes that began with the ego already crashed (a collision at 0.0 s, before any decision:
warm-ups that crashed the ego in sweeps run before ``warmup_redraws``, alike for every agent;
the same env, density, episode and seed) are left out for every agent (``dropped_episodes``
lists them; ``--keep-warmup-crashes`` keeps them), so that every agent is scored on the same
episodes whichever sweep its rows came from.

Several sweep folders may be given (the 5·10⁴-step agents' ``study-rl50k`` beside
``study-rl``): comparisons are made within each variant (:data:`VARIANTS`: the budget, the
discount, the collision cost), and each kind against itself one step on (``dqn-pred`` →
``dqn-pred-50k`` → ``dqn-pred-50k-g95`` or ``dqn-pred-50k-c12``).
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from collections.abc import Iterable, Iterator
from itertools import product
from pathlib import Path

import numpy as np
from scipy import stats as sps

from agents.rl import CURVE_FILE, read_curve
from agents.rl_config import SHIPPED_AGENTS, training_seed_of
from scalenet_sim.evaluation.stats import bootstrap_mean_ci
from scalenet_sim.evaluation.store import read_episodes

METRICS = ("collided", "near_misses_per_km", "mean_speed", "min_ttc", "episode_return")
#: How the agents crash and drive (:func:`markdown`'s anatomy table): the collision rate split by
#: where the ego was hit (front: into the vehicle ahead; its rear and side are the others), the
#: minimum time headway before any collision, and lane changes per km.
ANATOMY = (
    "collision_front",
    "collision_side",
    "collision_rear",
    "min_headway",
    "lane_changes_per_km",
)
#: (base, other): other − base. graph vs kinematics: the representation; pred vs graph: the
#: predictions; oracle and cv predictions against scalenet's; oracle vs graph: what true futures
#: would add.
COMPARISONS = (
    ("dqn-kinematics", "dqn-graph"),
    ("dqn-graph", "dqn-pred"),
    ("dqn-kinematics", "dqn-pred"),
    ("dqn-pred-cv", "dqn-pred"),
    ("dqn-pred", "dqn-pred-oracle"),
    ("dqn-graph", "dqn-pred-oracle"),
    ("ppo-kinematics", "ppo-graph"),
    ("ppo-graph", "ppo-pred"),
    ("ppo-kinematics", "ppo-pred"),
)
#: The variants' name suffixes (agents.rl_config.RL_AGENTS): "" the 2·10⁴-step agents, "-50k"
#: the 5·10⁴-step ones, "-50k-g95" those at discount γ 0.95 instead of 0.8, "-50k-c12" those
#: trained with an extra −12 on the crash step (agents.rl_config.COLLISION_PENALTY), "-50k-st"
#: those of the stabilised learner (agents.rl_config.STABLE_LEARNER: Double DQN, a Polyak target,
#: a decaying learning rate; the final model), "-50k-stv" the same runs' snapshot chosen on
#: validation episodes, "-50k-g95v" likewise for the γ 0.95 runs, "-50k-g95r10" the γ 0.95 recipe
#: with the training reward's speed term paid from 10 m/s (agents.rl_config.SPEED_BAND),
#: "-50k-g95rv" the γ 0.95 graph kinds with the closing speed in their extractor's input,
#: "-50k-g95rl" those with the vehicle ahead in the ego's lane in its read-out too, "-50k-g95n"
#: the γ 0.95 graph kinds through Kinematics' field of view and read-out (the graph's nearest
#: vehicles ahead at fixed rows; agents.rl_config.NEAREST_AHEAD), "-50k-g95nk" the same rows with
#: Kinematics' own numbers (``nearest_ahead_scaling`` "kinematics": one seed, a diagnostic),
#: "-50k-g95nk200" those rows out to Kinematics' 200 m reach (``graph_radius``: one seed);
#: "-100k-g95" the PPO ablation (10⁵ steps, γ 0.95: agents.rl_config.PPO_BUDGET). Every
#: comparison is made within a variant; across variants, each kind against itself changed one
#: step (:data:`VARIANT_STEPS`).
VARIANTS = (
    "",
    "-50k",
    "-50k-g95",
    "-50k-c12",
    "-50k-st",
    "-50k-stv",
    "-50k-g95v",
    "-50k-g95r10",
    "-50k-g95rv",
    "-50k-g95rl",
    "-50k-g95n",
    "-50k-g95nk",
    "-50k-g95nk200",
    "-100k-g95",
)
#: (from, to): trained longer; then at a longer discount horizon, with a collision cost, or with
#: the stabilised learner; then its validated snapshot instead of its final model (and the two
#: together, against the plain recipe's final model); the γ 0.95 recipe with the speed band or
#: the closing speed, or through the nearest rows ahead; those rows with Kinematics' numbers; the
#: closing-speed recipe with the leader read-out.
VARIANT_STEPS = (
    ("", "-50k"),
    ("-50k", "-50k-g95"),
    ("-50k", "-50k-c12"),
    ("-50k", "-50k-st"),
    ("-50k-st", "-50k-stv"),
    ("-50k", "-50k-stv"),
    ("-50k-g95", "-50k-g95v"),
    ("-50k-g95", "-50k-g95r10"),
    ("-50k-g95", "-50k-g95rv"),
    ("-50k-g95rv", "-50k-g95rl"),
    ("-50k-g95", "-50k-g95n"),
    ("-50k-g95n", "-50k-g95nk"),
    ("-50k-g95nk", "-50k-g95nk200"),
)
#: (base, other) across variants and kinds at once, where the question needs it: the goal's
#: "beats dqn-kinematics" for the agents of a variant without a kinematics agent of its own,
#: against the kinematics agent of the plain 5·10⁴-step recipe, and for the γ 0.95 variants also
#: against the γ 0.95 kinematics agent (each used only while that variant has none).
CROSS_VARIANT = (
    ("dqn-kinematics-50k", "dqn-pred-50k-g95"),
    ("dqn-kinematics-50k", "dqn-graph-50k-g95"),
    ("dqn-kinematics-50k", "dqn-pred-50k-c12"),
    ("dqn-kinematics-50k", "dqn-graph-50k-c12"),
    ("dqn-kinematics-50k", "dqn-pred-50k-st"),
    ("dqn-kinematics-50k", "dqn-graph-50k-st"),
    ("dqn-kinematics-50k", "dqn-pred-50k-stv"),
    ("dqn-kinematics-50k", "dqn-graph-50k-stv"),
    ("dqn-kinematics-50k", "dqn-pred-50k-g95v"),
    ("dqn-kinematics-50k", "dqn-graph-50k-g95v"),
    ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95v"),
    ("dqn-kinematics-50k-g95", "dqn-graph-50k-g95v"),
    ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95r10"),
    ("dqn-kinematics-50k-g95", "dqn-graph-50k-g95r10"),
    ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95rv"),
    ("dqn-kinematics-50k-g95", "dqn-graph-50k-g95rv"),
    ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95rl"),
    ("dqn-kinematics-50k-g95", "dqn-graph-50k-g95rl"),
    ("dqn-kinematics-50k-g95", "dqn-pred-oracle-50k-g95rv"),
    ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95n"),
    ("dqn-kinematics-50k-g95", "dqn-graph-50k-g95n"),
    ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95nk"),
    ("dqn-kinematics-50k-g95", "dqn-graph-50k-g95nk"),
    ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95nk200"),
    ("dqn-kinematics-50k-g95", "dqn-graph-50k-g95nk200"),
    # the learner: each PPO kind against its DQN twin at the same discount, on the same episodes
    ("dqn-kinematics-50k-g95", "ppo-kinematics-100k-g95"),
    ("dqn-graph-50k-g95", "ppo-graph-100k-g95"),
    ("dqn-pred-50k-g95", "ppo-pred-100k-g95"),
)

#: The recipes :func:`pooled` pools: every 5·10⁴-step recipe whose agents are independent
#: training runs, each its final model. Left out: the validated selections (``-50k-stv``,
#: ``-50k-g95v`` re-use the runs of ``-50k-st`` and ``-50k-g95``: counting both would count one
#: run twice) and the 2·10⁴-step agents (under the issue's 5·10⁴-step budget). Fixed before the
#: third training seeds of ``-50k-g95rv`` and ``-50k-g95rl`` were swept; ``-50k-g95n`` (the same
#: definition) added before its first run, as ``-50k-g95nk`` before its own. ``-50k-g95nk200``
#: (the reach diagnostic, its graph kind only) is not pooled: fixed before its run.
POOLED_RECIPES = (
    "-50k",
    "-50k-c12",
    "-50k-st",
    "-50k-g95",
    "-50k-g95r10",
    "-50k-g95rv",
    "-50k-g95rl",
    "-50k-g95n",
    "-50k-g95nk",
)
#: (base, other) pooled across :data:`POOLED_RECIPES`, each pair within one recipe: what
#: predictions add to the graph, and the goal's "beats dqn-kinematics" (where a recipe has a
#: kinematics agent of its own).
POOLED_COMPARISONS = (("dqn-graph", "dqn-pred"), ("dqn-kinematics", "dqn-pred"))


def split_variant(kind: str) -> tuple[str, str]:
    """``(base kind, variant suffix)``: ``dqn-pred-50k-g95`` → (``dqn-pred``, ``-50k-g95``)."""
    for suffix in sorted(VARIANTS, key=len, reverse=True):
        if suffix and kind.endswith(suffix):
            return kind.removesuffix(suffix), suffix
    return kind, ""


def comparisons(kinds: set[str] | list[str]) -> list[tuple[str, str]]:
    """The ``(base, other)`` pairs among ``kinds``.

    :data:`COMPARISONS` within each variant, then each kind against itself one
    :data:`VARIANT_STEPS` step on (trained longer; a longer discount horizon; the collision
    cost), then the :data:`CROSS_VARIANT` pairs whose kind of the same variant is missing.
    """
    kinds = set(kinds)
    pairs = [
        (base + suffix, other + suffix)
        for suffix in VARIANTS
        for base, other in COMPARISONS
        if base + suffix in kinds and other + suffix in kinds
    ]
    bases = sorted({split_variant(kind)[0] for kind in kinds})
    pairs += [
        (kind + before, kind + after)
        for before, after in VARIANT_STEPS
        for kind in bases
        if kind + before in kinds and kind + after in kinds
    ]
    pairs += [
        (base, other)
        for base, other in CROSS_VARIANT
        if base in kinds
        and other in kinds
        and split_variant(base)[0] + split_variant(other)[1] not in kinds
    ]
    return pairs


def _finite(values: list[float]) -> list[float]:
    return [v for v in values if math.isfinite(v)]


#: The range of each bounded metric: a t-interval of a rate is clipped to it, that of a
#: difference of rates to its span (with 2–3 seeds the raw half-width can exceed the range).
BOUNDS = {
    "collided": (0.0, 1.0),
    "collision_front": (0.0, 1.0),
    "collision_side": (0.0, 1.0),
    "collision_rear": (0.0, 1.0),
}


def _clip(entry: dict, low: float, high: float) -> dict:
    for key, limit, pick in (("ci_low", low, max), ("ci_high", high, min)):
        if math.isfinite(entry[key]):
            entry[key] = float(pick(entry[key], limit))
    return entry


def seed_ci(values: list[float], bounds: tuple[float, float] | None = None) -> dict:
    """Mean of per-seed values and its Student-t 95 % CI over seeds (NaN interval below 2).

    ``bounds``: the metric's range, to which the interval is clipped.
    """
    if bounds is not None:
        return _clip(seed_ci(values), *bounds)
    values = _finite(values)
    n = len(values)
    if n == 0:
        return {
            "n_seeds": 0,
            "mean": math.nan,
            "sd": math.nan,
            "ci_low": math.nan,
            "ci_high": math.nan,
        }
    mean = float(np.mean(values))
    if n < 2:
        return {"n_seeds": 1, "mean": mean, "sd": math.nan, "ci_low": math.nan, "ci_high": math.nan}
    sd = float(np.std(values, ddof=1))
    half = float(sps.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)
    return {"n_seeds": n, "mean": mean, "sd": sd, "ci_low": mean - half, "ci_high": mean + half}


def welch_ci(
    base: list[float], other: list[float], bounds: tuple[float, float] | None = None
) -> dict:
    """``mean(other) − mean(base)`` over seeds, with a Welch 95 % CI (NaN below 2 seeds each).

    ``bounds``: the metric's range; the interval is clipped to the differences it allows.
    """
    if bounds is not None:
        low, high = bounds
        return _clip(welch_ci(base, other), low - high, high - low)
    a, b = np.asarray(_finite(base)), np.asarray(_finite(other))
    if len(a) == 0 or len(b) == 0:
        return {"diff": math.nan, "ci_low": math.nan, "ci_high": math.nan, "df": math.nan}
    diff = float(b.mean() - a.mean())
    if len(a) < 2 or len(b) < 2:
        return {"diff": diff, "ci_low": math.nan, "ci_high": math.nan, "df": math.nan}
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se = math.sqrt(va + vb)
    if se == 0:
        return {"diff": diff, "ci_low": diff, "ci_high": diff, "df": math.inf}
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = float(sps.t.ppf(0.975, df)) * se
    return {"diff": diff, "ci_low": diff - half, "ci_high": diff + half, "df": float(df)}


def paired_seed_ci(base: dict, other: dict, bounds: tuple[float, float] | None = None) -> dict:
    """``other − base`` paired by training seed, with a Student-t 95 % CI over the seeds.

    The mean of the per-seed differences over the seeds both have (NaN interval below 2).

    ``base`` and ``other`` map a training seed to a value. Meant for one kind one variant step
    on (:data:`VARIANT_STEPS`), where seed k of both is the same training run (a validated
    snapshot against the run's final model) or a run started from the same seed; pairing removes
    the between-seed spread that an unpaired (Welch) interval carries.
    """
    shared = sorted(
        s for s in set(base) & set(other) if math.isfinite(base[s]) and math.isfinite(other[s])
    )
    entry = seed_ci([other[s] - base[s] for s in shared])
    entry = {
        "n_seeds": entry["n_seeds"],
        "diff": entry["mean"],
        "sd": entry["sd"],
        "ci_low": entry["ci_low"],
        "ci_high": entry["ci_high"],
        "seeds": [int(s) for s in shared],
    }
    if bounds is not None:
        low, high = bounds
        entry = _clip(entry, low - high, high - low)
    return entry


def _seeded_rows(rows: list[dict]) -> Iterator[tuple[str, int, dict]]:
    """``(kind, training seed, row)`` of every finished row of an ablation agent."""
    for row in rows:
        if row["status"] != "ok":
            continue
        kind, seed = training_seed_of(row["agent"])
        if seed is not None:
            yield kind, seed, row


def per_seed(rows: list[dict]) -> dict:
    """``{(kind, env, density): {seed: {metric: mean over the seed's episodes, "n": count}}}``."""
    cells: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for kind, seed, row in _seeded_rows(rows):
        for metric in METRICS + ANATOMY:
            cells[(kind, row["env"], row["density"])][seed][metric].append(_number(row.get(metric)))
    return {
        key: {
            seed: {
                **{
                    m: float(np.mean(_finite(v))) if _finite(v) else math.nan
                    for m, v in metrics.items()
                },
                "n": len(metrics["collided"]),
            }
            for seed, metrics in seeds.items()
        }
        for key, seeds in cells.items()
    }


def episode_paired(
    rows: list[dict], base: str, other: str, env: str, density: str, metric: str
) -> dict:
    """Episode-paired difference of the kind means (every seed's episode k averaged), bootstrap."""
    by: dict = defaultdict(lambda: defaultdict(list))
    for row in rows:
        if row["status"] != "ok" or row["env"] != env or row["density"] != density:
            continue
        kind, seed = training_seed_of(row["agent"])
        if seed is not None and kind in (base, other) and math.isfinite(float(row[metric])):
            by[row["episode"]][kind].append(float(row[metric]))
    differences = [
        float(np.mean(k[other]) - np.mean(k[base])) for k in by.values() if k[base] and k[other]
    ]
    mean, low, high, n = bootstrap_mean_ci(differences, rng=0)
    return {"n_episodes": n, "diff": mean, "ci_low": low, "ci_high": high}


def _number(value: object) -> float:
    """A row's value as a float; NaN for an empty or missing one (a cut row's tail)."""
    if value is None or value == "":
        return math.nan
    return float(value)  # type: ignore[arg-type]


def _scene(row: dict) -> tuple[str, str, str, str]:
    """What makes two rows the same traffic: env, density, episode and its reset seed."""
    return row["env"], row["density"], row["episode"], str(row.get("seed", ""))


def crashed_at_start(rows: list[dict]) -> set[tuple[str, str, str, str]]:
    """:func:`_scene` of every episode some agent began already crashed (a collision at 0.0 s).

    Rows without ``time_to_first_collision`` (sweeps older than it) are never counted.
    """
    return {
        _scene(row)
        for row in rows
        if row["status"] == "ok"
        and _number(row.get("collided")) > 0
        and _number(row.get("time_to_first_collision")) == 0.0
    }


def ablation(rows: list[dict], drop_crashed_at_start: bool = True) -> dict:
    """Every kind per cell across seeds, and every comparison of :data:`comparisons` present.

    Args:
        rows: episode rows of one or more sweeps of the ablation.
        drop_crashed_at_start: leave out, for every agent, each episode that some agent began
            crashed (:func:`crashed_at_start`); ``result["dropped_episodes"]`` lists them.
    """
    dropped = crashed_at_start(rows) if drop_crashed_at_start else set()
    rows = [r for r in rows if _scene(r) not in dropped]
    seeds = per_seed(rows)
    kinds = sorted({kind for kind, _, _ in seeds})
    cells = sorted({(env, density) for _, env, density in seeds}, key=lambda c: (c[0], float(c[1])))
    result: dict = {
        "unit": "training seed",
        "metrics": list(METRICS),
        "dropped_episodes": [
            {"env": e, "density": d, "episode": int(k), "seed": seed}
            for e, d, k, seed in sorted(dropped, key=lambda c: (c[0], float(c[1]), int(c[2])))
        ],
        "cells": [],
        # over the episodes kept, every agent's
        "collision_timing": collision_timing(rows),
    }
    for env, density in cells:
        cell: dict = {"env": env, "density": density, "kinds": {}, "comparisons": []}
        for kind in kinds:
            by_seed = seeds.get((kind, env, density))
            if not by_seed:
                continue
            cell["kinds"][kind] = {
                "seeds": {str(s): v for s, v in sorted(by_seed.items())},
                **{
                    m: seed_ci([v[m] for v in by_seed.values()], BOUNDS.get(m))
                    for m in METRICS + ANATOMY
                },
            }
        for base, other in comparisons(cell["kinds"]):
            entry: dict = {"base": base, "other": other}
            for metric in ("collided", "near_misses_per_km", "mean_speed"):
                a = [v[metric] for v in seeds[(base, env, density)].values()]
                b = [v[metric] for v in seeds[(other, env, density)].values()]
                ca, cb = cell["kinds"][base][metric], cell["kinds"][other][metric]
                overlap = not (ca["ci_high"] < cb["ci_low"] or cb["ci_high"] < ca["ci_low"])
                both = math.isfinite(ca["ci_low"]) and math.isfinite(cb["ci_low"])
                entry[metric] = {
                    "seeds": welch_ci(a, b, BOUNDS.get(metric)),
                    # undefined where either kind has a single seed
                    "seed_cis_overlap": bool(overlap) if both else None,
                    "episodes_paired": episode_paired(rows, base, other, env, density, metric),
                }
                if split_variant(base)[0] == split_variant(other)[0]:
                    # the same kind one variant step on: seed k of both is one training seed
                    entry[metric]["seeds_paired"] = paired_seed_ci(
                        {s: v[metric] for s, v in seeds[(base, env, density)].items()},
                        {s: v[metric] for s, v in seeds[(other, env, density)].items()},
                        BOUNDS.get(metric),
                    )
            cell["comparisons"].append(entry)
        result["cells"].append(cell)
    result["speed_adjusted"] = speed_adjusted(result)
    result["pooled"] = pooled(result)
    result["goal"] = goal(result)
    result["sizing"] = sizing(result, episode_outcomes(rows))
    return result


#: Base kinds whose observation is privileged (the true futures): reported like every kind and
#: measured against the speed line, but left out of its fit (:func:`speed_adjusted`), which
#: describes the agents a user could deploy — a bound is not a member of that population.
PRIVILEGED = ("dqn-pred-oracle",)


def speed_adjusted(result: dict) -> list[dict]:
    """Collision rate at equal speed: each seed's residual from one line fitted per cell.

    Per (env, density), least squares of the per-seed collision rate on the per-seed mean
    speed over every training seed of every kind (all variants pooled) except the
    :data:`PRIVILEGED` ones, then each kind's mean residual (the privileged kinds' too) with
    its t-CI over seeds, and each comparison's difference of mean residuals (Welch). A negative
    residual collides less than the pooled runs at the same speed; the line is descriptive
    (speed is itself an outcome of training), not a causal adjustment.
    """
    out = []
    for cell in result["cells"]:
        points = [
            (kind, float(v["mean_speed"]), float(v["collided"]))
            for kind, k in cell["kinds"].items()
            for v in k["seeds"].values()
            if math.isfinite(v["mean_speed"]) and math.isfinite(v["collided"])
        ]
        fit = [p for p in points if split_variant(p[0])[0] not in PRIVILEGED]
        speed = np.array([p[1] for p in fit])
        rate = np.array([p[2] for p in fit])
        if len(fit) < 3 or np.ptp(speed) == 0:
            continue  # no line to fit
        slope, intercept = np.polyfit(speed, rate, 1)
        fitted = intercept + slope * speed
        ss_tot = float(((rate - rate.mean()) ** 2).sum())
        residuals: dict = defaultdict(list)
        for kind, v, c in points:
            residuals[kind].append(float(c - (intercept + slope * v)))
        out.append(
            {
                "env": cell["env"],
                "density": cell["density"],
                "n_seeds": len(fit),
                "intercept": float(intercept),
                "per_m_s": float(slope),
                "r2": 1 - float(((rate - fitted) ** 2).sum()) / ss_tot if ss_tot else math.nan,
                "kinds": {kind: seed_ci(r) for kind, r in sorted(residuals.items())},
                "comparisons": [
                    {
                        "base": c["base"],
                        "other": c["other"],
                        **welch_ci(residuals[c["base"]], residuals[c["other"]]),
                    }
                    for c in cell["comparisons"]
                ],
            }
        )
    return out


def _t_ci(values: list[float], low: float = -1.0, high: float = 1.0) -> dict:
    """Mean and Student-t 95 % CI (clipped to ``[low, high]``); NaN interval below 2 values."""
    entry = _clip(seed_ci(values), low, high)
    return {"n": entry["n_seeds"], **{k: entry[k] for k in ("mean", "sd", "ci_low", "ci_high")}}


def pooled(result: dict) -> list[dict]:
    """``other − base`` of :data:`POOLED_COMPARISONS` pooled over :data:`POOLED_RECIPES`.

    One variant's seeds are too few for a t-interval of use (2–4 seeds: 1–3 degrees of
    freedom); pooling the recipes asks whether predictions help *across* the ways this project
    trained the pair. The unit is a pair: the two kinds' final models of one recipe and one
    training seed. Per cell, three summaries of the pairs' differences of collision rate:

    - ``over_pairs``: mean and t-CI over the pairs (every pair exchangeable);
    - ``over_recipes``: each recipe's mean difference first, then mean and t-CI over the
      recipes — the recipe, not the seed, as the unit, for the spread between recipes;
    - ``sign``: how many pairs the other kind collided less / more / as often, and the
      two-sided sign-test p-value (ties dropped).

    The same at equal speed (``equal_speed_*``): each seed's residual from the cell's speed line
    (:func:`speed_adjusted`), so a pair's difference is its collision difference less the
    line's slope times its speed difference. ``mean_speed``: the pairs' speed difference.
    """
    lines = {(a["env"], a["density"]): a for a in result.get("speed_adjusted", [])}
    out = []
    for cell in result["cells"]:
        line = lines.get((cell["env"], cell["density"]))
        for base, other in POOLED_COMPARISONS:
            pairs = []
            for recipe in POOLED_RECIPES:
                a = cell["kinds"].get(base + recipe, {}).get("seeds", {})
                b = cell["kinds"].get(other + recipe, {}).get("seeds", {})
                for seed in sorted(set(a) & set(b), key=int):
                    d_rate = b[seed]["collided"] - a[seed]["collided"]
                    d_speed = b[seed]["mean_speed"] - a[seed]["mean_speed"]
                    if not (math.isfinite(d_rate) and math.isfinite(d_speed)):
                        continue
                    pair = {
                        "recipe": recipe,
                        "seed": int(seed),
                        "collided": float(d_rate),
                        "mean_speed": float(d_speed),
                    }
                    if line is not None:
                        pair["equal_speed"] = float(d_rate - line["per_m_s"] * d_speed)
                    pairs.append(pair)
            if not pairs:
                continue
            entry: dict = {
                "env": cell["env"],
                "density": cell["density"],
                "base": base,
                "other": other,
                "recipes": sorted({p["recipe"] for p in pairs}, key=POOLED_RECIPES.index),
                "pairs": pairs,
            }
            for key in ("collided", "equal_speed"):
                if key not in pairs[0]:
                    continue
                prefix = "" if key == "collided" else "equal_speed_"
                values = [p[key] for p in pairs]
                by_recipe = [
                    float(np.mean([p[key] for p in pairs if p["recipe"] == r]))
                    for r in entry["recipes"]
                ]
                entry[prefix + "over_pairs"] = _t_ci(values)
                entry[prefix + "over_recipes"] = _t_ci(by_recipe)
                entry[prefix + "sign"] = sign_test(values)
            entry["mean_speed"] = _t_ci([p["mean_speed"] for p in pairs], -math.inf, math.inf)
            out.append(entry)
    return out


#: The issue's goal, per recipe: ``dqn-pred`` below ``dqn-graph`` on the collision or the
#: near-miss rate with seed CIs that do not overlap, and below ``dqn-kinematics``.
GOAL_METRICS = ("collided", "near_misses_per_km")


#: The learners the goal is asked of, each within its own recipes (``<algo>-pred<variant>``).
GOAL_ALGOS = ("dqn", "ppo")


def reference_kinematics(variant: str, kinds: Iterable[str], algo: str = "dqn") -> str | None:
    """The kinematics agent a variant's prediction agent is held against for the goal.

    The variant's own ``<algo>-kinematics<variant>`` where present, else the last kinematics
    agent among the :data:`CROSS_VARIANT` partners of ``<algo>-pred<variant>`` present (for the
    γ 0.95 variants the γ 0.95 kinematics agent); None where there is none.
    """
    kinds = set(kinds)
    own = f"{algo}-kinematics{variant}"
    if own in kinds:
        return own
    partners = [
        b
        for b, o in CROSS_VARIANT
        if o == f"{algo}-pred{variant}" and b in kinds and "-kinematics" in b
    ]
    return partners[-1] if partners else None


def sign_test(differences: list[float]) -> dict:
    """Differences below / above / at 0, with the two-sided sign test (NaN p without any)."""
    lower = int(sum(d < 0 for d in differences))
    higher = int(sum(d > 0 for d in differences))
    p = float(sps.binomtest(lower, lower + higher).pvalue) if lower + higher else math.nan
    return {"lower": lower, "higher": higher, "tied": len(differences) - lower - higher, "p": p}


def _sign(base: dict[str, float], other: dict[str, float]) -> dict:
    """:func:`sign_test` of ``other − base`` over the training seeds both have."""
    shared = [s for s in set(base) & set(other) if math.isfinite(base[s] + other[s])]
    return sign_test([other[s] - base[s] for s in shared])


#: Training seeds per kind that a recipe's pre-registration fixes (its goal is read once they are
#: all in): ``(algo, variant) → seeds``.
PREREGISTERED_SEEDS = {("ppo", "-100k-g95"): 3}


def still_separable(
    pred: list[float],
    graph: list[float],
    n_seeds: int,
    grid: Iterable[float],
    bounds: tuple[float, float] | None = None,
) -> dict:
    """Whether the seeds still to come can separate the two seed CIs, whatever they give.

    Every completion of ``pred`` and of ``graph`` to ``n_seeds`` values, each new value from
    ``grid`` (a collision rate over 50 episodes can only be k / 50), is tried: the highest lower
    end of graph's Student-t CI and the lowest upper end of pred's that any completion reaches.
    The two kinds' seeds are independent, so the separation (pred's upper end below graph's
    lower end) is still possible exactly when the first exceeds the second. Exact for a finite
    grid; for a continuous metric, as fine as the grid given.
    """
    grid = sorted(set(grid))

    def ends(values: list[float], key: str, pick) -> float:
        missing = n_seeds - len(values)
        if missing <= 0:
            return seed_ci(values, bounds)[key]
        return pick(
            seed_ci(values + list(more), bounds)[key] for more in product(grid, repeat=missing)
        )

    graph_low = ends(graph, "ci_low", max)
    pred_high = ends(pred, "ci_high", min)
    return {
        "n_seeds": n_seeds,
        "seeds_to_come": (n_seeds - len(pred), n_seeds - len(graph)),
        "max_graph_ci_low": float(graph_low),
        "min_pred_ci_high": float(pred_high),
        "possible": bool(pred_high < graph_low),
    }


def _reachability_grid(metric: str, cell_kinds: dict, kinds: Iterable[str]) -> list[float]:
    """The values a seed still to come can take: k / episodes for a rate, else a fine range."""
    seeds = [v for kind in kinds for v in cell_kinds[kind]["seeds"].values()]
    if metric == "collided":
        episodes = max(int(v["n"]) for v in seeds)
        return [k / episodes for k in range(episodes + 1)]
    top = 3 * max(float(v[metric]) for v in seeds)
    return list(np.linspace(0.0, top, 301))


def goal(result: dict) -> list[dict]:
    """The goal's test, generated per recipe and cell, so that no summary copies it by hand.

    For every learner of :data:`GOAL_ALGOS` and variant with both ``<algo>-pred<variant>`` and
    ``<algo>-graph<variant>`` in a cell, per metric of :data:`GOAL_METRICS`: both seed CIs,
    whether they are separated with the prediction agent's below (None where either kind has one
    seed), pred − graph (Welch over seeds), the seed sign count (pred lower / higher / tied among
    the seeds both have), and against :func:`reference_kinematics`: pred − kinematics (Welch) and
    whether pred's mean is lower.
    ``met``: some metric is separated and below the kinematics agent's too; a recipe meets the
    goal where every one of its cells does. A recipe of :data:`PREREGISTERED_SEEDS` whose
    seeds are not all in also gets ``reachable`` per metric (:func:`still_separable`): whether
    any result of the seeds to come could still separate the CIs.
    """
    entries = []
    variants = {split_variant(k)[1] for cell in result["cells"] for k in cell["kinds"]}
    ordered = sorted(variants, key=lambda v: VARIANTS.index(v) if v in VARIANTS else -1)
    for algo, variant in ((a, v) for a in GOAL_ALGOS for v in ordered):
        pred, graph = f"{algo}-pred{variant}", f"{algo}-graph{variant}"
        for cell in result["cells"]:
            kinds = cell["kinds"]
            if pred not in kinds or graph not in kinds:
                continue
            kinematics = reference_kinematics(variant, kinds, algo)
            entry: dict = {
                "env": cell["env"],
                "density": cell["density"],
                "algo": algo,
                "variant": variant,
                "pred": pred,
                "graph": graph,
                "kinematics": kinematics,
            }
            met = False
            for metric in GOAL_METRICS:
                values = {
                    kind: {s: v[metric] for s, v in kinds[kind]["seeds"].items()}
                    for kind in (pred, graph, kinematics)
                    if kind is not None
                }
                a, b = kinds[pred][metric], kinds[graph][metric]
                both = math.isfinite(a["ci_low"]) and math.isfinite(b["ci_low"])
                m: dict = {
                    "pred": a,
                    "graph": b,
                    "separated": bool(a["ci_high"] < b["ci_low"]) if both else None,
                    "pred_minus_graph": welch_ci(
                        list(values[graph].values()),
                        list(values[pred].values()),
                        BOUNDS.get(metric),
                    ),
                    "sign": _sign(values[graph], values[pred]),
                }
                if kinematics is not None:
                    k = kinds[kinematics][metric]
                    m["kinematics"] = k
                    m["pred_minus_kinematics"] = welch_ci(
                        list(values[kinematics].values()),
                        list(values[pred].values()),
                        BOUNDS.get(metric),
                    )
                    m["beats_kinematics"] = bool(a["mean"] < k["mean"])
                registered = PREREGISTERED_SEEDS.get((algo, variant))
                have = min(len(values[pred]), len(values[graph]))
                if registered is not None and 0 < have < registered:
                    m["reachable"] = still_separable(
                        list(values[pred].values()),
                        list(values[graph].values()),
                        registered,
                        _reachability_grid(metric, kinds, (pred, graph)),
                        BOUNDS.get(metric),
                    )
                met = met or bool(m["separated"] and m.get("beats_kinematics"))
                entry[metric] = m
            entry["met"] = met
            entries.append(entry)
    return entries


#: Sizing a next recipe (:func:`sizing`): the relative reductions of graph's rate asked of pred,
#: the evaluation episodes per density and seed considered, the power asked for, and the most
#: seeds searched.
SIZING_EFFECTS = (0.5, 0.25)
SIZING_EPISODES = (50, 200)
SIZING_POWER = 0.8
SIZING_MAX_SEEDS = 40


def episode_outcomes(rows: list[dict]) -> dict:
    """``{(kind, env, density): {metric: {seed: {episode: value}}}}`` for the goal's metrics.

    An episode is named by its number and reset seed, the same traffic for every agent; rows
    as :func:`per_seed`'s.
    """
    cells: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    for kind, seed, row in _seeded_rows(rows):
        episode = (row["episode"], str(row.get("seed", "")))
        for metric in GOAL_METRICS:
            value = _number(row.get(metric))
            if math.isfinite(value):
                cells[(kind, row["env"], row["density"])][metric][seed][episode] = value
    return {key: {m: dict(seeds) for m, seeds in metrics.items()} for key, metrics in cells.items()}


def between_seed_correlation(by_seed: dict) -> float:
    """Mean over pairs of seeds of the correlation of their outcomes on the episodes they share.

    How much an episode's outcome is the episode's rather than the network's: near 0 where
    which episodes end in a collision differs from seed to seed, near 1 where the same
    episodes are hard for every network. NaN without a pair whose outcomes both vary.
    """
    values = []
    seeds = sorted(by_seed)
    for i, a in enumerate(seeds):
        for b in seeds[i + 1 :]:
            shared = sorted(set(by_seed[a]) & set(by_seed[b]))
            x = np.array([by_seed[a][e] for e in shared])
            y = np.array([by_seed[b][e] for e in shared])
            if len(shared) > 2 and x.std() > 0 and y.std() > 0:
                values.append(float(np.corrcoef(x, y)[0, 1]))
    return float(np.mean(values)) if values else math.nan


def interaction_variance(by_seed: dict) -> float:
    """The seed × episode residual mean square over the episodes every seed ran.

    ``Σ (y − ȳ_seed − ȳ_episode + ȳ)² / ((S − 1)(E − 1))`` for S seeds and E shared episodes:
    an unbiased estimate of the variance of an outcome that is neither the network's nor the
    episode's (which episodes end in a collision for this network and not for another), under
    the additive model ``y = μ + a_seed + b_episode + ab``. NaN below 2 seeds or 2 episodes.
    """
    seeds = sorted(by_seed)
    shared = sorted(set.intersection(*(set(by_seed[s]) for s in seeds))) if seeds else []
    if len(seeds) < 2 or len(shared) < 2:
        return math.nan
    y = np.array([[by_seed[s][e] for e in shared] for s in seeds], dtype=float)
    residual = y - y.mean(axis=1, keepdims=True) - y.mean(axis=0, keepdims=True) + y.mean()
    return float((residual**2).sum() / ((len(seeds) - 1) * (len(shared) - 1)))


def spread_components(seed_means: list[float], by_seed: dict) -> dict:
    """A kind's seed spread split into what the evaluation episodes and what training give.

    ``by_seed``: each seed's outcomes per episode (:func:`episode_outcomes`). Over ``m``
    episodes that every seed runs, a seed's mean varies between networks by
    ``σ_training² + σ_ab²/m`` (:func:`interaction_variance`: an episode's difficulty, shared by
    every network, moves every seed's mean alike and is not in the spread). ``sd_seeds``: the
    observed SD of the per-seed means; ``sd_episodes``: ``sqrt(σ_ab²/m)``, the part more
    shared episodes remove; ``sd_training``: ``sqrt(max(0, sd_seeds² − σ_ab²/m))``, the spread
    between the networks themselves. ``unshared_fraction``: σ_ab² over the mean within-seed
    variance σ² (clipped to [0, 1]), the share of an outcome's variance that is the network's
    draw on that episode; ``between_seed_correlation`` beside it, descriptive. Every SD here
    rests on the seeds measured (1–6 degrees of freedom in this study): a plug-in value, not a
    bound. NaN where it cannot be estimated.
    """
    means = _finite(seed_means)
    sd = float(np.std(means, ddof=1)) if len(means) > 1 else math.nan
    within = [np.var(list(v.values()), ddof=1) for v in by_seed.values() if len(v) > 1]
    per_episode = float(np.mean(within)) if within else math.nan
    interaction = interaction_variance(by_seed)
    episodes = int(np.median([len(v) for v in by_seed.values()])) if by_seed else 0
    finite = math.isfinite(sd) and math.isfinite(interaction) and episodes > 0
    sd_episodes = math.sqrt(interaction / episodes) if finite else math.nan
    sd_training = math.sqrt(max(0.0, sd**2 - sd_episodes**2)) if finite else math.nan
    if math.isfinite(interaction) and math.isfinite(per_episode) and per_episode > 0:
        unshared = min(max(interaction / per_episode, 0.0), 1.0)
    else:
        unshared = math.nan
    return {
        "sd_seeds": sd,
        "sd_episodes": sd_episodes,
        "sd_training": sd_training,
        "episode_variance": per_episode,
        "interaction_variance": interaction,
        "unshared_fraction": unshared,
        "between_seed_correlation": between_seed_correlation(by_seed),
        "episodes": episodes,
    }


def projected_sd(components: dict, episodes: int, rate: float | None = None) -> float:
    """A kind's seed SD at ``episodes`` shared episodes: training's part plus the episodes'.

    ``rate``: for a rate, the mean it is projected at (the effect tested moves it): the
    episodes' part is then ``unshared_fraction · rate(1 − rate)``, a 0/1 outcome's variance at
    that rate, instead of the variance measured at the kind's own rate.
    """
    interaction = components["interaction_variance"]
    if rate is not None and math.isfinite(components["unshared_fraction"]):
        interaction = components["unshared_fraction"] * rate * (1.0 - rate)
    return math.sqrt(components["sd_training"] ** 2 + interaction / episodes)


def separation_power(
    pred_mean: float,
    graph_mean: float,
    pred_sd: float,
    graph_sd: float,
    n_seeds: int,
    bounds: tuple[float, float] | None = None,
    simulations: int = 4000,
    rng_seed: int = 0,
) -> float:
    """The chance that ``n_seeds`` seeds per kind give separated seed CIs.

    Separated as :func:`goal` reads it (:func:`seed_ci` with the metric's ``bounds``): pred's
    upper end below graph's lower end. The per-seed values are normal around the means with
    the SDs given, clipped at 0 (both goal metrics are non-negative) and to ``bounds``; Monte
    Carlo with a fixed generator (standard error ≈ 0.006 near 0.8 power). NaN where an SD is.
    """
    if not (math.isfinite(pred_sd) and math.isfinite(graph_sd)):
        return math.nan
    rng = np.random.default_rng(rng_seed)
    low, high = bounds if bounds is not None else (0.0, math.inf)
    pred = np.clip(rng.normal(pred_mean, pred_sd, size=(simulations, n_seeds)), max(low, 0), high)
    graph = np.clip(
        rng.normal(graph_mean, graph_sd, size=(simulations, n_seeds)), max(low, 0), high
    )
    t = float(sps.t.ppf(0.975, n_seeds - 1)) / math.sqrt(n_seeds)
    pred_high = pred.mean(axis=1) + t * pred.std(axis=1, ddof=1)
    graph_low = graph.mean(axis=1) - t * graph.std(axis=1, ddof=1)
    if bounds is not None:
        pred_high = np.minimum(pred_high, bounds[1])
        graph_low = np.maximum(graph_low, bounds[0])
    return float(np.mean(pred_high < graph_low))


def seeds_needed(
    pred_mean: float,
    graph_mean: float,
    pred_sd: float,
    graph_sd: float,
    bounds: tuple[float, float] | None = None,
    power: float = SIZING_POWER,
    max_seeds: int = SIZING_MAX_SEEDS,
) -> int | None:
    """The fewest seeds per kind whose :func:`separation_power` reaches ``power``.

    None where more than ``max_seeds`` would be needed or an SD is NaN.
    """
    if not (math.isfinite(pred_sd) and math.isfinite(graph_sd)):
        return None
    for n in range(2, max_seeds + 1):
        if separation_power(pred_mean, graph_mean, pred_sd, graph_sd, n, bounds) >= power:
            return n
    return None


def sizing(result: dict, outcomes: dict) -> list[dict]:
    """How many training seeds a next recipe needs for the goal's separation to have a chance.

    For every goal entry (:func:`goal`, one recipe and density) with two or more seeds of pred
    and of graph, per metric of :data:`GOAL_METRICS`: each kind's :func:`spread_components`
    from the seeds measured, and, for each effect of :data:`SIZING_EFFECTS` (pred's mean
    ``(1 − effect)`` × graph's) and each evaluation size of :data:`SIZING_EPISODES`, the fewest
    seeds per kind that separate the seed CIs with :data:`SIZING_POWER` (:func:`seeds_needed`;
    each kind's SD projected with :func:`projected_sd`, a rate's at the mean tested), and the
    power the recipe's own seed count and episodes had for each effect. Only the separation:
    the goal also asks pred below the kinematics agent, at every density, so a recipe's power
    to meet it is lower than any one entry's.
    """
    entries = []
    cells = {(c["env"], c["density"]): c for c in result["cells"]}
    for g in result.get("goal", []):
        cell = cells[(g["env"], g["density"])]
        entry: dict = {k: g[k] for k in ("env", "density", "algo", "variant", "pred", "graph")}
        for metric in GOAL_METRICS:
            kinds = {}
            for role in ("pred", "graph"):
                kind = g[role]
                seeds = cell["kinds"][kind]["seeds"]
                own = outcomes.get((kind, g["env"], g["density"]), {}).get(metric, {})
                kinds[role] = spread_components(
                    [v[metric] for v in seeds.values()],
                    {int(s): own[int(s)] for s in seeds if int(s) in own},
                )
            if not all(math.isfinite(k["sd_training"]) for k in kinds.values()):
                continue
            graph_mean = g[metric]["graph"]["mean"]
            n_have = min(g[metric]["pred"]["n_seeds"], g[metric]["graph"]["n_seeds"])
            is_rate = metric == "collided"
            bounds = BOUNDS.get(metric)
            plans = []
            for effect in SIZING_EFFECTS:
                pred_mean = (1.0 - effect) * graph_mean
                rates = (pred_mean, graph_mean) if is_rate else (None, None)
                own_episodes = kinds["graph"]["episodes"]
                power = separation_power(
                    pred_mean,
                    graph_mean,
                    projected_sd(kinds["pred"], own_episodes, rates[0]),
                    projected_sd(kinds["graph"], own_episodes, rates[1]),
                    max(n_have, 2),
                    bounds,
                )
                for episodes in SIZING_EPISODES:
                    sd_p = projected_sd(kinds["pred"], episodes, rates[0])
                    sd_g = projected_sd(kinds["graph"], episodes, rates[1])
                    plans.append(
                        {
                            "effect": effect,
                            "episodes": episodes,
                            "pred_sd": sd_p,
                            "graph_sd": sd_g,
                            "seeds_needed": seeds_needed(pred_mean, graph_mean, sd_p, sd_g, bounds),
                            "power_at_seeds_and_episodes_measured": power,
                        }
                    )
            entry[metric] = {"graph_mean": graph_mean, "n_seeds": n_have, **kinds, "plans": plans}
        if any(m in entry for m in GOAL_METRICS):
            entries.append(entry)
    return entries


def _fmt(entry: dict, digits: int = 2) -> str:
    if not math.isfinite(entry.get("mean", entry.get("diff", math.nan))):
        return "–"
    value = entry.get("mean", entry.get("diff"))
    if not math.isfinite(entry["ci_low"]):
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} [{entry['ci_low']:.{digits}f}, {entry['ci_high']:.{digits}f}]"


def _recipe(goal_entry: dict) -> str:
    """A goal entry's recipe as the tables name it: the variant, the learner named unless DQN."""
    label = goal_entry["variant"] or "(2·10⁴)"
    algo = goal_entry.get("algo", "dqn")
    return label if algo == "dqn" else f"{algo} {label}"


def _verdict(value: bool | None) -> str:
    return "–" if value is None else ("yes" if value else "no")


def _needed(plans: list[dict], effect: float, episodes: int) -> str:
    (plan,) = [p for p in plans if p["effect"] == effect and p["episodes"] == episodes]
    n = plan["seeds_needed"]
    return f"> {SIZING_MAX_SEEDS}" if n is None else str(n)


def _spread(components: dict) -> str:
    share = components["unshared_fraction"]
    return (
        f"{components['sd_seeds']:.3f} ({components['sd_episodes']:.3f}, "
        + ("–" if not math.isfinite(share) else f"{share:.2f}")
        + ")"
    )


def sizing_markdown(entries: list[dict]) -> list[str]:
    """The lines of :func:`sizing`'s table."""
    small, large = SIZING_EPISODES[0], SIZING_EPISODES[-1]
    lines = [
        "",
        "Sizing a next recipe (generated, `sizing`; the separation only, one density at a "
        "time): each kind's seed SD with, in brackets, the part its evaluation episodes give "
        "(`spread_components`: the seed × episode residual variance over the shared episodes, "
        "divided by their number; an episode hard for every network is not in it) and that "
        "residual's share of an outcome's variance; the seeds per kind that the goal's test "
        f"(non-overlapping seed CIs) needs for {SIZING_POWER:.0%} power if pred's mean were "
        + " or ".join(f"{1 - e:g}×" for e in SIZING_EFFECTS)
        + f" graph's, at {small} and at {large} shared episodes per density and seed "
        "(training's part of the SD kept, the episodes' part scaled, a rate's at the rate "
        "tested; per-seed values normal, Monte Carlo), and the power the recipe's own seeds "
        f"and episodes had for the first. The SDs are plug-in values from the 2–7 seeds "
        "measured, uncertain by a factor of two or more: read the counts as orders of size.",
        "",
        "| env | density | recipe | metric | graph mean | seed SD pred (episodes, share) "
        "| seed SD graph (episodes, share) | "
        + " | ".join(f"seeds, {1 - e:g}×, {m} ep." for e in SIZING_EFFECTS for m in (small, large))
        + " | power now |",
        "|---|---|---|---|---|---|---|" + "---|" * (2 * len(SIZING_EFFECTS)) + "---|",
    ]
    for entry in entries:
        for metric, label in (
            ("collided", "collision rate"),
            ("near_misses_per_km", "near misses"),
        ):
            m = entry.get(metric)
            if m is None:
                continue
            (own, *_) = [p for p in m["plans"] if p["effect"] == SIZING_EFFECTS[0]]
            lines.append(
                f"| {entry['env']} | {entry['density']} | `{_recipe(entry)}` | {label} | "
                f"{m['graph_mean']:.3f} | "
                + " | ".join(_spread(m[role]) for role in ("pred", "graph"))
                + " | "
                + " | ".join(
                    _needed(m["plans"], e, n) for e in SIZING_EFFECTS for n in (small, large)
                )
                + f" | {own['power_at_seeds_and_episodes_measured']:.2f} at {m['n_seeds']} |"
            )
    return lines


def markdown(result: dict) -> str:
    """The ablation tables: each kind across seeds, then the comparisons."""
    dropped = result.get("dropped_episodes", [])
    lines = [
        "Each kind: mean over training seeds of the per-seed rate, Student-t 95 % CI over seeds "
        "(a rate's clipped to [0, 1], a difference of rates' to [−1, 1]).",
        "",
    ]
    if dropped:
        lines += [
            f"Left out for every agent: {len(dropped)} episodes that some agent began with the "
            "ego already crashed (a warm-up that crashed it: sweeps run before warmup_redraws, "
            "or every redraw crashed too): "
            + ", ".join(
                f"{c['env']} density {c['density']} episode {c['episode']}" for c in dropped
            )
            + ".",
            "",
        ]
    lines += [
        "| env | density | agent | seeds | episodes/seed | collision rate | near misses [1/km] "
        "| mean speed [m/s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cell in result["cells"]:
        for kind, k in cell["kinds"].items():
            episodes = sorted({v["n"] for v in k["seeds"].values()})
            lines.append(
                f"| {cell['env']} | {cell['density']} | {kind} | {k['collided']['n_seeds']} | "
                f"{'/'.join(map(str, episodes))} | {_fmt(k['collided'])} | "
                f"{_fmt(k['near_misses_per_km'])} | {_fmt(k['mean_speed'])} |"
            )
    lines += [
        "",
        "How each kind crashes and drives (mean over training seeds of the per-seed value, "
        "t-CI over seeds): the collision rate into the vehicle ahead (front) and on the ego's "
        "side (hits from behind are in the JSON), the minimum time headway to the leader before "
        "any collision [s], lane changes per km.",
        "",
        "| env | density | agent | front collisions | side collisions | min headway [s] "
        "| lane changes [1/km] |",
        "|---|---|---|---|---|---|---|",
    ]
    for cell in result["cells"]:
        for kind, k in cell["kinds"].items():
            if "collision_front" not in k:
                continue
            lines.append(
                f"| {cell['env']} | {cell['density']} | {kind} | {_fmt(k['collision_front'])} | "
                f"{_fmt(k['collision_side'])} | {_fmt(k['min_headway'])} | "
                f"{_fmt(k['lane_changes_per_km'], 1)} |"
            )
    lines += [
        "",
        "Comparisons, other − base: difference of the seed means, Welch 95 % CI over seeds; "
        "whether the two seed CIs overlap; the episode-paired difference (bootstrap over "
        "episodes, these networks only).",
        "",
        "| env | density | other − base | collision rate (seeds) | CIs overlap | collision rate "
        "(episodes) | near misses (seeds) | near misses (episodes) | speed (seeds) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cell in result["cells"]:
        for c in cell["comparisons"]:
            overlap = c["collided"]["seed_cis_overlap"]
            lines.append(
                f"| {cell['env']} | {cell['density']} | {c['other']} − {c['base']} | "
                f"{_fmt(c['collided']['seeds'], 3)} | "
                f"{'–' if overlap is None else ('yes' if overlap else 'no')} | "
                f"{_fmt(c['collided']['episodes_paired'], 3)} | "
                f"{_fmt(c['near_misses_per_km']['seeds'])} | "
                f"{_fmt(c['near_misses_per_km']['episodes_paired'])} | "
                f"{_fmt(c['mean_speed']['seeds'])} |"
            )
    stepped = [
        (cell, c)
        for cell in result["cells"]
        for c in cell["comparisons"]
        if "seeds_paired" in c["collided"]
    ]
    if stepped:
        lines += [
            "",
            "One kind one variant step on, paired by training seed (the mean of the per-seed "
            "differences over the seeds both have, Student-t 95 % CI; for a validated snapshot "
            "against the final model, seed k of both is the same run):",
            "",
            "| env | density | other − base | seeds | collision rate | near misses [1/km] "
            "| speed [m/s] |",
            "|---|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {cell['env']} | {cell['density']} | {c['other']} − {c['base']} | "
            f"{','.join(map(str, c['collided']['seeds_paired']['seeds'])) or '–'} | "
            f"{_fmt(c['collided']['seeds_paired'], 3)} | "
            f"{_fmt(c['near_misses_per_km']['seeds_paired'])} | "
            f"{_fmt(c['mean_speed']['seeds_paired'])} |"
            for cell, c in stepped
        ]
    for adjusted in result.get("speed_adjusted", []):
        lines += [
            "",
            f"Collision rate at equal speed, {adjusted['env']} density {adjusted['density']}: "
            f"one line over all {adjusted['n_seeds']} training seeds, rate ≈ "
            f"{adjusted['intercept']:.3f} {adjusted['per_m_s']:+.4f}·speed [m/s] "
            f"(R² {adjusted['r2']:.2f}); residuals (below the line: safer than the runs at its "
            "speed), each kind's mean with its t-CI over seeds, then other − base (Welch).",
            "",
            "| kind or comparison | residual collision rate |",
            "|---|---|",
        ]
        lines += [f"| {kind} | {_fmt(k, 3)} |" for kind, k in adjusted["kinds"].items()]
        lines += [f"| {c['other']} − {c['base']} | {_fmt(c, 3)} |" for c in adjusted["comparisons"]]
    if result.get("goal"):
        lines += [
            "",
            "The goal per recipe (generated: no summary copies it by hand): pred − graph of "
            "one recipe and learner (PPO's named), collision rate and near misses; `sep.`: the "
            "two seed CIs do not overlap with the prediction agent's below; signs: training "
            "seeds where pred is lower / higher / tied (two-sided sign test); kinematics: the "
            "recipe's own kinematics agent or, where it has none, its reference "
            "(`reference_kinematics`); "
            "met: separated on a metric on which pred is also below the kinematics agent.",
            "",
            "| env | density | recipe | seeds (pred/graph) | pred collision rate "
            "| graph collision rate | sep. | pred − graph | signs, p | near misses sep. "
            "| kinematics | pred − kinematics | met |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for g in result["goal"]:
            c, n = g["collided"], g["near_misses_per_km"]
            sign = c["sign"]
            p_value = "–" if not math.isfinite(sign["p"]) else f"{sign['p']:.3f}"
            kin = (
                f"{g['kinematics']} {_fmt(c['kinematics'])}" if g["kinematics"] is not None else "–"
            )
            lines.append(
                f"| {g['env']} | {g['density']} | `{_recipe(g)}` | "
                f"{c['pred']['n_seeds']}/{c['graph']['n_seeds']} | {_fmt(c['pred'])} | "
                f"{_fmt(c['graph'])} | {_verdict(c['separated'])} | "
                f"{_fmt(c['pred_minus_graph'], 3)} | "
                f"{sign['lower']}/{sign['higher']}/{sign['tied']}, {p_value} | "
                f"{_verdict(n['separated'])} | {kin} | "
                f"{_fmt(c['pred_minus_kinematics'], 3) if 'pred_minus_kinematics' in c else '–'}"
                f" | {'yes' if g['met'] else 'no'} |"
            )
        for g in result["goal"]:
            for metric, label in (
                ("collided", "collision rate"),
                ("near_misses_per_km", "near misses"),
            ):
                r = g[metric].get("reachable")
                if r is None:
                    continue
                lines.append(
                    f"- `{_recipe(g)}`, density {g['density']}, {label}: over all results of "
                    f"the {max(r['seeds_to_come'])} seed(s) still to come (of "
                    f"{r['n_seeds']} pre-registered), graph's CI lower end reaches at most "
                    f"{r['max_graph_ci_low']:.3f} and pred's upper end no less than "
                    f"{r['min_pred_ci_high']:.3f}: the separation is "
                    + ("still possible." if r["possible"] else "no longer possible.")
                )
    if result.get("sizing"):
        lines += sizing_markdown(result["sizing"])
    if result.get("pooled"):
        lines += [
            "",
            "Pooled over the recipes (" + ", ".join(f"`{r}`" for r in POOLED_RECIPES) + "; "
            "the final models of independent runs): other − base of one recipe and one training "
            "seed is a pair; the mean difference of collision rate with its t-CI over the pairs, "
            "and over the recipes (each recipe's mean first); the sign count (other lower / "
            "higher / tied) with the two-sided sign test; the same at equal speed (the cells' "
            "speed lines); the speed difference.",
            "",
            "| env | density | other − base | pairs (recipes) | collision rate, over pairs "
            "| over recipes | lower/higher/tied, p | at equal speed, over pairs | over recipes "
            "| lower/higher/tied, p | speed [m/s] |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for p in result["pooled"]:
            cols = []
            for prefix in ("", "equal_speed_"):
                if prefix + "over_pairs" not in p:
                    cols += ["–", "–", "–"]
                    continue
                sign = p[prefix + "sign"]
                cols += [
                    _fmt(p[prefix + "over_pairs"], 3),
                    _fmt(p[prefix + "over_recipes"], 3),
                    f"{sign['lower']}/{sign['higher']}/{sign['tied']}, {sign['p']:.3f}",
                ]
            lines.append(
                f"| {p['env']} | {p['density']} | {p['other']} − {p['base']} | "
                f"{len(p['pairs'])} ({len(p['recipes'])}) | " + " | ".join(cols) + " | "
                f"{_fmt(p['mean_speed'])} |"
            )
    fit = result.get("reward_tradeoff", {})
    if "per_collision" in fit:
        free = fit["collision_free"]
        lines += [
            "",
            f"What the training reward pays for (least squares over {fit['n_evaluations']} "
            f"training-time evaluations from {fit['min_steps']} steps on, R² {fit['r2']:.2f}): "
            f"return ≈ {fit['intercept']:.2f} {fit['per_collision']:+.2f}·collision rate "
            f"{fit['per_m_s']:+.3f}·mean speed [m/s]; one collision per episode costs what "
            f"{fit['speed_paying_one_collision']:.0f} m/s of mean speed earns. Collision-free "
            f"evaluations ({free['n']}): mean return {free['mean_return']:.2f} at "
            f"{free['mean_speed']:.1f} m/s.",
        ]
    timing = result.get("collision_timing", {})
    if timing.get("n_collisions"):
        lines += [
            "",
            f"Evaluation collisions ({timing['n_collisions']}, after the first observation) "
            f"come at {timing['median_time_to_first_collision_s']:.1f} s at the median; the "
            f"{timing['n_collision_free']} collision-free episodes earn "
            f"{timing['collision_free_return_per_decision']:.2f} of return per decision.",
        ]
    for kind, phases in result.get("curve_phases", {}).items():
        lines.append(
            f"- {kind}, training-time evaluations: "
            + "; ".join(
                f"{p['from_steps']}–{p['to_steps']} steps: collision rate "
                f"{p['collision_rate']:.2f} at {p['mean_speed']:.1f} m/s ({p['n_evaluations']}"
                + (f", {p['n_risky']} at ≥ {RISKY_COLLISION_RATE}" if "n_risky" in p else "")
                + ")"
                for p in phases
            )
        )
    return "\n".join(lines) + "\n"


def reward_tradeoff(agent_dirs: dict[str, dict[int, Path]], min_steps: int = 8_000) -> dict:
    """What the training reward pays for: evaluation return against collision rate and speed.

    A least-squares fit ``return ≈ a + b·collision_rate + c·mean_speed`` over every training-time
    evaluation (``curve.csv`` rows from ``min_steps`` on, past the first, untrained ones) of the
    given runs. ``b`` and ``c`` say how much return one collision per episode costs and one m/s
    earns, so ``−b / c`` is the speed [m/s] that would pay for one collision per episode.

    A run shipped twice (its final model and its validated snapshot: ``-50k-st`` and
    ``-50k-stv``) ships the same ``curve.csv`` twice; each run's curve is counted once.
    """
    seen: set[bytes] = set()
    rows = []
    for dirs in agent_dirs.values():
        for d in dirs.values():
            path = Path(d) / CURVE_FILE
            curve = path.read_bytes() if path.is_file() else b""
            if curve and curve in seen:
                continue
            seen.add(curve)
            rows += [row for row in read_curve(d) if row["steps"] >= min_steps]
    if len(rows) < 4:
        return {"n_evaluations": len(rows)}
    x = np.array([[1.0, r["collision_rate"], r["mean_speed"]] for r in rows])
    y = np.array([r["mean_return"] for r in rows])
    coef = np.linalg.lstsq(x, y, rcond=None)[0]
    residual = y - x @ coef
    spread = float(((y - y.mean()) ** 2).sum())
    safe = x[:, 1] == 0
    return {
        "n_evaluations": len(rows),
        "min_steps": min_steps,
        "intercept": float(coef[0]),
        "per_collision": float(coef[1]),
        "per_m_s": float(coef[2]),
        "speed_paying_one_collision": float(-coef[1] / coef[2]) if coef[2] > 0 else math.nan,
        "r2": float(1 - (residual**2).sum() / spread) if spread > 0 else math.nan,
        "collision_free": {
            "n": int(safe.sum()),
            "mean_return": float(y[safe].mean()) if safe.any() else math.nan,
            "mean_speed": float(x[safe, 2].mean()) if safe.any() else math.nan,
        },
    }


def collision_timing(rows: list[dict]) -> dict:
    """When evaluation collisions come, and what a collision-free episode earns per decision.

    Over the ``ok`` rows given (those :func:`ablation` keeps): the median
    ``time_to_first_collision`` of the episodes that collided after the first observation, and
    the collision-free episodes' ``episode_return`` per decision (``steps``) — together, what
    a collision costs the episode's return.
    """
    ok = [row for row in rows if row["status"] == "ok"]
    times = [
        t
        for row in ok
        if _number(row.get("collided")) > 0
        and (t := _number(row.get("time_to_first_collision"))) > 0
    ]
    free = [
        row for row in ok if _number(row.get("collided")) == 0 and _number(row.get("steps")) > 0
    ]
    returns = sum(_number(row["episode_return"]) for row in free)
    decisions = sum(_number(row["steps"]) for row in free)
    return {
        "n_collisions": len(times),
        "median_time_to_first_collision_s": float(np.median(times)) if times else math.nan,
        "n_collision_free": len(free),
        "collision_free_return_per_decision": returns / decisions if decisions else math.nan,
    }


#: Training-step windows of :func:`curve_phases`: before and after ε reaches its floor at 70 %
#: of a 5·10⁴-step DQN run (35 000 steps), and the second half of a 10⁵-step PPO run (which the
#: DQN runs do not reach, so it is left out for them).
CURVE_WINDOWS = ((10_000, 28_000), (30_000, 50_000), (52_000, 100_000))

#: A training-time evaluation at this collision rate or above counts as a risky one in
#: :func:`curve_phases` (2 or more of its 5 episodes collided).
RISKY_COLLISION_RATE = 0.4


def curve_phases(agent_dirs: dict[str, dict[int, Path]], windows=CURVE_WINDOWS) -> dict:
    """Per kind, the mean evaluation collision rate and speed in each window of training steps.

    Over every seed's ``curve.csv``; a window the kind's runs do not reach is left out. Each
    window also counts its risky evaluations (collision rate ≥ :data:`RISKY_COLLISION_RATE`):
    a mean can hide whether a kind's risk is spread thinly or comes in bad stretches.
    """
    result: dict = {}
    for kind, dirs in sorted(agent_dirs.items()):
        rows = [row for d in dirs.values() for row in read_curve(d)]
        phases = []
        for low, high in windows:
            inside = [row for row in rows if low <= row["steps"] <= high]
            if not inside or max(row["steps"] for row in rows) < high:
                continue
            phases.append(
                {
                    "from_steps": low,
                    "to_steps": high,
                    "n_evaluations": len(inside),
                    "collision_rate": float(np.mean([r["collision_rate"] for r in inside])),
                    "n_risky": sum(r["collision_rate"] >= RISKY_COLLISION_RATE for r in inside),
                    "mean_speed": float(np.mean([r["mean_speed"] for r in inside])),
                }
            )
        if phases:
            result[kind] = phases
    return result


def plot_curves(agent_dirs: dict[str, dict[int, Path]], out: Path) -> Path | None:
    """Evaluation return and collision rate against steps: every seed (thin) and the mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def columns(rows: list[dict[str, float]]) -> dict[str, np.ndarray]:
        return {key: np.array([row[key] for row in rows]) for key in rows[0]}

    curves = {
        kind: {seed: columns(rows) for seed, d in dirs.items() if (rows := read_curve(d))}
        for kind, dirs in agent_dirs.items()
    }
    curves = {kind: c for kind, c in curves.items() if c}
    if not curves:
        return None
    # one row of panels per variant (VARIANTS: budget, discount, collision cost), a kind in one
    # colour in all
    variants = [v for v in VARIANTS if any(split_variant(k)[1] == v for k in curves)]
    figure, grid = plt.subplots(len(variants), 2, figsize=(11, 4 * len(variants)), squeeze=False)
    base_kinds = sorted({split_variant(kind)[0] for kind in curves})
    for kind, seeds in sorted(curves.items()):
        base, variant = split_variant(kind)
        colour = f"C{base_kinds.index(base)}"
        axes = grid[variants.index(variant)]
        for metric, axis in zip(("mean_return", "collision_rate"), axes, strict=True):
            for curve in seeds.values():
                axis.plot(curve["steps"], curve[metric], color=colour, alpha=0.3, lw=0.8)
            length = min(len(c["steps"]) for c in seeds.values())
            mean = np.mean([c[metric][:length] for c in seeds.values()], axis=0)
            steps = next(iter(seeds.values()))["steps"][:length]
            axis.plot(steps, mean, color=colour, lw=2, label=f"{kind} ({len(seeds)} seeds)")
    for axes in grid:
        axes[0].set(xlabel="training steps", ylabel="evaluation return (5 seeded episodes)")
        axes[1].set(xlabel="training steps", ylabel="evaluation collision rate")
        axes[0].legend(fontsize=8)
    figure.suptitle("Learning curves: each training seed (thin) and their mean")
    figure.tight_layout()
    path = out / "curves.png"
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


#: The marker of each base kind in :func:`plot_speed_risk` (the colour is the variant's).
KIND_MARKERS = {
    "dqn-kinematics": "s",
    "dqn-graph": "o",
    "dqn-pred": "^",
    "dqn-pred-cv": "D",
    "dqn-pred-oracle": "*",
    "ppo-kinematics": "P",
    "ppo-graph": "X",
    "ppo-pred": "v",
}


def plot_speed_risk(result: dict, out: Path) -> Path | None:
    """Each training seed's collision rate against its mean speed, per density: the trade-off.

    The marker says the kind (:data:`KIND_MARKERS`), the colour the variant (:data:`VARIANTS`);
    one legend for all panels, beside them.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = result["cells"]
    if not cells:
        return None
    figure, axes = plt.subplots(1, len(cells), figsize=(5.5 * len(cells) + 2.5, 4.5), squeeze=False)
    kinds = sorted({kind for cell in cells for kind in cell["kinds"]})
    colours = plt.get_cmap("tab10")
    for axis, cell in zip(axes[0], cells, strict=True):
        for kind in kinds:
            seeds = cell["kinds"].get(kind, {}).get("seeds", {})
            if not seeds:
                continue
            base, variant = split_variant(kind)
            colour = colours(VARIANTS.index(variant) % 10 if variant in VARIANTS else 9)
            speed = [v["mean_speed"] for v in seeds.values()]
            risk = [v["collided"] for v in seeds.values()]
            axis.scatter(
                speed, risk, color=colour, marker=KIND_MARKERS.get(base, "x"), label=kind, s=40
            )
            for seed, x, y in zip(seeds, speed, risk, strict=True):
                axis.annotate(
                    f"s{seed}", (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points"
                )
        axis.set(
            xlabel="mean speed [m/s]",
            ylabel="collision rate",
            title=f"{cell['env']}, density {cell['density']}",
        )
    handles, labels = axes[0][0].get_legend_handles_labels()
    for axis in axes[0][1:]:  # kinds present only at another density
        for handle, label in zip(*axis.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    figure.legend(handles, labels, loc="center right", fontsize=7, frameon=False)
    figure.suptitle("Each training seed: collision rate against mean speed")
    figure.tight_layout(rect=(0, 0, 1 - 2.5 / (5.5 * len(cells) + 2.5), 1))
    path = out / "speed_risk.png"
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def shipped_runs(
    root: Path = SHIPPED_AGENTS, kinds: set[str] | None = None
) -> dict[str, dict[int, Path]]:
    """``{kind: {training seed: agent directory}}`` of every shipped ablation agent.

    Only those of ``kinds``, where given.
    """
    runs: dict[str, dict[int, Path]] = defaultdict(dict)
    for recipe in sorted(root.glob("*/config.json")):
        kind, seed = training_seed_of(recipe.parent.name)
        if seed is not None and recipe.parent.name != "ppo" and (kinds is None or kind in kinds):
            runs[kind][seed] = recipe.parent
    return dict(runs)


def road_mismatch(folders: Iterable[Path]) -> str | None:
    """Why ``folders`` cannot be pooled: two sweeps that ran one env id with other settings.

    Episodes pair by (env, density, episode) across folders, so a folder whose env table (its
    ``config.json``: lanes, vehicle count, duration …) differs for the same env id would pair a
    3-lane road's episode k with a 4-lane road's under one cell. ``None`` when they agree (or
    a folder has no ``config.json`` to say: its rows are taken as they are).
    """
    seen: dict[str, tuple[Path, dict]] = {}
    for folder in folders:
        path = folder / "config.json"
        if not path.is_file():
            continue
        envs = json.loads(path.read_text()).get("config", {}).get("envs", {})
        for env, settings in envs.items():
            if env not in seen:
                seen[env] = (folder, settings)
                continue
            first, known = seen[env]
            if settings != known:
                keys = sorted(k for k in {*settings, *known} if settings.get(k) != known.get(k))
                differ = ", ".join(f"{k} {known.get(k)!r} vs {settings.get(k)!r}" for k in keys)
                return (
                    f"{first} and {folder} ran {env} with other settings ({differ}): their "
                    "episodes are other traffic and do not pair; run the ablation on each road "
                    "separately (another --out)"
                )
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "folders",
        type=Path,
        nargs="+",
        help="sweep folders of the ablation (episodes.csv each; the same seeded episodes, so "
        "that agents of different sweeps pair episode by episode)",
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/rl"))
    parser.add_argument(
        "--keep-warmup-crashes",
        action="store_true",
        help="keep the episodes some agent began crashed (dropped for every agent by default)",
    )
    args = parser.parse_args()
    rows = []
    for folder in args.folders:
        path = folder / "episodes.csv"
        if not path.is_file():
            parser.error(f"{path} does not exist: each folder must be a sweep's output")
        rows += read_episodes(path)
    mismatch = road_mismatch(args.folders)
    if mismatch:
        parser.error(mismatch)
    result = ablation(rows, drop_crashed_at_start=not args.keep_warmup_crashes)
    result["sweep"] = [str(folder) for folder in args.folders]
    kinds = {kind for cell in result["cells"] for kind in cell["kinds"]}
    runs = shipped_runs(kinds=kinds)
    result["reward_tradeoff"] = reward_tradeoff(runs)
    result["curve_phases"] = curve_phases(runs)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ablation.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / "ablation.md").write_text(markdown(result))
    plot_curves(runs, args.out)
    plot_speed_risk(result, args.out)
    print(markdown(result))


if __name__ == "__main__":
    main()
