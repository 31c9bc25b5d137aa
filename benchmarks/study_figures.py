"""The study's headline table and its closed-loop scalability picture, from the sweep's own rows.

Reads ``benchmarks/results/study/highway/episodes.csv`` (``scalenet-sim sweep study``)
and writes, next to it:

* ``headline.md`` — collision rate (Wilson 95 % CI) and mean speed per agent and density, the
  table the README carries;
* ``latency_vs_vehicles.png`` / ``latency_vs_vehicles.json`` — each episode's median predictor
  latency per step against the mean number of vehicles in range in that episode, per predictor
  (the paper's Fig. 5, measured in closed loop), with the binned means.

    python benchmarks/study_figures.py [--study benchmarks/results/study/highway]
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from scalenet_sim.evaluation import wilson_ci

ROOT = Path(__file__).resolve().parent


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return [row for row in csv.DictReader(handle) if row["status"] == "ok"]


def headline(rows: list[dict[str, str]]) -> str:
    """Markdown: collision rate [95 % CI] and mean speed per agent (rows) and density (columns)."""
    agents = list(dict.fromkeys(r["agent"] for r in rows))
    densities = sorted({r["density"] for r in rows}, key=float)
    cells: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
    for row in rows:
        cells[row["agent"], row["density"]].append(row)
    lines = [
        "| agent | " + " | ".join(f"density {d}" for d in densities) + " |",
        "|---|" + "---|" * len(densities),
    ]
    for agent in agents:
        parts = []
        for density in densities:
            cell = cells[agent, density]
            crashes = sum(int(float(r["collided"])) for r in cell)
            _, low, high = wilson_ci(crashes, len(cell))
            speed = np.mean([float(r["mean_speed"]) for r in cell])
            parts.append(f"{crashes}/{len(cell)} [{low:.2f}, {high:.2f}] · {speed:.1f} m/s")
        lines.append(f"| {agent} | " + " | ".join(parts) + " |")
    return "\n".join(lines) + "\n"


def latency(rows: list[dict[str, str]], out: Path) -> dict:
    """Median latency per step against vehicles in range, per predictor; PNG + JSON."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_predictor: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for row in rows:
        if row["predictor"] == "oracle":
            continue  # the oracle simulates the future: not a predictor's cost
        by_predictor[row["predictor"]].append(
            (float(row["vehicles_in_range"]), float(row["pred_latency_median"]))
        )
    edges = np.arange(0, 18, 2.0)
    summary: dict = {}
    fig, ax = plt.subplots(figsize=(6, 4))
    for predictor, points in sorted(by_predictor.items()):
        x, y = np.array(points).T
        ax.plot(x, y, ".", alpha=0.3)
        binned = []
        for lo, hi in itertools.pairwise(edges):
            sel = (x >= lo) & (x < hi)
            if sel.sum() >= 3:
                binned.append(
                    {
                        "vehicles": float((lo + hi) / 2),
                        "ms": float(np.mean(y[sel])),
                        "episodes": int(sel.sum()),
                    }
                )
        summary[predictor] = binned
        ax.plot(
            [b["vehicles"] for b in binned],
            [b["ms"] for b in binned],
            "o-",
            color=ax.lines[-1].get_color(),
            label=predictor,
        )
    ax.set_xlabel("vehicles in range (episode mean)")
    ax.set_ylabel("predictor latency per step [ms] (episode median)")
    ax.set_title("closed-loop predictor cost, study sweep (highway-v0)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "latency_vs_vehicles.png", dpi=110)
    plt.close(fig)
    (out / "latency_vs_vehicles.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main() -> None:
    """Write the headline table and the latency picture."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--study", default=str(ROOT / "results" / "study" / "highway"))
    args = parser.parse_args()
    out = Path(args.study)
    rows = _rows(out / "episodes.csv")
    table = headline(rows)
    (out / "headline.md").write_text(table)
    print(table)
    print(json.dumps(latency(rows, out), indent=1))


if __name__ == "__main__":
    main()
