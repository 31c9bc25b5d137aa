"""Step time with and without ScaleNetObservation, and the wrapper's memory over a long run.

For highway-v0 with 50 and 100 vehicles and highway-fast-v0, a bare env and two wrapped envs
(same config, same seed, the idle action) are stepped *alternately*, one step each, so that
machine load hits all alike; the median step times give the overhead ratios, and the wrapper's
own time is split into history (frame recording + grid sampling), graph and predictor from its
``info``. The wrapped envs differ in the neighbour search only: the default
(:func:`envs.highway.fast_neighbours`, which makes highway-env's own simulation faster, the same
traffic) and highway-env's own loop (``fast_neighbours=False``: what the wrapper itself adds).
Then a 10 000-step wrapped highway-fast-v0 run records the process's resident memory.

    python benchmarks/wrapper_overhead.py            # default predictor: the shipped SCALE-Net
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time
from pathlib import Path

import gymnasium as gym
import highway_env  # noqa: F401
import torch
from rl_speed import cpu_model  # benchmarks/ is on the path of a script run from it

import scalenet_sim  # noqa: F401
from envs.wrapper import find_wrapper

ROOT = Path(__file__).resolve().parent
CASES = {
    "highway-v0, 50 vehicles": ("highway-v0", {"vehicles_count": 50}),
    "highway-v0, 100 vehicles": ("highway-v0", {"vehicles_count": 100}),
    "highway-fast-v0": ("highway-fast-v0", {}),
}


def _config(extra: dict) -> dict:
    return {"simulation_frequency": 10, "policy_frequency": 2, "duration": 1000, **extra}


def _rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        pages = int(handle.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def overhead(base_id: str, extra: dict, steps: int, predictor: str) -> dict:
    bare = gym.make(base_id, config=_config(extra))
    wrapped = gym.make(f"scalenet_sim/{base_id}", predictor=predictor, config=_config(extra))
    plain = gym.make(f"scalenet_sim/{base_id}", predictor=predictor, config=_config(extra))
    find_wrapper(plain).fast_neighbours = False
    bare.reset(seed=0)
    wrapped.reset(seed=0)
    plain.reset(seed=0)
    t_bare, t_wrapped, t_plain = [], [], []
    split = {"history_ms": [], "graph_ms": [], "prediction_ms": []}
    in_range = []
    for _ in range(steps):
        start = time.perf_counter()
        _, _, done_a, trunc_a, _ = bare.step(1)
        t_bare.append((time.perf_counter() - start) * 1e3)
        start = time.perf_counter()
        _, _, done_b, trunc_b, info = wrapped.step(1)
        t_wrapped.append((time.perf_counter() - start) * 1e3)
        start = time.perf_counter()
        _, _, done_c, trunc_c, _ = plain.step(1)
        t_plain.append((time.perf_counter() - start) * 1e3)
        for key in split:
            split[key].append(float(info[key]))
        in_range.append(info["vehicles_in_range"])
        if done_a or trunc_a or done_b or trunc_b or done_c or trunc_c:  # keep the same scene
            bare.reset(seed=len(t_bare))
            wrapped.reset(seed=len(t_bare))
            plain.reset(seed=len(t_bare))
    result = {
        "bare_step_ms": statistics.median(t_bare),
        "wrapped_step_ms": statistics.median(t_wrapped),
        "wrapped_highway_env_search_step_ms": statistics.median(t_plain),
        **{key: statistics.median(v) for key, v in split.items()},
        "vehicles_in_range_median": statistics.median(in_range),
        "steps": steps,
    }
    result["ratio"] = result["wrapped_step_ms"] / result["bare_step_ms"]
    result["ratio_highway_env_search"] = (
        result["wrapped_highway_env_search_step_ms"] / result["bare_step_ms"]
    )
    return result


def memory(steps: int, predictor: str) -> dict:
    env = gym.make("scalenet_sim/highway-fast-v0", predictor=predictor, config=_config({}))
    env.reset(seed=0)
    for _ in range(200):  # warm-up: allocator pools, torch kernels
        env.step(1)
    before = _rss_mb()
    samples = []
    for i in range(steps):
        _, _, terminated, truncated, _ = env.step(1)
        if terminated or truncated:
            env.reset(seed=i)
        if i % 1000 == 0:
            samples.append(_rss_mb())
    after = _rss_mb()
    return {
        "steps": steps,
        "rss_before_mb": before,
        "rss_after_mb": after,
        "growth_mb": after - before,
        "samples_mb": samples,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--predictor", default="scalenet")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--memory-steps", type=int, default=10_000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--beside", default="nothing", help="what ran beside it (recorded)")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "wrapper_overhead.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    result = {
        "predictor": args.predictor,
        "threads": args.threads,
        "machine": cpu_model(),
        "beside": args.beside,
        "cases": {},
    }
    for name, (base_id, extra) in CASES.items():
        result["cases"][name] = overhead(base_id, extra, args.steps, args.predictor)
        print(name, json.dumps(result["cases"][name]), flush=True)
    result["memory"] = memory(args.memory_steps, args.predictor)
    print("memory", json.dumps(result["memory"]))
    targets = {"highway-v0, 50 vehicles": 1.05, "highway-fast-v0": 1.25}
    result["targets"] = {
        name: {
            "ratio": result["cases"][name]["ratio"],
            "target": f"<= {goal}",
            "met": result["cases"][name]["ratio"] <= goal,
            # the wrapper's own cost, without the faster neighbour search it brings
            "ratio_highway_env_search": result["cases"][name]["ratio_highway_env_search"],
            "met_highway_env_search": result["cases"][name]["ratio_highway_env_search"] <= goal,
        }
        for name, goal in targets.items()
    }
    result["targets"]["memory_growth_10k_steps"] = {
        "value_mb": result["memory"]["growth_mb"],
        "target": "< 50 MB",
        "met": result["memory"]["growth_mb"] < 50,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["targets"], indent=1))


if __name__ == "__main__":
    main()
