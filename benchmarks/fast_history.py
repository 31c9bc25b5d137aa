"""What the -fast ids' 5 Hz frames cost the predictions: interpolated against exact histories.

The predictors read the last 3.5 s on a 0.5 s grid. At 10 Hz every grid time is a simulation
frame; highway-fast's 5 Hz frames (0.2 s apart) miss every other grid time (``n − 0.5`` s lies
between the frames at ``n − 0.6`` and ``n − 0.4``), so the wrapper interpolates there
(:class:`envs.history.VehicleHistory`). This script isolates that interpolation from the rest of
a 5 Hz simulation (whose dynamics differ too): in 10 Hz episodes of ``--env`` with the ``idm``
ego, at every 1 Hz decision it gives each predictor the scene twice — with the exact 10 Hz
history, and with the history a 5 Hz wrapper would have had (the 10 Hz frames on the 0.2 s
lattice only, interpolated onto the grid by the same ``VehicleHistory`` code) — and scores both
against the same true futures (the same targets, crashed vehicles left out). It also reports how
far the interpolated grid states are from the exact ones.

    python benchmarks/fast_history.py --episodes 12 --out benchmarks/results/fast_history.json
"""

from __future__ import annotations

import argparse
import json
import time
from collections import deque
from pathlib import Path

import gymnasium as gym
import numpy as np
from rl_speed import cpu_model  # benchmarks/ is on the path of a script run from it

import agents
import scalenet_sim  # noqa: F401  (registers the ids)
from envs.highway import frame_time
from envs.history import VehicleHistory
from envs.wrapper import ScaleNetObservation
from scalenet_sim.frames import Pose
from scalenet_sim.predictors import load_predictor

ROOT = Path(__file__).resolve().parent
LATTICE = 0.2  # [s] highway-fast's frame spacing (5 Hz)
HORIZONS = (1.0, 2.0, 3.0, 4.0)


def wrapper_of(env: gym.Env) -> ScaleNetObservation:
    """The ScaleNetObservation inside ``gym.make``'s wrappers."""
    while not isinstance(env, ScaleNetObservation):
        env = env.env
    return env


def five_hz_history(exact: VehicleHistory, ids: list[int], now: float) -> VehicleHistory:
    """The history a 5 Hz wrapper would hold: ``exact``'s frames on the 0.2 s lattice only."""
    coarse = VehicleHistory(exact.steps, exact.dt, exact.max_gap)
    start = now - exact.horizon
    lattice = np.round(
        np.arange(np.ceil(start / LATTICE - 1e-9), round(now / LATTICE) + 1) * LATTICE, 9
    )
    lattice = lattice[[exact.retained(t) for t in lattice]]
    states, valid = exact.at(ids, lattice)
    for slot, vid in enumerate(ids):
        frames = deque(
            (float(t), states[k, slot].copy()) for k, t in enumerate(lattice) if valid[k, slot]
        )
        if frames:
            coarse._frames[vid] = frames  # the same interpolation code reads them
            coarse._last_seen[vid] = frames[-1][0]
    coarse.now = now
    return coarse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="scalenet_sim/highway-interactive-v0")
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--duration", type=int, default=30)
    parser.add_argument("--predictors", default="cv,vlstm,scalenet")
    parser.add_argument("--out", default=str(ROOT / "results" / "fast_history.json"))
    args = parser.parse_args()
    predictors = {name: load_predictor(name) for name in args.predictors.split(",")}
    agent = agents.load("idm")
    env = gym.make(args.env, predictor="cv", config={**agent.env_config, "duration": args.duration})
    wrapper = wrapper_of(env)
    if wrapper.unwrapped.config["simulation_frequency"] % 10:
        raise SystemExit(f"{args.env} must simulate at a multiple of 10 Hz (grid times on frames)")
    agent.attach(env)
    offsets = wrapper.prediction_times
    sq = {(name, kind): [[] for _ in offsets] for name in predictors for kind in ("10hz", "5hz")}
    grid_error = {"position": [], "speed": [], "heading": []}
    scenes = 0
    started = time.perf_counter()
    for episode in range(args.episodes):
        obs, info = env.reset(seed=episode)
        agent.reset(episode)
        pending: list[tuple] = []
        done = False
        while True:
            base = wrapper.unwrapped
            now = frame_time(base)
            ids = [int(i) for i in info["slot_vehicle_ids"] if i >= 0]
            exact_states, exact_valid = wrapper.history.grid(ids, now)
            coarse = five_hz_history(wrapper.history, ids, now)
            coarse_states, coarse_valid = coarse.grid(ids, now)
            both = exact_valid & coarse_valid
            difference = (coarse_states - exact_states)[both]
            grid_error["position"].extend(np.linalg.norm(difference[:, :2], axis=1).tolist())
            grid_error["speed"].extend(np.linalg.norm(difference[:, 2:4], axis=1).tolist())
            grid_error["heading"].extend(np.abs(np.angle(np.exp(1j * difference[:, 4]))).tolist())
            futures = {}
            for name, predictor in predictors.items():
                futures[(name, "10hz")] = predictor.predict(exact_states, exact_valid, ego=0)
                futures[(name, "5hz")] = predictor.predict(coarse_states, coarse_valid, ego=0)
            pending.append((now, ids, Pose.of(exact_states[-1, 0]), futures))
            scenes += 1
            # score the scenes whose 4 s have passed, against where the vehicles went
            while pending and pending[0][0] + offsets[-1] <= now + 1e-6:
                then, then_ids, pose, then_futures = pending.pop(0)
                truth, truth_valid = wrapper.truth(then_ids, then + offsets)
                crashed = {
                    wrapper.history.vehicle_id(v)
                    for v in base.road.vehicles
                    if getattr(v, "crashed", False)
                }
                keep = np.array([i not in crashed for i in then_ids])
                local = pose.to_frame(truth)
                mask = truth_valid & keep[:, None]
                for (name, kind), prediction in then_futures.items():
                    other = then_futures[(name, "5hz" if kind == "10hz" else "10hz")]
                    rows = prediction.valid & other.valid  # the same targets for both
                    for j in range(len(offsets)):
                        use = rows & mask[:, j]
                        error = prediction.future[use, j] - local[use, j]
                        sq[(name, kind)][j].extend((error**2).sum(axis=1).tolist())
            if done:
                break
            obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
            done = terminated or truncated
    env.close()
    wall = time.perf_counter() - started
    index = {h: round(h / wrapper.dt) - 1 for h in HORIZONS}
    result: dict = {
        "env": args.env,
        "episodes": args.episodes,
        "scenes": scenes,
        "ego": "idm",
        "what": "RMSE of the same predictor, same targets, same truth: exact 10 Hz history vs the "
        "history of 0.2 s frames interpolated onto the 0.5 s grid (as the -fast ids do)",
        "predictors": {},
        "grid_error": {
            key: {
                "rms": float(np.sqrt(np.mean(np.square(v)))) if v else None,
                "p95": float(np.percentile(v, 95)) if v else None,
                "max": float(np.max(v)) if v else None,
                "n": len(v),
            }
            for key, v in grid_error.items()
        },
        "wall_s": round(wall, 1),
        "machine": cpu_model(),
    }
    for name in predictors:
        entry = {}
        for kind in ("10hz", "5hz"):
            entry[kind] = {
                f"rmse_{h:g}s": float(np.sqrt(np.mean(sq[(name, kind)][j])))
                for h, j in index.items()
            }
        entry["targets_at_4s"] = len(sq[(name, "10hz")][index[4.0]])
        entry["ratio_5hz_over_10hz"] = {
            key: entry["5hz"][key] / entry["10hz"][key] for key in entry["10hz"]
        }
        result["predictors"][name] = entry
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
