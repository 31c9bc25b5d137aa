"""Sweep throughput: episodes per minute with 1 and 2 local workers, and Ray against the local pool.

Runs one fixed sweep (the ``idm`` agent on highway-v0, 20 vehicles, 30 s episodes) three times
into fresh folders — local pool with 1 worker, local pool with 2, Ray with 2 — and writes
``benchmarks/results/sweep_scaling.json`` and ``.png``. Each wall time is that of the whole
``run_sweep`` call, start-up of the workers (or of Ray) included; ``busy_s`` adds up the episodes'
own wall times, so ``wall_s − busy_s / workers`` is what the pool or Ray cost on top. The load
average before each run is recorded, and ``contended`` flags a measurement in which episodes took
markedly longer in one configuration than in another: other jobs shared the cores.

Targets (issue 6): 2 workers ≥ 1.8× one; Ray ≥ 0.9× the local pool.

    python benchmarks/sweep_scaling.py [--episodes 16]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from scalenet_sim.evaluation import SweepConfig, run_sweep

RESULTS = Path(__file__).resolve().parent / "results"


def measure(config: SweepConfig, workers: int, backend: str) -> dict:
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        results = run_sweep(
            config, out=Path(folder) / "out", workers=workers, backend=backend, progress=False
        )
        wall = time.perf_counter() - started
    episodes = len(results.episodes)
    busy = sum(r["wall_s"] for r in results.episodes)
    return {
        "backend": backend,
        "workers": workers,
        "episodes": episodes,
        "failed": results.failed,
        "wall_s": wall,
        "episodes_per_min": 60.0 * episodes / wall,
        "busy_s": busy,
        "overhead_s": wall - busy / workers,
        "load_average_before": load,
    }


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = result["runs"]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    labels = [
        f"{r['backend']}\n{r['workers']} worker{'s' if r['workers'] > 1 else ''}" for r in runs
    ]
    bars = ax.bar(
        labels, [r["episodes_per_min"] for r in runs], color=["#888", "#1f77b4", "#ff7f0e"]
    )
    for bar, r in zip(bars, runs, strict=True):
        ax.annotate(
            f"{r['episodes_per_min']:.1f}",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            ha="center",
            va="bottom",
            fontsize=9,
        )
    ax.set_ylabel("episodes per minute")
    ax.set_title(
        f"Sweep throughput ({runs[0]['episodes']} idm episodes, highway-v0, 2 cores)\n"
        f"2 workers: {result['speedup_2_workers']:.2f}× one; "
        f"Ray: {result['ray_over_local_2_workers']:.2f}× the local pool",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=16, help="episodes per run")
    parser.add_argument("--out", default=str(RESULTS / "sweep_scaling.json"))
    parser.add_argument("--plot-only", action="store_true", help="redraw the PNG from the JSON")
    args = parser.parse_args()
    out = Path(args.out)
    if args.plot_only:
        plot(json.loads(out.read_text()), out.with_suffix(".png"))
        return
    config = SweepConfig(
        name="scaling",
        envs={"highway-v0": {"vehicles_count": 20, "duration": 30}},
        agents=("idm",),
        episodes=args.episodes,
    )
    runs = [measure(config, 1, "local"), measure(config, 2, "local"), measure(config, 2, "ray")]
    one, two, ray = (r["episodes_per_min"] for r in runs)
    # An episode takes as long on any worker unless other jobs share the cores: then the
    # parallel runs' episodes take longer and the comparison says little.
    per_episode = [r["busy_s"] / r["episodes"] for r in runs]
    contended = max(per_episode) > 1.2 * min(per_episode)
    result = {
        "what": "episodes per minute of one sweep (run_sweep wall time, start-up included)",
        "sweep": config.to_dict(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "runs": runs,
        "speedup_2_workers": two / one,
        "ray_over_local_2_workers": ray / two,
        "targets": {"speedup_2_workers": 1.8, "ray_over_local_2_workers": 0.9},
        "contended": contended,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "sweep"}, indent=2))
    if contended:
        print(
            "warning: episodes took up to "
            f"{max(per_episode) / min(per_episode):.2f}x longer in some runs: other jobs shared "
            "the cores, rerun on an idle machine"
        )
    plot(result, out.with_suffix(".png"))


if __name__ == "__main__":
    main()
