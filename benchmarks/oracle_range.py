"""What the faster simulation paths cost and buy: the neighbour search and the ranged oracle.

Two measurements, each as ratios inside one run:

- **neighbour search** (:func:`envs.highway.fast_neighbours`, on by default in every wrapped id):
  wrapped steps/s with it and without, on the RL training env and on highway-v0 with 50
  vehicles, and whether the two traces (every vehicle's position and speed, every reward) are
  bit-identical — they must be;
- **ranged oracle** (``oracle_range``): the oracle's look-ahead over only the vehicles within a
  distance of the tracked ones, against the whole road. At every step of seeded episodes of the
  oracle recipe's training env the tracked vehicles (those within the wrapper's radius) are
  simulated 4 s ahead both ways, with the ego holding its action; the position error is reported
  at 1–4 s (RMSE, 99th percentile, maximum, the fraction of exact positions) with the look-ahead's
  cost, and the wrapped env's steps/s with the oracle at each range (random actions).

    python benchmarks/oracle_range.py            # ≈ 5 min beside two trainers
    python benchmarks/oracle_range.py --steps 40 --out /tmp/oracle_range.json

Writes ``benchmarks/results/oracle_range.json`` and ``oracle_range.png``; an existing result is
not replaced unless ``--force``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from rl_speed import cpu_model  # benchmarks/ is on the path of a script run from it

import scalenet_sim  # noqa: F401  (registers the ids)
from agents.rl_config import ORACLE_RANGE, rl_agent_config
from envs.highway import simulate_env_ahead
from envs.wrapper import find_wrapper

ROOT = Path(__file__).resolve().parent
RANGES = (250.0, 150.0, 100.0, 60.0)
HORIZONS = (1.0, 2.0, 3.0, 4.0)


def _training_env(predictor: str, **overrides) -> gym.Env:
    """The oracle recipe's training env (its density ranges and config), with ``predictor``."""
    kwargs = rl_agent_config("dqn-pred-oracle-50k-g95rv").env_kwargs()
    kwargs.pop("oracle_range", None)
    kwargs.update(predictor=predictor, **overrides)
    return gym.make(rl_agent_config("dqn-pred-oracle-50k-g95rv").env_id, **kwargs)


def _roll(env: gym.Env, steps: int, seed: int, trace: bool = False) -> tuple[float, list]:
    """Random actions for ``steps`` steps: (steps/s, per-step arrays of the road when tracing)."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows: list[np.ndarray] = []
    started = time.perf_counter()
    for _ in range(steps):
        _, reward, terminated, truncated, _ = env.step(int(rng.integers(5)))
        if trace:
            vehicles = env.unwrapped.road.vehicles
            rows.append(np.array([[*v.position, v.speed, reward] for v in vehicles]))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - started), rows


def neighbour_search(steps: int) -> list[dict]:
    """Wrapped steps/s with the vectorised neighbour search and without; identical traces."""
    cases = {
        "training env (highway-interactive-fast-v0, 10–30 vehicles)": lambda: _training_env("cv"),
        "highway-v0, 50 vehicles": lambda: gym.make(
            "scalenet_sim/highway-v0", predictor="cv", config={"vehicles_count": 50}
        ),
    }
    out = []
    for label, make in cases.items():
        rates, traces = {}, {}
        for fast in (False, True, False, True):  # interleaved: drift hits both
            env = make()
            find_wrapper(env).fast_neighbours = fast
            rate, rows = _roll(env, steps, seed=7, trace=True)
            rates.setdefault(fast, []).append(rate)
            traces[fast] = rows
        identical = len(traces[True]) == len(traces[False]) and all(
            np.array_equal(a, b) for a, b in zip(traces[True], traces[False], strict=True)
        )
        plain, fast = float(np.mean(rates[False])), float(np.mean(rates[True]))
        out.append(
            {
                "env": label,
                "steps": steps,
                "steps_per_s_highway_env_search": round(plain, 2),
                "steps_per_s_fast_search": round(fast, 2),
                "ratio": round(fast / plain, 3),
                "identical_traces": identical,
            }
        )
        print(out[-1])
    return out


def oracle_errors(episodes: int, steps: int) -> dict:
    """Ranged look-ahead against the whole road's, at every step of seeded episodes.

    The ego idles (keeps its lane and set-point) so that episodes run their length instead of
    ending in the first random crash; the look-ahead holds that action.
    """
    errors = {r: {h: [] for h in HORIZONS} for r in RANGES}
    seconds = {r: 0.0 for r in (None, *RANGES)}
    looks = 0
    for episode in range(episodes):
        env = _training_env("cv")
        env.reset(seed=100 + episode)
        wrapper = find_wrapper(env)
        for _ in range(steps):
            action = 1  # IDLE
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
            base = env.unwrapped
            ego = base.vehicle
            tracked = [
                v
                for v in base.road.vehicles
                if v is not ego and np.linalg.norm(v.position - ego.position) <= wrapper.radius
            ]
            if not tracked:
                continue
            started = time.perf_counter()
            times, exact = simulate_env_ahead(base, tracked, action, 4.0)
            seconds[None] += time.perf_counter() - started
            frames = [int(np.argmin(np.abs(times - h))) for h in HORIZONS]
            for within in RANGES:
                started = time.perf_counter()
                _, ranged = simulate_env_ahead(base, tracked, action, 4.0, within=within)
                seconds[within] += time.perf_counter() - started
                gap = np.linalg.norm(exact - ranged, axis=-1)  # [F+1, K]
                for h, frame in zip(HORIZONS, frames, strict=True):
                    errors[within][h].extend(gap[frame].tolist())
            looks += 1
    table = []
    for within in RANGES:
        row: dict = {
            "range_m": within,
            "look_ahead_cost_vs_whole_road": round(seconds[within] / seconds[None], 3),
        }
        for h in HORIZONS:
            values = np.asarray(errors[within][h])
            row[f"{h:g}s"] = {
                "rmse_m": round(float(np.sqrt(np.mean(values**2))), 4),
                "p99_m": round(float(np.percentile(values, 99)), 4),
                "max_m": round(float(values.max()), 3),
                "exact_fraction": round(float(np.mean(values == 0.0)), 3),
                "positions": int(values.size),
            }
        table.append(row)
        print(row)
    return {
        "episodes": episodes,
        "steps_per_episode": steps,
        "look_aheads": looks,
        "ms_per_look_ahead_whole_road": round(1e3 * seconds[None] / max(looks, 1), 2),
        "ranges": table,
    }


def oracle_speed(steps: int) -> list[dict]:
    """Wrapped steps/s of the oracle recipe's training env at each range (None: whole road)."""
    out = []
    for within in (None, *RANGES):
        env = _training_env("oracle", oracle_range=within)
        rate, _ = _roll(env, steps, seed=3)
        out.append({"range_m": within, "steps_per_s": round(rate, 2)})
        print(out[-1])
    whole = out[0]["steps_per_s"]
    for row in out:
        row["ratio_vs_whole_road"] = round(row["steps_per_s"] / whole, 3)
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for row in result["oracle"]["ranges"]:
        left.plot(
            HORIZONS,
            [row[f"{h:g}s"]["rmse_m"] for h in HORIZONS],
            marker="o",
            label=f"{row['range_m']:g} m",
        )
    left.set(xlabel="horizon [s]", ylabel="RMSE against the whole road [m]", yscale="log")
    left.legend(title="oracle_range")
    speeds = result["oracle_speed"]
    right.bar(
        [("whole road" if r["range_m"] is None else f"{r['range_m']:g} m") for r in speeds],
        [r["steps_per_s"] for r in speeds],
    )
    right.set(ylabel="wrapped steps/s (oracle)", title=result["machine"], xlabel="oracle_range")
    right.title.set_fontsize(8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--steps", type=int, default=25, help="steps per error episode")
    parser.add_argument("--speed-steps", type=int, default=60)
    parser.add_argument("--beside", default="nothing", help="what ran beside it (recorded)")
    parser.add_argument("--out", default=str(ROOT / "results" / "oracle_range.json"))
    parser.add_argument("--force", action="store_true", help="replace an existing result")
    args = parser.parse_args()
    out = Path(args.out)
    if out.exists() and not args.force:
        raise SystemExit(f"{out} exists; pass --force to replace it, or --out another path")
    torch.set_num_threads(1)
    result = {
        "machine": f"{cpu_model()}, {os.cpu_count()} cpus, 1 torch thread",
        "beside": args.beside,
        "oracle_recipe_range_m": ORACLE_RANGE,
        "neighbour_search": neighbour_search(args.speed_steps),
        "oracle": oracle_errors(args.episodes, args.steps),
        "oracle_speed": oracle_speed(args.speed_steps),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    plot(result, out.with_suffix(".png"))
    print(f"wrote {out} and {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
