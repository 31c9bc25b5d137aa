"""RL training speed with graph + SCALE-Net predictions against the bare simulator, as ratios.

Every ratio is measured inside one run, so machine load hits both sides alike:

- PPO ``learn`` steps/s (SB3 PPO; highway-env's MLP on Kinematics for the bare env, the graph +
  predictions extractor of :mod:`agents.rl_config` for the wrapped one) — bare
  ``highway-fast-v0`` against ``scalenet_sim/highway-fast-v0`` with SCALE-Net (its 5 Hz
  simulation, the inner observation skipped, prediction batched by :class:`envs.vector.
  ScaleNetVecEnv`), at ``n_envs`` = 1 and with 2 subprocess envs;
- plain random-action stepping of the same two envs (one env, per-env prediction);
- a wrapped step against a bare ``highway-v0`` step with 50 vehicles
  (``benchmarks/wrapper_overhead.py``'s alternating measurement).

Writes ``results/rl_speed.json`` and ``results/rl_speed.png``; ``--quick`` runs in under two
minutes (few steps: indicative only).

    python benchmarks/rl_speed.py [--quick]
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import highway_env  # noqa: F401  (registers the bare ids)
import numpy as np
import torch

import scalenet_sim  # noqa: F401  (registers the wrapped ids)

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))

WRAPPED_KWARGS = {"predictor": "scalenet", "inner_observation": False}


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def make_bare(seed: int = 0) -> gym.Env:
    """Bare highway-fast-v0 (Kinematics)."""
    env = gym.make("highway-fast-v0")
    env.reset(seed=seed)
    return env


def make_wrapped(seed: int = 0) -> gym.Env:
    """scalenet_sim/highway-fast-v0 with SCALE-Net, the inner observation skipped."""
    env = gym.make("scalenet_sim/highway-fast-v0", **WRAPPED_KWARGS)
    env.reset(seed=seed)
    return env


def _venv(wrapped: bool, n_envs: int):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from envs.vector import ScaleNetVecEnv

    makers = [functools.partial(make_wrapped if wrapped else make_bare, i) for i in range(n_envs)]
    venv = SubprocVecEnv(makers) if n_envs > 1 else DummyVecEnv(makers)
    return ScaleNetVecEnv(venv) if wrapped else venv


def ppo_steps_per_s(wrapped: bool, n_envs: int, steps: int) -> float:
    """PPO ``learn`` steps/s (all envs together), the env construction not timed."""
    from stable_baselines3 import PPO

    from agents.rl_config import ALGO_SETTINGS, policy_kwargs

    venv = _venv(wrapped, n_envs)
    per_env = max(int(ALGO_SETTINGS["ppo"]["n_steps"]) // n_envs, 32)
    settings = {**ALGO_SETTINGS["ppo"], "n_steps": per_env}
    if wrapped:
        model = PPO("MultiInputPolicy", venv, policy_kwargs=policy_kwargs("graph+predictions"),
                    seed=0, device="cpu", verbose=0, **settings)  # fmt: skip
    else:
        model = PPO("MlpPolicy", venv, seed=0, device="cpu", verbose=0, **settings)
    started = time.perf_counter()
    model.learn(total_timesteps=steps)
    elapsed = time.perf_counter() - started
    venv.close()
    return model.num_timesteps / elapsed


def stepping(steps: int) -> dict:
    """Random-action steps, the two envs alternated step by step."""
    bare, wrapped = make_bare(), make_wrapped()
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {"bare": [], "wrapped": []}
    for i in range(steps):
        action = int(rng.integers(0, 5))
        for name, env in (("bare", bare), ("wrapped", wrapped)):
            started = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action)
            times[name].append((time.perf_counter() - started) * 1e3)
            if terminated or truncated:
                env.reset(seed=i)
    out = {f"{k}_step_ms": statistics.median(v) for k, v in times.items()}
    out["ratio_steps_per_s"] = out["bare_step_ms"] / out["wrapped_step_ms"]
    out["simulation_frequency_wrapped"] = wrapped.unwrapped.config["simulation_frequency"]
    out["steps"] = steps
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ratios = {name: r["ratio"] for name, r in result["ratios"].items()}
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.barh(list(ratios), list(ratios.values()), color="C0")
    for goal, style in ((0.8, "--"), (0.85, ":"), (1.0, "-")):
        ax.axvline(goal, color="k", ls=style, lw=0.8)
    ax.set_xlabel("wrapped / bare speed (higher is better)")
    ax.set_title(f"{result['cpu']} ({'quick' if result['quick'] else 'full'} run)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="few steps, < 2 minutes")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "rl_speed.json")
    parser.add_argument("--plot", type=Path, default=ROOT / "results" / "rl_speed.png")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    ppo_steps = 256 if args.quick else 4096
    started = time.time()
    result: dict = {"cpu": cpu_model(), "quick": args.quick, "threads": args.threads}
    result["ppo"] = {}
    for n_envs in (1, 2):
        bare = ppo_steps_per_s(False, n_envs, ppo_steps)
        wrapped = ppo_steps_per_s(True, n_envs, ppo_steps)
        result["ppo"][f"n_envs={n_envs}"] = {
            "bare_steps_per_s": bare, "wrapped_steps_per_s": wrapped, "steps": ppo_steps,
        }  # fmt: skip
        print(f"PPO n_envs={n_envs}: bare {bare:.1f}, wrapped {wrapped:.1f} steps/s", flush=True)
    result["stepping"] = stepping(40 if args.quick else 600)
    print("stepping", json.dumps(result["stepping"]), flush=True)
    from wrapper_overhead import overhead

    result["highway_v0_50"] = overhead("highway-v0", {"vehicles_count": 50},
                                       8 if args.quick else 60, "scalenet")  # fmt: skip
    print("highway-v0 50 vehicles", json.dumps(result["highway_v0_50"]), flush=True)
    ppo = result["ppo"]
    result["ratios"] = {
        "PPO learn, n_envs=1": {
            "ratio": ppo["n_envs=1"]["wrapped_steps_per_s"] / ppo["n_envs=1"]["bare_steps_per_s"],
            "target": ">= 0.8",
        },
        "PPO learn, 2 subprocess envs": {
            "ratio": ppo["n_envs=2"]["wrapped_steps_per_s"] / ppo["n_envs=2"]["bare_steps_per_s"],
            "target": ">= 0.8",
        },
        "random stepping, highway-fast": {
            "ratio": result["stepping"]["ratio_steps_per_s"], "target": ">= 0.85",
        },
        "highway-v0 50 vehicles, bare/wrapped step": {
            "ratio": 1.0 / result["highway_v0_50"]["ratio"], "target": ">= 1/1.05",
        },
    }  # fmt: skip
    result["wall_s"] = time.time() - started
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    plot(result, args.plot)
    print(json.dumps(result["ratios"], indent=1))


if __name__ == "__main__":
    main()
