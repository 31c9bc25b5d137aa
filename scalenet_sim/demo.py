"""The README's first command: one real highway-env scene through the graph and the predictors."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from scalenet_sim.graph import build_scene_graph, positions_to_frame
from scalenet_sim.predictors import Predictor, load_predictor

__all__ = ["DemoResult", "run_demo"]


@dataclass(frozen=True)
class DemoResult:
    """What the demo measured: per predictor, ADE and FDE [m].

    Both are over the vehicles it predicted that stayed observed for the 4 s (NaN if none did).
    """

    vehicles_in_graph: int
    predicted: int
    ade: dict[str, float]
    fde: dict[str, float]
    latency_ms: dict[str, float]


def _predictor(name: str) -> tuple[Predictor, str]:
    try:
        return load_predictor(name), ""
    except FileNotFoundError:
        return load_predictor(name, pretrained=False), " (untrained: no checkpoint shipped yet)"


def run_demo(
    predictors: Sequence[str] = ("cv", "scalenet"),
    vehicles: int = 50,
    density: float = 1.0,
    seed: int = 0,
    out: TextIO | None = None,
) -> DemoResult:
    """Record 3.5 s of highway-v0, predict 4 s with each predictor, simulate, and score.

    Args:
        predictors: names or checkpoint paths for :func:`load_predictor`.
        vehicles: highway-env ``vehicles_count``.
        density: highway-env ``vehicles_density``.
        seed: reset seed.
        out: where to print the report (nothing is printed when None).
    """
    if isinstance(vehicles, bool) or not isinstance(vehicles, int) or vehicles < 1:
        raise ValueError(f"vehicles (highway-env vehicles_count) must be >= 1; got {vehicles!r}")
    if (
        isinstance(density, bool)
        or not isinstance(density, int | float)
        or not math.isfinite(density)
        or density <= 0
    ):
        raise ValueError(
            f"density (highway-env vehicles_density) must be a positive number; got {density!r}"
        )
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the highway-env ids)

    from envs.scene import record_scene

    def say(text: str = "") -> None:
        if out is not None:
            print(text, file=out)

    env = gym.make(
        "highway-v0",
        config={
            "simulation_frequency": 10,  # [Hz] 5 frames per 0.5 s policy step
            "policy_frequency": 2,  # [Hz]
            "vehicles_count": vehicles,
            "vehicles_density": density,
            "duration": 60,  # [s]
        },
    )
    env.reset(seed=seed)
    loaded = [(name, *_predictor(name)) for name in predictors]
    # 8 history rows on the 0.5 s grid, then 8 more rows of ground truth.
    states, valid, ego, _ = record_scene(env, steps=16)
    env.close()
    history, history_valid = states[:8], valid[:8]
    graph = build_scene_graph(history, history_valid, ego=ego, radius=50.0)
    in_graph = graph.valid[-1]
    say(
        f"highway-v0, seed {seed}: {valid.shape[1]} vehicles seen, {int(in_graph.sum())} within "
        f"50 m of the ego at t = 3.5 s (the ego is slot {ego})"
    )
    say(
        f"graph: nodes {graph.nodes.shape}, edges {graph.edges.shape}, "
        f"ego-frame nodes at the last step:"
    )
    for n in np.flatnonzero(in_graph)[:6]:
        x, y, vx, vy, heading = graph.nodes[-1, n]
        say(
            f"  vehicle {n:3d}: x {x:7.2f} m  y {y:6.2f} m  vx {vx:6.2f} m/s  vy {vy:5.2f} m/s  "
            f"heading {heading:+.3f} rad"
        )
    # Ground truth in the last-step ego frame, for vehicles observed over the whole future.
    truth = positions_to_frame(states[8:, :, :2], history[-1, ego]).transpose(1, 0, 2)  # [N, 8, 2]
    ade, fde, latency = {}, {}, {}
    predicted = 0
    for name, predictor, note in loaded:
        start = time.perf_counter()
        prediction = predictor.predict(history, history_valid, ego=ego)
        latency[name] = (time.perf_counter() - start) * 1e3
        scored = prediction.valid & valid[8:].all(axis=0)
        predicted = int(scored.sum())
        say(
            f"{name}{note}: predicted {int(prediction.valid.sum())} vehicles in "
            f"{latency[name]:.1f} ms"
        )
        for n in np.flatnonzero(scored)[:3]:
            say(
                f"  vehicle {n:3d}: predicted +1 s {_xy(prediction.future[n, 1])}, "
                f"+4 s {_xy(prediction.future[n, 7])}; truth +4 s {_xy(truth[n, 7])}"
            )
        if predicted == 0:
            ade[name] = fde[name] = float("nan")
            say("  no predicted vehicle stayed observed for the next 4 s: nothing to score")
            continue
        error = np.linalg.norm(prediction.future[scored] - truth[scored], axis=-1)
        ade[name], fde[name] = float(error.mean()), float(error[:, -1].mean())
        say(
            f"  over the {predicted} vehicles observed for the next 4 s: ADE {ade[name]:.2f} m, "
            f"FDE@4s {fde[name]:.2f} m"
        )
    return DemoResult(int(in_graph.sum()), predicted, ade, fde, latency)


def _xy(point: np.ndarray) -> str:
    return f"({point[0]:.1f}, {point[1]:.1f}) m"
