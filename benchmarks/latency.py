"""Per-scene prediction latency against the number of vehicles (the paper's Fig. 5, on this CPU).

For N in {1, 2, 5, 10, 20, 50, 100, 200} vehicles (the ego and N − 1 targets, all in range), on one
thread and on all threads, it times:

- ``scalenet``               — SCALE-Net, every vehicle of the scene in one forward pass;
- ``vlstm_per_vehicle``      — V-LSTM as the paper runs it: one forward pass per target vehicle;
- ``vlstm_batched``          — V-LSTM with every target in one pass;
- ``cslstm``                 — CS-LSTM, every target in one pass (its grid is fixed per target);
- ``cv``                     — constant velocity;
- ``scalenet_end_to_end``    — ``Predictor.predict`` on numpy input: validation, graph, model.

The model timings start from prepared scene tensors (the graph is built once per scene, as the
wrapper does), and every model runs under ``torch.inference_mode``. Each point is the median of
``--repeats`` runs after warm-up (the paper measures 20 times); min and max are kept. For each
learned model the matrix-product FLOP count (``model.flops``) and the fraction of this machine's
fp32 GEMM rate that it reaches are reported; the GEMM rate is measured in the same run with the
same thread count (a 1024³ ``torch.mm``). SCALE-Net's time is also split into its EGCN part
(``ScaleNet.interaction``) and the rest.

Writes ``--out`` (JSON) and ``--plot`` (PNG). Run from the repository root::

    python benchmarks/latency.py
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from scalenet_sim.graph import SceneTensors, scene_tensors
from scalenet_sim.models import build_model
from scalenet_sim.predictors import load_predictor

ROOT = Path(__file__).resolve().parent


def gemm_rate(size: int = 1024, repeats: int = 10) -> float:
    """Best fp32 GEMM rate [FLOP/s] of ``torch.mm`` on two ``size²`` matrices."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    for _ in range(3):
        a @ b
    best = min(_time(lambda: a @ b) for _ in range(repeats))
    return 2 * size**3 / best


def _time(fn: Callable[[], object]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def measure(fn: Callable[[], object], repeats: int, warmup: int = 3) -> dict[str, float]:
    """Median / min / max wall time of ``fn`` in milliseconds."""
    with torch.inference_mode():
        for _ in range(warmup):
            fn()
        times = [_time(fn) * 1e3 for _ in range(repeats)]
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times)}


def make_scene(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """N vehicles on a 6-lane road, 3.5 s of constant-speed history, the ego in slot 0."""
    rng = np.random.default_rng(seed)
    t = np.arange(8) * 0.5
    x0 = rng.uniform(-max(40.0, 2.0 * n), max(40.0, 2.0 * n), n)
    x0[0] = 0.0
    speed = rng.uniform(15.0, 30.0, n)
    states = np.zeros((8, n, 5))
    states[..., 0] = x0 + speed * t[:, None]
    states[..., 1] = rng.integers(0, 6, n) * 4.0
    states[..., 2] = speed
    return states, np.ones((8, n), dtype=bool)


def to_tensors(states: np.ndarray, valid: np.ndarray) -> SceneTensors:
    return scene_tensors(
        torch.from_numpy(states[None]),
        torch.from_numpy(valid[None]),
        torch.zeros(1, dtype=torch.int64),
        radius=float("inf"),
    )


def run(ns: list[int], repeats: int, thread_counts: list[int]) -> dict:
    torch.manual_seed(0)
    models = {name: build_model(name).eval() for name in ("scalenet", "vlstm", "cslstm")}
    cv = load_predictor("cv", radius=float("inf"))
    end_to_end = load_predictor("scalenet", pretrained=False, radius=float("inf"))
    end_to_end.model.load_state_dict(models["scalenet"].state_dict())
    rows, gemm = [], {}
    for threads in thread_counts:
        torch.set_num_threads(threads)
        gemm[threads] = gemm_rate()
        for n in ns:
            states, valid = make_scene(n)
            scene = to_tensors(states, valid)
            one_target = []
            for i in range(1, n):
                mask = torch.zeros(1, n, dtype=torch.bool)
                mask[0, i] = True
                one_target.append(mask)
            vlstm = models["vlstm"]

            def per_vehicle(vlstm=vlstm, scene=scene, one_target=one_target) -> None:
                for mask in one_target:
                    vlstm(scene, targets=mask)

            cases = {
                "scalenet": (lambda scene=scene: models["scalenet"](scene), models["scalenet"]),
                "vlstm_per_vehicle": (per_vehicle, vlstm),
                "vlstm_batched": (lambda scene=scene, vlstm=vlstm: vlstm(scene), vlstm),
                "cslstm": (lambda scene=scene: models["cslstm"](scene), models["cslstm"]),
                "cv": (lambda scene=scene: cv.predict_tensors(scene), None),
                "scalenet_end_to_end": (
                    lambda s=states, v=valid: end_to_end.predict(s, v),
                    models["scalenet"],
                ),
                "scalenet_egcn_only": (
                    lambda scene=scene: models["scalenet"].interaction(scene),
                    None,
                ),
            }
            for name, (fn, model) in cases.items():
                row = {"threads": threads, "model": name, "n_vehicles": n, **measure(fn, repeats)}
                if model is not None:
                    flops = model.flops(n)
                    row["flops"] = int(sum(flops.values()))
                    row["flops_by_component"] = flops
                    row["gflop_per_s"] = row["flops"] / row["median_ms"] / 1e6
                    row["gemm_fraction"] = row["gflop_per_s"] * 1e9 / gemm[threads]
                rows.append(row)
                print(
                    f"threads {threads} N {n:3d} {name:20s} {row['median_ms']:9.3f} ms"
                    + (f"  {row['gemm_fraction']:.2f} of GEMM" if "gemm_fraction" in row else ""),
                    flush=True,
                )
    return {"rows": rows, "gemm_flop_per_s": {str(k): v for k, v in gemm.items()}}


def lookup(rows: list[dict], threads: int, model: str, n: int) -> dict:
    key = (threads, model, n)
    return next(r for r in rows if (r["threads"], r["model"], r["n_vehicles"]) == key)


def targets(rows: list[dict], ns: list[int], thread_counts: list[int]) -> dict:
    """The issue's targets, each with the measured value and whether it is met."""
    out: dict[str, dict] = {}
    one = 1 if 1 in thread_counts else thread_counts[0]
    for n, goal in ((10, 0.30), (50, 0.60), (100, 0.60)):
        if n in ns:
            value = lookup(rows, one, "scalenet", n)["gemm_fraction"]
            out[f"scalenet_gemm_fraction_1thread_N{n}"] = {
                "value": value,
                "target": f">= {goal}",
                "met": value >= goal,
            }
    for threads in thread_counts:
        speedups = {}
        for n in ns:
            if n > 1:
                speedups[n] = (
                    lookup(rows, threads, "vlstm_per_vehicle", n)["median_ms"]
                    / lookup(rows, threads, "scalenet", n)["median_ms"]
                )
        if 50 in speedups:
            out[f"speedup_vs_vlstm_per_vehicle_{threads}threads_N50"] = {
                "value": speedups[50],
                "target": ">= 5",
                "met": speedups[50] >= 5,
            }
        if 50 in speedups and 100 in speedups:
            out[f"speedup_grows_50_to_100_{threads}threads"] = {
                "value": [speedups[50], speedups[100]],
                "target": "N=100 > N=50",
                "met": speedups[100] > speedups[50],
            }
        out[f"speedup_by_n_{threads}threads"] = {"value": speedups, "target": "report"}
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    thread_counts = sorted({r["threads"] for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    styles = {1: "-", max(thread_counts): "--"}
    shown = ["scalenet", "vlstm_per_vehicle", "vlstm_batched", "cslstm", "cv"]
    colours = dict(zip(shown, ["C3", "C0", "C9", "C2", "C7"], strict=True))
    for threads in thread_counts:
        for model in shown:
            points = sorted(
                (r["n_vehicles"], r)
                for r in rows
                if r["threads"] == threads and r["model"] == model
            )
            ns = [n for n, _ in points]
            axes[0].plot(
                ns,
                [r["median_ms"] for _, r in points],
                styles.get(threads, ":"),
                marker="o",
                ms=3,
                color=colours[model],
                label=f"{model} ({threads} thr)",
            )
            if model != "cv":
                axes[1].plot(
                    ns,
                    [r["gemm_fraction"] for _, r in points],
                    styles.get(threads, ":"),
                    marker="o",
                    ms=3,
                    color=colours[model],
                    label=f"{model} ({threads} thr)",
                )
    axes[0].set(
        xscale="log",
        yscale="log",
        xlabel="vehicles in the scene N",
        ylabel="latency per scene [ms] (median)",
        title="Per-scene prediction latency",
    )
    axes[1].set(
        xscale="log",
        xlabel="vehicles in the scene N",
        ylabel="fraction of fp32 GEMM rate",
        ylim=(0, 1),
        title="Fraction of this machine's GEMM rate",
    )
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle(result["machine"]["cpu"] + f", torch {result['machine']['torch']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def markdown_table(result: dict) -> str:
    """The README's table: median ms per scene (and SCALE-Net's GEMM fraction) per N and threads."""
    rows = result["rows"]
    lines = [
        "| threads | N | SCALE-Net one pass [ms] | GEMM fraction | V-LSTM per vehicle [ms] | "
        "speed-up | V-LSTM batched [ms] | CS-LSTM [ms] | CV [ms] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for threads in sorted({r["threads"] for r in rows}):
        for n in sorted({r["n_vehicles"] for r in rows}):
            get = {
                m: lookup(rows, threads, m, n)
                for m in ("scalenet", "vlstm_per_vehicle", "vlstm_batched", "cslstm", "cv")
            }
            if n > 1:
                speedup = get["vlstm_per_vehicle"]["median_ms"] / get["scalenet"]["median_ms"]
                per_vehicle = f"{get['vlstm_per_vehicle']['median_ms']:.2f} | {speedup:.1f}×"
            else:  # the ego alone: no vehicle to predict, no pass to run
                per_vehicle = "n/a | n/a"
            lines.append(
                f"| {threads} | {n} | {get['scalenet']['median_ms']:.2f} | "
                f"{get['scalenet']['gemm_fraction']:.2f} | {per_vehicle} | "
                f"{get['vlstm_batched']['median_ms']:.2f} | {get['cslstm']['median_ms']:.2f} | "
                f"{get['cv']['median_ms']:.3f} |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ns", default="1,2,5,10,20,50,100,200")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument(
        "--threads",
        default=f"1,{torch.get_num_threads()}",
        help="comma-separated thread counts (default: 1 and all)",
    )
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "latency.json")
    parser.add_argument("--plot", type=Path, default=ROOT / "results" / "latency.png")
    parser.add_argument(
        "--table",
        type=Path,
        metavar="JSON",
        help="only print the markdown table of an earlier result file",
    )
    args = parser.parse_args()
    if args.table:
        print(markdown_table(json.loads(args.table.read_text())))
        return
    ns = [int(v) for v in args.ns.split(",")]
    thread_counts = sorted({int(v) for v in args.threads.split(",")})
    started = time.time()
    result = run(ns, args.repeats, thread_counts)
    result["targets"] = targets(result["rows"], ns, thread_counts)
    result["machine"] = {
        "cpu": _cpu_name(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": thread_counts,
    }
    result["settings"] = {"ns": ns, "repeats": args.repeats, "wall_s": time.time() - started}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    plot(result, args.plot)
    print(markdown_table(result))
    for name, target in result["targets"].items():
        print(
            f"{name}: {target['value']} (target {target['target']}"
            + (f", met: {target['met']})" if "met" in target else ")")
        )


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


if __name__ == "__main__":
    main()
