"""How much do the driver populations interact? Traffic statistics per preset and density.

For every preset of :mod:`envs.traffic` (``default`` is highway-env's own traffic) and density,
seeded episodes of ``highway-v0`` run through the interacting-traffic factory
(:func:`envs.registration.make_traffic_env`, 5 s warm-up, the ego driven by the ``idm`` agent),
and every simulation frame after the warm-up is recorded. Measured, per preset and density:

- ``lane_changes_per_vehicle_min``: completed lane changes of NPCs per NPC-minute on the road;
- ``cut_ins_per_vehicle_h``: lane changes that end less than 1.5 s (time gap) ahead of the new
  follower, per NPC-hour;
- ``speed_std``: the spread (standard deviation) of NPC speeds at a frame [m/s], averaged;
- ``npc_crashes_per_vehicle_h``: NPCs that crash without the ego, per NPC-hour (a preset that
  piles up is a bad preset);
- ``cv_rmse_{1,2,3,4}s``: constant velocity's error at each horizon [m], over the vehicles
  within 50 m of the ego at each 0.5 s step and on the road for the next 4 s.

    python benchmarks/traffic.py                      # 4 episodes per cell, ≈ 5 min on 2 cores
    python benchmarks/traffic.py --episodes 2 --duration 20
    python benchmarks/traffic.py --reactive-variants   # the reactive preset's choices, ≈ 4 min

Writes ``benchmarks/results/traffic.json`` and ``traffic.png``. ``--reactive-variants`` instead
measures the ``reactive`` preset against itself with one choice changed at a time (a longer
reaction time, no emergency override, no anticipation) at density 2.5, where NPC crashes are
likeliest, and writes ``benchmarks/results/traffic_reactive_variants.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import multiprocessing
import os
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
PRESETS = ("default", "heterogeneous", "aggressive", "reactive")
DENSITIES = (0.75, 1.5, 2.5)
COUNT_AT_DENSITY_1 = 20  # vehicles_count scales with the density (the road stays filled)
CUT_IN_GAP = 1.5  # [s]
HORIZONS = (1.0, 2.0, 3.0, 4.0)  # [s]
RADIUS = 50.0  # [m]


def _episode(args: tuple[str, float, int, float]) -> dict:
    """One episode's counts (summed later): frames after the warm-up, every NPC each frame."""
    preset, density, seed, duration = args
    import torch

    torch.set_num_threads(1)
    import agents
    from agents.base import AGENT_ENV_CONFIG
    from envs.highway import frame_time, on_frames
    from envs.registration import make_traffic_env
    from envs.wrapper import find_wrapper

    config = {
        **AGENT_ENV_CONFIG,
        "vehicles_count": max(1, round(COUNT_AT_DENSITY_1 * density)),
        "vehicles_density": density,
        "duration": duration,
        "policy_frequency": 2,
    }
    env = make_traffic_env("highway-v0", preset, config=config, predictor="cv", warmup_s=5.0)
    agent = agents.load("idm")
    agent.attach(env)
    observation, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    base = env.unwrapped
    history = find_wrapper(env).history
    frames: list[tuple[float, dict]] = []

    def record(now: float) -> None:
        frames.append((now, _snapshot(base, history)))

    record(frame_time(base))
    on_frames(base, record)
    done = False
    while not done:
        observation, _, terminated, truncated, info = env.step(agent.act(observation, info))
        done = terminated or truncated
    env.close()
    return _count(frames, base.config["simulation_frequency"])


def _snapshot(base, history) -> dict:
    ego = base.vehicle
    out = {}
    for vehicle in base.road.vehicles:
        lane = vehicle.lane_index[2] if vehicle.lane_index else -1
        out[history.vehicle_id(vehicle)] = (
            float(vehicle.position[0]), float(vehicle.position[1]), float(vehicle.velocity[0]),
            float(vehicle.velocity[1]), float(vehicle.speed), lane, bool(vehicle.crashed),
            vehicle is ego,
        )  # fmt: skip
    return out


def _count(frames: list[tuple[float, dict]], frequency: float) -> dict:
    """Lane changes, cut-ins, crashes, speed spread and CV errors of one episode's frames."""
    dt = 1.0 / frequency
    counts = {"npc_seconds": 0.0, "lane_changes": 0, "cut_ins": 0, "npc_crashes": 0}
    speed_std = []
    for (_, before), (_, now) in itertools.pairwise(frames):
        npcs = {k: v for k, v in now.items() if not v[7]}
        counts["npc_seconds"] += dt * len(npcs)
        speeds = [v[4] for v in npcs.values()]
        if len(speeds) > 1:
            speed_std.append(float(np.std(speeds)))
        ego_crashed_now = any(v[7] and v[6] for v in now.values())
        for key, state in npcs.items():
            old = before.get(key)
            if old is None:
                continue
            if state[6] and not old[6] and not ego_crashed_now:
                counts["npc_crashes"] += 1
            if state[5] != old[5] and state[5] >= 0 and old[5] >= 0:
                counts["lane_changes"] += 1
                if _time_gap_to_follower(key, state, now) < CUT_IN_GAP:
                    counts["cut_ins"] += 1
    counts["speed_std_sum"] = float(np.sum(speed_std))
    counts["speed_std_frames"] = len(speed_std)
    counts.update(_cv_errors(frames, frequency))
    return counts


def _time_gap_to_follower(key: int, state: tuple, frame: dict) -> float:
    """Time gap [s] of the nearest vehicle behind ``state`` in its (new) lane."""
    behind = [
        (state[0] - v[0], v[4])
        for k, v in frame.items()
        if k != key and v[5] == state[5] and v[0] < state[0]
    ]
    if not behind:
        return math.inf
    distance, speed = min(behind)
    gap = distance - 5.0  # bumper to bumper (highway-env cars are 5 m long)
    return gap / max(speed, 0.1)


def _cv_errors(frames: list[tuple[float, dict]], frequency: float) -> dict:
    per_step = round(0.5 * frequency)
    grid = frames[::per_step]  # every 0.5 s
    squared = {h: [] for h in HORIZONS}
    for i, (_, now) in enumerate(grid):
        ego = next((v for v in now.values() if v[7]), None)
        if ego is None:
            continue
        for key, v in now.items():
            if v[7] or math.hypot(v[0] - ego[0], v[1] - ego[1]) > RADIUS:
                continue
            for h in HORIZONS:
                j = i + round(h / 0.5)
                if j >= len(grid) or key not in grid[j][1]:
                    break
                future = grid[j][1][key]
                dx = future[0] - (v[0] + v[2] * h)
                dy = future[1] - (v[1] + v[3] * h)
                squared[h].append(dx * dx + dy * dy)
    out = {}
    for h in HORIZONS:
        out[f"cv_sq_sum_{h:g}s"] = float(np.sum(squared[h]))
        out[f"cv_n_{h:g}s"] = len(squared[h])
    return out


def _summarise(counts: list[dict]) -> dict:
    total = {k: sum(c[k] for c in counts) for k in counts[0]}
    minutes, hours = total["npc_seconds"] / 60.0, total["npc_seconds"] / 3600.0
    out = {
        "episodes": len(counts),
        "npc_hours": round(hours, 3),
        "lane_changes_per_vehicle_min": total["lane_changes"] / minutes,
        "cut_ins_per_vehicle_h": total["cut_ins"] / hours,
        "npc_crashes_per_vehicle_h": total["npc_crashes"] / hours,
        "speed_std": total["speed_std_sum"] / max(total["speed_std_frames"], 1),
    }
    for h in HORIZONS:
        n = total[f"cv_n_{h:g}s"]
        out[f"cv_rmse_{h:g}s"] = math.sqrt(total[f"cv_sq_sum_{h:g}s"] / n) if n else math.nan
    return out


def _plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [
        ("lane_changes_per_vehicle_min", "lane changes / NPC-min"),
        ("cut_ins_per_vehicle_h", "cut-ins (< 1.5 s) / NPC-h"),
        ("speed_std", "NPC speed spread [m/s]"),
        ("npc_crashes_per_vehicle_h", "NPC crashes / NPC-h"),
        ("cv_rmse_4s", "constant velocity RMSE at 4 s [m]"),
    ]
    fig, axes = plt.subplots(1, len(metrics), figsize=(4 * len(metrics), 3.2))
    width = 0.8 / len(results)
    for ax, (key, label) in zip(axes, metrics, strict=True):
        for i, preset in enumerate(results):
            values = [results[preset][f"{d:g}"][key] for d in DENSITIES]
            ax.bar(np.arange(len(DENSITIES)) + i * width, values, width, label=preset)
        ax.set_xticks(np.arange(len(DENSITIES)) + width, [f"{d:g}" for d in DENSITIES])
        ax.set_xlabel("vehicles_density")
        ax.set_title(label, fontsize=9)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _machine(workers: int) -> str:
    """The machine line of a report."""
    cpu = platform.processor() or platform.machine()
    return f"{cpu}, {os.cpu_count()} cpus, {workers} worker processes"


#: The reactive preset with one of its choices changed (fields of envs.traffic.Population).
REACTIVE_VARIANTS: dict[str, dict] = {
    "reactive": {},
    "reaction 0.5-1.0 s": {"reaction_time": (0.5, 1.0)},
    "no emergency override": {"emergency_braking": (6.0, 6.0)},
    "no anticipation": {"anticipation": 1},
    "neither": {"emergency_braking": (6.0, 6.0), "anticipation": 1},
}


def reactive_variants(episodes: int, duration: float, workers: int, out: Path) -> dict:
    """The reactive preset and its variants at density 2.5 (the same seeds for each)."""
    import dataclasses

    from envs.traffic import PRESETS as POPULATIONS

    base = dataclasses.asdict(POPULATIONS["reactive"])
    tables = {name: {**base, **change} for name, change in REACTIVE_VARIANTS.items()}
    jobs = [
        (tables[name], 2.5, 1000 + episode, duration)
        for name in tables
        for episode in range(episodes)
    ]
    started = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        counts = pool.map(_episode, jobs)
    results = {
        name: _summarise([c for (t, *_), c in zip(jobs, counts, strict=True) if t is tables[name]])
        for name in tables
    }
    payload = {
        "results": results,
        "variants": {name: REACTIVE_VARIANTS[name] for name in tables},
        "reactive": base,
        "settings": {
            "env": "highway-v0 via envs.registration.make_traffic_env, ego: the idm agent",
            "vehicles_density": 2.5,
            "vehicles_count": round(COUNT_AT_DENSITY_1 * 2.5),
            "warmup_s": 5.0,
            "duration_s": duration,
            "seeds": [1000 + e for e in range(episodes)],
        },
        "wall_s": round(time.perf_counter() - started, 1),
        "machine": _machine(workers),
    }
    out.write_text(json.dumps(payload, indent=2) + "\n")
    for name, r in results.items():
        print(
            f"{name:24s} crashes/h {r['npc_crashes_per_vehicle_h']:.2f}  lane changes/min "
            f"{r['lane_changes_per_vehicle_min']:.2f}  CV@4s {r['cv_rmse_4s']:.2f} m"
        )
    print(f"wrote {out} in {payload['wall_s']} s")
    return payload


def main() -> None:
    """Run every cell (in parallel processes) and write the JSON and the figure."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=4, help="seeded episodes per cell")
    parser.add_argument("--duration", type=float, default=40.0, help="[s] after the warm-up")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "traffic.json")
    parser.add_argument(
        "--presets", default=",".join(PRESETS), help=f"comma-separated, of {', '.join(PRESETS)}"
    )
    parser.add_argument(
        "--reactive-variants",
        action="store_true",
        help="measure the reactive preset's variants at density 2.5 instead (see the doc)",
    )
    args = parser.parse_args()
    if args.reactive_variants:
        out = args.out
        if out == ROOT / "results" / "traffic.json":
            out = ROOT / "results" / "traffic_reactive_variants.json"
        reactive_variants(args.episodes, args.duration, args.workers, out)
        return
    presets = tuple(name.strip() for name in args.presets.split(",") if name.strip())
    unknown = sorted(set(presets) - set(PRESETS))
    if unknown or not presets:
        parser.error(f"--presets: unknown {unknown or 'empty list'}; known: {', '.join(PRESETS)}")
    jobs = [
        (preset, density, 1000 + episode, args.duration)
        for preset in presets
        for density in DENSITIES
        for episode in range(args.episodes)
    ]
    started = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    with context.Pool(args.workers) as pool:
        counts = pool.map(_episode, jobs)
    results: dict = {preset: {} for preset in presets}
    for preset in presets:
        for density in DENSITIES:
            cell = [
                c for (p, d, *_), c in zip(jobs, counts, strict=True) if (p, d) == (preset, density)
            ]
            results[preset][f"{density:g}"] = _summarise(cell)
    payload = {
        "results": results,
        "settings": {
            "env": "highway-v0 via envs.registration.make_traffic_env, ego: the idm agent",
            "warmup_s": 5.0,
            "duration_s": args.duration,
            "episodes_per_cell": args.episodes,
            "seeds": [1000 + e for e in range(args.episodes)],
            "vehicles_count": {f"{d:g}": max(1, round(COUNT_AT_DENSITY_1 * d)) for d in DENSITIES},
            "simulation_frequency_hz": 10,
            "policy_frequency_hz": 2,
            "cut_in_time_gap_s": CUT_IN_GAP,
        },
        "wall_s": round(time.perf_counter() - started, 1),
        "machine": _machine(args.workers),
    }
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    _plot(results, args.out.with_suffix(".png"))
    for preset in presets:
        for density in DENSITIES:
            r = results[preset][f"{density:g}"]
            print(
                f"{preset:13s} d={density:<4g} "
                f"lane changes/min {r['lane_changes_per_vehicle_min']:.2f}"
                f"  cut-ins/h {r['cut_ins_per_vehicle_h']:.1f}  crashes/h "
                f"{r['npc_crashes_per_vehicle_h']:.2f}  speed std {r['speed_std']:.2f}"
                f"  CV@4s {r['cv_rmse_4s']:.2f} m"
            )
    print(f"wrote {args.out} and {args.out.with_suffix('.png')} in {payload['wall_s']} s")


if __name__ == "__main__":
    main()
