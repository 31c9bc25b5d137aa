"""Tables, plots and ``report.md`` of a sweep folder, rebuilt from ``episodes.csv`` alone.

``write_report(DIR)`` reads ``DIR/config.json`` and ``DIR/episodes.csv`` and writes

==================== ===================================================================
``summary.csv``      one row per (env, agent, density, metric): n, mean, 95 % CI
``paired.csv``       paired differences between agents on common seeds, with 95 % CIs
``report.md``        the tables, failed episodes, metric definitions, the plots
``collision_rate.png``  collision rate against density, Wilson CI bands, one line per agent
``speed.png``        mean speed against density, bootstrap CI bands
``prediction_rmse.png``  RMSE at 4 s of the predictions given to the agent against density
``ttc.png``          distribution (ECDF) of the per-episode minimum TTC, per agent
``frontier.csv``     areas between agent families' safety–efficiency frontiers, with CIs
``frontier.png``     near misses per km against mean speed per family across its parameter
==================== ===================================================================

``paired.csv`` carries the power analysis of every difference (the SD of the per-seed
differences, the CI half-width, the seeds needed for a target half-width and their cost in
core-hours: :func:`~scalenet_sim.evaluation.stats.paired_differences`); the frontier files exist
when the sweep runs an agent over keyword-argument values (``lattice-cv?time_gap=1.0``, …).

The x axis of the density plots is the requested ``vehicles_density``; a sweep without a density
axis is drawn against the measured density (veh/km/lane) instead.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from scalenet_sim.evaluation.metrics import METRICS
from scalenet_sim.evaluation.stats import (
    frontier_areas,
    frontier_points,
    paired_differences,
    summarize,
)
from scalenet_sim.evaluation.store import parse_row, read_valid_episodes

__all__ = [
    "TABLE_METRICS",
    "format_ci",
    "power_targets",
    "read_summary",
    "summary_table",
    "write_report",
]

#: The metrics of the report's main table and of the CLI's summary.
TABLE_METRICS = (
    "collided",
    "near_misses_per_km",
    "false_safe_rate",
    "mean_speed",
    "min_ttc",
    "min_headway",
    "jerk_rms",
    "hard_brakes",
    "lane_changes_per_km",
    "pred_rmse_4s",
    "measured_density",
)
_PAIRED_METRICS = (
    "collided",
    "near_misses_per_km",
    "false_safe_rate",
    "unsafe_decision_rate",
    "mean_speed",
    "min_ttc",
    "jerk_rms",
    "pred_rmse_4s",
)


def format_ci(mean: float, low: float, high: float, digits: int = 2) -> str:
    """``mean [low, high]`` (``–`` for an undefined mean)."""
    if mean is None or not math.isfinite(mean):
        return "–"
    if not (math.isfinite(low) and math.isfinite(high)) or low == high:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def summary_table(summary: Sequence[dict[str, Any]], metrics: Sequence[str] = TABLE_METRICS) -> str:
    """A Markdown table: one line per (env, agent, density), one column per metric."""
    present = [m for m in metrics if any(r["metric"] == m for r in summary)]
    cells: dict[tuple[str, str, str], dict[str, dict[str, Any]]] = {}
    for row in summary:
        cells.setdefault((row["env"], row["agent"], row["density"]), {})[row["metric"]] = row
    header = ["env", "agent", "density", "finished", "failed"]
    for name in present:
        unit = METRICS[name].unit if name in METRICS else ""
        label = "collision rate" if name == "collided" else name
        header.append(f"{label} [{unit}]" if unit not in ("", "1", "-") else label)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (env, agent, density), by_metric in cells.items():
        first = next(iter(by_metric.values()))
        line = [env, agent, density or "own", str(first["finished"]), str(first["failed"])]
        for name in present:
            r = by_metric.get(name)
            line.append(format_ci(r["mean"], r["ci_low"], r["ci_high"]) if r else "–")
        lines.append("| " + " | ".join(line) + " |")
    return "\n".join(lines)


def read_summary(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The rows of a ``summary.csv``, numbers parsed."""
    with Path(path).open(newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        for column in ("n", "finished", "failed"):
            row[column] = int(row[column])
        for column in ("mean", "ci_low", "ci_high"):
            row[column] = float(row[column]) if row[column] else math.nan
    return rows


def _write_csv(path: Path, rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> None:
    temporary = path.with_name(path.name + ".tmp")
    with temporary.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(columns), lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
    os.replace(temporary, path)


def _x(density: str, summary_by: dict, key: tuple[str, str, str]) -> float:
    if density:
        return float(density)
    measured = summary_by.get((*key, "measured_density"))
    return float(measured["mean"]) if measured else math.nan


def _plot_vs_density(
    summary: Sequence[dict[str, Any]], metric: str, ylabel: str, path: Path, title: str
) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in summary if r["metric"] == metric]
    if not rows:
        return None
    by = {(r["env"], r["agent"], r["density"], r["metric"]): r for r in summary}
    envs = list(dict.fromkeys(r["env"] for r in rows))
    agents = list(dict.fromkeys(r["agent"] for r in rows))
    no_axis = all(r["density"] == "" for r in rows)
    fig, axes = plt.subplots(1, len(envs), figsize=(5.2 * len(envs), 3.8), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for agent in agents:
            points = sorted(
                (
                    _x(r["density"], by, (env, agent, r["density"])),
                    r["mean"],
                    r["ci_low"],
                    r["ci_high"],
                )
                for r in rows
                if r["env"] == env and r["agent"] == agent
            )
            points = [p for p in points if math.isfinite(p[0]) and math.isfinite(p[1])]
            if not points:
                continue
            x, mean, low, high = (np.array(v, float) for v in zip(*points, strict=True))
            (line,) = ax.plot(x, mean, marker="o", label=agent)
            ax.fill_between(x, low, high, color=line.get_color(), alpha=0.18, linewidth=0)
        ax.set_title(env)
        ax.set_xlabel("measured density [veh/km/lane]" if no_axis else "vehicles_density")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    if axes[0][0].get_legend_handles_labels()[0]:  # an env without finite points has none
        axes[0][0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_ttc(rows: Sequence[dict[str, Any]], path: Path, cap: float) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    finished = [
        r for r in rows if r.get("status") == "ok" and math.isfinite(r.get("min_ttc", math.nan))
    ]
    if not finished:
        return None
    envs = list(dict.fromkeys(r["env"] for r in finished))
    agents = list(dict.fromkeys(r["agent"] for r in finished))
    fig, axes = plt.subplots(1, len(envs), figsize=(5.2 * len(envs), 3.8), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for agent in agents:
            values = np.sort(
                [r["min_ttc"] for r in finished if r["env"] == env and r["agent"] == agent]
            )
            if values.size:
                ax.step(
                    values, np.arange(1, values.size + 1) / values.size, where="post", label=agent
                )
        ax.set_xlim(0, cap * 1.04)  # the jump at the cap stays visible
        ax.set_title(env)
        ax.set_xlabel(f"minimum TTC per episode [s] (capped at {cap:g} s)")
        ax.set_ylabel("fraction of episodes ≤ x")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Distribution of the minimum time-to-collision, all densities", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plots(
    folder: Path, summary: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]], cap: float
) -> dict[str, Path | None]:
    return {
        "collision_rate.png": _plot_vs_density(
            summary, "collided", "collision rate", folder / "collision_rate.png",
            "Collision rate per episode (95 % Wilson CI)",
        ),
        "speed.png": _plot_vs_density(
            summary, "mean_speed", "mean speed [m/s]", folder / "speed.png",
            "Mean ego speed (95 % bootstrap CI)",
        ),
        "prediction_rmse.png": _plot_vs_density(
            summary, "pred_rmse_4s", "RMSE at 4 s [m]", folder / "prediction_rmse.png",
            "RMSE at 4 s of the predictions given to the agent (95 % bootstrap CI)",
        ),
        "ttc.png": _plot_ttc(rows, folder / "ttc.png", cap),
    }  # fmt: skip


def _plot_frontier(rows: Sequence[dict[str, Any]], path: Path) -> Path | None:
    """Near misses per km against mean speed: a line per agent family, a panel per cell."""
    frontiers = frontier_points(rows)
    if not frontiers:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scalenet_sim.evaluation.config import parse_agent_spec

    cells = list(dict.fromkeys((env, density) for env, density, _ in frontiers))
    fig, axes = plt.subplots(1, len(cells), figsize=(5.2 * len(cells), 4.0), squeeze=False)
    for ax, (env, density) in zip(axes[0], cells, strict=True):
        for (e, d, family), specs in frontiers.items():
            if (e, d) != (env, density):
                continue
            points = []
            for spec, by_seed in specs.items():
                xs = np.array([p["x"] for p in by_seed.values()], float)
                ys = np.array([p["y"] for p in by_seed.values()], float)
                label = "&".join(f"{k}={v}" for k, v in parse_agent_spec(spec)[1].items())
                points.append((np.nanmean(xs), np.nanmean(ys), label))
            points.sort()
            x, y = (np.array([p[i] for p in points], float) for i in (0, 1))
            (line,) = ax.plot(x, y, marker="o", label=family)
            for px, py, label in points:
                ax.annotate(label, (px, py), fontsize=6, color=line.get_color(),
                            xytext=(3, 3), textcoords="offset points")  # fmt: skip
        ax.set_title(f"{env}, density {density or 'own'}")
        ax.set_xlabel("mean speed [m/s]")
        ax.set_ylabel("near misses per km")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Safety–efficiency frontiers (means over the episodes of each parameter value)",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _frontier_lines(areas: Sequence[dict[str, Any]], written: dict[str, Path]) -> list[str]:
    """The frontier plot and the areas between every two families' frontiers."""
    if not areas and "frontier.png" not in written:
        return []
    lines = [
        "## Safety–efficiency frontiers",
        "",
        "Each agent family (one agent name swept over a parameter, `NAME?KEY=VALUE`) is a curve "
        "of near misses per km against mean speed across its parameter values. The area "
        "between two families' curves is ∫ (B − A) d(speed) over the speed range both cover "
        "(negative: B has fewer near misses at the same speed), with a 95 % paired bootstrap "
        "CI over seeds; `mean gap` is the area over that range's width.",
        "",
    ]
    if "frontier.png" in written:
        lines += ["![frontier.png](frontier.png)", ""]
    if areas:
        lines += [
            "| env | density | A | B | n | area [95 % CI] | speed range [m/s] | mean gap [1/km] |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in areas:
            interval = format_ci(r["area"], r["ci_low"], r["ci_high"])
            lines.append(
                f"| {r['env']} | {r['density'] or 'own'} | {r['family_a']} | {r['family_b']} | "
                f"{r['n']} | {interval} | {_number_text(r['x_low'])}–{_number_text(r['x_high'])} "
                f"| {_number_text(r['mean_gap'], 3)} |"
            )
        lines.append("")
    return lines


def _metric_table() -> str:
    lines = ["| metric | unit | group | definition |", "|---|---|---|---|"]
    for metric in METRICS.values():
        doc = metric.doc.replace("|", "\\|")  # a pipe would end the table cell
        lines.append(f"| `{metric.name}` | {metric.unit} | {metric.group} | {doc} |")
    return "\n".join(lines)


def write_report(directory: str | os.PathLike[str]) -> dict[str, Path]:
    """Rebuild ``summary.csv``, ``paired.csv``, ``report.md`` and the plots of a sweep folder.

    Args:
        directory: a folder written by :func:`~scalenet_sim.evaluation.run_sweep`.

    Returns:
        The files written, by name.

    Damaged or duplicated rows of ``episodes.csv``, and rows of another sweep config, are left out
    with a warning (:func:`~scalenet_sim.evaluation.store.read_valid_episodes`); the file is not
    changed (the next ``sweep`` run moves them aside and reruns their episodes).

    Raises:
        FileNotFoundError: the folder has no ``episodes.csv``.
    """
    folder = Path(directory)
    saved, rows = _read_sweep(folder)
    config = saved.get("config", {})
    seed = int(config.get("seed", 0))
    summary = summarize(rows, seed=seed)
    paired = paired_differences(rows, seed=seed, power=power_targets(config))
    written = _write_tables(folder, summary, paired)
    areas = frontier_areas(rows, seed=seed)
    if areas:
        _write_csv(folder / "frontier.csv", areas, _FRONTIER_COLUMNS)
        written["frontier.csv"] = folder / "frontier.csv"
    plotting = importlib.util.find_spec("matplotlib") is not None  # the tables need no plots
    plots: dict[str, Path | None] = {}
    if plotting:
        plots = _plots(folder, summary, rows, float(config.get("time_cap", 10.0)))
        plots["frontier.png"] = _plot_frontier(rows, folder / "frontier.png")
    written.update({k: v for k, v in plots.items() if v is not None})

    failed = [r for r in rows if r.get("status") != "ok"]
    lines = [
        *_header_lines(folder, saved, rows, failed),
        summary_table(summary),
        "",
        *_failed_lines(failed),
        *_paired_lines(paired),
        *_frontier_lines(areas, written),
        *_plot_lines(folder, written, plotting),
        "",
        "## Metric definitions",
        "",
        _metric_table(),
        "",
    ]
    report = folder / "report.md"
    temporary = report.with_name("report.md.tmp")
    temporary.write_text("\n".join(lines), encoding="utf-8")
    os.replace(temporary, report)
    written["report.md"] = report
    return written


def _read_sweep(folder: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``(config.json's content, the valid rows of episodes.csv)``, rows in report order."""
    episodes_path = folder / "episodes.csv"
    if not episodes_path.is_file():
        raise FileNotFoundError(f"{folder} holds no episodes.csv (is it a sweep's --out folder?)")
    saved: dict[str, Any] = {}
    if (folder / "config.json").is_file():
        saved = json.loads((folder / "config.json").read_text())
    config = saved.get("config", {})
    expected_hash = saved.get("config_hash")

    def belongs(row: dict[str, Any]) -> str | None:
        if expected_hash and row["config_hash"] != expected_hash:
            return f"config_hash {row['config_hash']!r} is not this sweep's {expected_hash!r}"
        return None

    rows = [parse_row(r) for r in read_valid_episodes(episodes_path, belongs=belongs)]
    agent_order = {a: i for i, a in enumerate(config.get("agents", []))}
    rows.sort(key=lambda r: (r["env"], agent_order.get(r["agent"], len(agent_order)), r["episode"]))
    return saved, rows


_SUMMARY_COLUMNS = (
    "env", "agent", "density", "metric", "unit", "aggregate", "n", "mean", "ci_low", "ci_high",
    "finished", "failed",
)  # fmt: skip
_PAIRED_COLUMNS = (
    "env", "density", "agent_a", "agent_b", "metric", "n", "mean_diff", "ci_low", "ci_high",
    "sd", "half_width", "target_width", "n_needed", "wall_s_per_pair", "core_hours_needed",
)  # fmt: skip


_FRONTIER_COLUMNS = (
    "env", "density", "family_a", "family_b", "n", "area", "ci_low", "ci_high", "x_low", "x_high",
    "mean_gap",
)  # fmt: skip


def power_targets(config: dict[str, Any]) -> dict[str, Any]:
    """The power analysis's targets from a sweep's config dict.

    Their defaults where it has none (a config.json written before they existed).
    """
    return {
        "width": float(config.get("power_width", 0.05)),
        "widths": dict(config.get("power_widths") or {}),
        "relative": float(config.get("power_relative", 0.1)),
    }


def _write_tables(
    folder: Path, summary: Sequence[dict[str, Any]], paired: Sequence[dict[str, Any]]
) -> dict[str, Path]:
    """``summary.csv`` and ``paired.csv``."""
    _write_csv(folder / "summary.csv", summary, _SUMMARY_COLUMNS)
    _write_csv(folder / "paired.csv", paired, _PAIRED_COLUMNS)
    return {"summary.csv": folder / "summary.csv", "paired.csv": folder / "paired.csv"}


def _header_lines(
    folder: Path,
    saved: dict[str, Any],
    rows: Sequence[dict[str, Any]],
    failed: Sequence[dict[str, Any]],
) -> list[str]:
    """The title, what was swept, the episode counts and versions, and how to read the table."""
    config = saved.get("config", {})
    densities = ", ".join(map(str, config.get("densities", []))) or "each env’s own traffic"
    return [
        f"# Sweep `{config.get('name', folder.name)}`",
        "",
        f"- config hash `{saved.get('config_hash', '?')}` (config.json); "
        f"envs {', '.join(config.get('envs', {}))}; agents {', '.join(config.get('agents', []))}; "
        f"densities {densities}; "
        f"{config.get('episodes', '?')} episodes per cell; seed {int(config.get('seed', 0))}",
        f"- episodes: {len(rows)} recorded, {len(rows) - len(failed)} finished, "
        f"**{len(failed)} failed**",
        f"- versions: scalenet-sim {saved.get('scalenet_sim_version', '?')}, highway-env "
        f"{saved.get('highway_env_version', '?')}, gymnasium {saved.get('gymnasium_version', '?')}",
        "",
        "Means with 95 % bootstrap confidence intervals over the episodes of each cell; the "
        "collision rate with its 95 % Wilson interval. Every agent met the same seeds.",
        "",
    ]


def _failed_lines(failed: Sequence[dict[str, Any]], shown: int = 50) -> list[str]:
    """A table of the first ``shown`` failed episodes and the last line of each one's error."""
    if not failed:
        return []
    lines = [
        "## Failed episodes",
        "",
        "| env | agent | density | episode | error |",
        "|---|---|---|---|---|",
    ]
    for r in failed[:shown]:
        error = (r.get("error") or "").strip().splitlines()
        last = error[-1] if error else ""
        lines.append(
            f"| {r['env']} | {r['agent']} | {r['density'] or 'own'} | {r['episode']} | "
            f"{last.replace('|', '/')} |"
        )
    if len(failed) > shown:
        lines.append(f"| … | | | | {len(failed) - shown} more in episodes.csv |")
    lines.append("")
    return lines


def _number_text(value: float, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if value is not None and math.isfinite(value) else "–"


def _paired_lines(paired: Sequence[dict[str, Any]]) -> list[str]:
    """A table of the paired differences of the :data:`_PAIRED_METRICS`, with their power."""
    shown = [p for p in paired if p["metric"] in _PAIRED_METRICS]
    if not shown:
        return []
    lines = [
        "## Paired differences (B − A, same seeds) and power",
        "",
        "`sd`: standard deviation of the per-seed differences; `±` the half-width of the 95 % CI "
        "now; `target ±` the half-width wanted (the sweep's `power_width` for rates and "
        "fractions, `power_widths` per metric, else `power_relative` × A's mean); `seeds "
        "needed` ⌈(1.96 · sd / target)²⌉ paired seeds, each run by both agents; `core-hours` "
        "that many seeds × the measured wall time of A's and B's episodes (wall_s). – where "
        "no variation was observed (sd 0: no estimate) or no target applies.",
        "",
        "| env | density | A | B | metric | n | B − A [95 % CI] | sd | ± | target ± "
        "| seeds needed | core-hours |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in shown:
        interval = format_ci(p["mean_diff"], p["ci_low"], p["ci_high"])
        needed = p.get("n_needed", math.nan)
        lines.append(
            f"| {p['env']} | {p['density'] or 'own'} | {p['agent_a']} | {p['agent_b']} | "
            f"{p['metric']} | {p['n']} | {interval} | {_number_text(p.get('sd', math.nan), 3)} "
            f"| {_number_text(p.get('half_width', math.nan), 3)} "
            f"| {_number_text(p.get('target_width', math.nan), 3)} "
            f"| {_number_text(needed, 0)} "
            f"| {_number_text(p.get('core_hours_needed', math.nan), 1)} |"
        )
    lines.append("")
    return lines


def _plot_lines(folder: Path, written: dict[str, Path], plotting: bool) -> list[str]:
    """The plots (or why there are none) and links to the sweep's videos."""
    lines = ["## Plots", ""]
    if not plotting:
        lines.append("(no plots: matplotlib is not installed; pip install matplotlib)")
    for name in ("collision_rate.png", "speed.png", "prediction_rmse.png", "ttc.png"):
        if name in written:
            lines.append(f"![{name}]({name})")
    videos = sorted((folder / "videos").glob("*.gif")) if (folder / "videos").is_dir() else []
    if videos:
        lines += ["", "## Videos", ""] + [f"- [{v.name}](videos/{v.name})" for v in videos]
    return lines
