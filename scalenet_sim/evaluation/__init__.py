"""The closed-loop evaluator: density sweeps of agents over registered envs, with CIs and a report.

::

    from scalenet_sim.evaluation import SweepConfig, run_sweep, sweep_path

    config = SweepConfig.from_toml(sweep_path("quick"))         # a shipped sweep, or a TOML path
    results = run_sweep(config, out="runs/quick", workers=2)    # or backend="ray"
    results.summary                                             # means and 95 % CIs

One job per module, in the order the data flows:

* :mod:`~scalenet_sim.evaluation.config` — :class:`SweepConfig`, TOML, hash, episode seeds, tasks;
* :mod:`~scalenet_sim.evaluation.episode` — one episode in a worker, recorded frame by frame;
* :mod:`~scalenet_sim.evaluation.metrics` — the :data:`METRICS` registry over an episode trace;
* :mod:`~scalenet_sim.evaluation.store` — ``episodes.csv``, appended atomically, resumable;
* :mod:`~scalenet_sim.evaluation.pool` — worker processes whose exits, crashes and hangs become
  failed rows (and that exit when the sweep does);
* :mod:`~scalenet_sim.evaluation.runner` — :func:`run_sweep` on that local pool or Ray;
* :mod:`~scalenet_sim.evaluation.stats` — bootstrap / Wilson CIs, paired differences;
* :mod:`~scalenet_sim.evaluation.report` — ``summary.csv``, ``report.md``, plots.

Envs and agents are referred to by registered name (or ``module:attr``), never imported here at
module level: the workers build them.
"""

from __future__ import annotations

from scalenet_sim.evaluation.config import (
    EpisodeTask,
    MetricParams,
    SweepConfig,
    episode_seed,
    shipped_sweeps,
    sweep_path,
)
from scalenet_sim.evaluation.metrics import (
    METRICS,
    EpisodeTrace,
    Metric,
    classify_collision,
    compute_metrics,
    register_metric,
)
from scalenet_sim.evaluation.report import summary_table, write_report
from scalenet_sim.evaluation.runner import SweepResults, episode_columns, load_config, run_sweep
from scalenet_sim.evaluation.stats import (
    bootstrap_mean_ci,
    paired_differences,
    summarize,
    wilson_ci,
)

__all__ = [
    "METRICS",
    "EpisodeTask",
    "EpisodeTrace",
    "Metric",
    "MetricParams",
    "SweepConfig",
    "SweepResults",
    "bootstrap_mean_ci",
    "classify_collision",
    "compute_metrics",
    "episode_columns",
    "episode_seed",
    "load_config",
    "paired_differences",
    "register_metric",
    "run_sweep",
    "shipped_sweeps",
    "summarize",
    "summary_table",
    "sweep_path",
    "wilson_ci",
    "write_report",
]
