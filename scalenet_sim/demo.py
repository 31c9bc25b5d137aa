"""The README's first command: one real highway-env scene through the graph and the predictors."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from scalenet_sim.frames import Pose
from scalenet_sim.graph import SceneGraph, build_scene_graph
from scalenet_sim.predictors import Prediction, Predictor, load_predictor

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
    _check_traffic(vehicles, density)

    def say(text: str = "") -> None:
        if out is not None:
            print(text, file=out)

    loaded = [(name, *_predictor(name)) for name in predictors]
    states, valid, ego = _record(vehicles, density, seed)
    history, history_valid = states[:8], valid[:8]
    graph = build_scene_graph(history, history_valid, ego=ego, radius=50.0)
    in_graph = graph.valid[-1]
    say(
        f"highway-v0, seed {seed}: {valid.shape[1]} vehicles seen, {int(in_graph.sum())} within "
        f"50 m of the ego at t = 3.5 s (the ego is slot {ego})"
    )
    _say_graph(graph, say)
    # Ground truth in the last-step ego frame, for vehicles observed over the whole future.
    truth_ego = Pose.of(history[-1, ego]).to_frame(states[8:, :, :2]).transpose(1, 0, 2)
    observed = valid[8:].all(axis=0)  # [N] seen at every future step
    ade, fde, latency = {}, {}, {}
    predicted = 0
    for name, predictor, note in loaded:
        start = time.perf_counter()
        prediction = predictor.predict(history, history_valid, ego=ego)
        latency[name] = (time.perf_counter() - start) * 1e3
        say(
            f"{name}{note}: predicted {int(prediction.valid.sum())} vehicles in "
            f"{latency[name]:.1f} ms"
        )
        predicted, ade[name], fde[name] = _score(prediction, truth_ego, observed, say)
    return DemoResult(int(in_graph.sum()), predicted, ade, fde, latency)


def _check_traffic(vehicles: object, density: object) -> None:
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


def _record(vehicles: int, density: float, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    """16 steps of highway-v0 on the 0.5 s grid: 8 of history, then 8 of ground truth."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the highway-env ids)

    from envs.scene import record_scene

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
    states, valid, ego, _ = record_scene(env, steps=16)
    env.close()
    return states, valid, ego


def _say_graph(graph: SceneGraph, say: Callable[[str], None]) -> None:
    say(
        f"graph: nodes {graph.nodes.shape}, edges {graph.edges.shape}, "
        f"ego-frame nodes at the last step:"
    )
    for n in np.flatnonzero(graph.valid[-1])[:6]:
        x, y, vx, vy, heading = graph.nodes[-1, n]
        say(
            f"  vehicle {n:3d}: x {x:7.2f} m  y {y:6.2f} m  vx {vx:6.2f} m/s  vy {vy:5.2f} m/s  "
            f"heading {heading:+.3f} rad"
        )


def _score(
    prediction: Prediction, truth_ego: np.ndarray, observed: np.ndarray, say: Callable[[str], None]
) -> tuple[int, float, float]:
    """Vehicles scored, ADE and FDE@4 s of one prediction against ``truth_ego[N, 8, 2]``."""
    scored = prediction.valid & observed
    predicted = int(scored.sum())
    for n in np.flatnonzero(scored)[:3]:
        say(
            f"  vehicle {n:3d}: predicted +1 s {_xy(prediction.future[n, 1])}, "
            f"+4 s {_xy(prediction.future[n, 7])}; truth +4 s {_xy(truth_ego[n, 7])}"
        )
    if predicted == 0:
        say("  no predicted vehicle stayed observed for the next 4 s: nothing to score")
        return 0, float("nan"), float("nan")
    error = np.linalg.norm(prediction.future[scored] - truth_ego[scored], axis=-1)
    ade, fde = float(error.mean()), float(error[:, -1].mean())
    say(
        f"  over the {predicted} vehicles observed for the next 4 s: ADE {ade:.2f} m, "
        f"FDE@4s {fde:.2f} m"
    )
    return predicted, ade, fde


def _xy(point: np.ndarray) -> str:
    return f"({point[0]:.1f}, {point[1]:.1f}) m"
