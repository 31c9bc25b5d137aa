"""scalenet-sim: SCALE-Net trajectory prediction for highway-env agents.

The core of the package (graphs, models, predictors) needs only numpy and torch; the Gymnasium
layer lives in :mod:`envs`, the agents in :mod:`agents`.
"""

from __future__ import annotations

from scalenet_sim._version import __version__
from scalenet_sim.graph import SceneGraph, build_scene_graph, build_scene_graph_batch
from scalenet_sim.predictors import Prediction, Predictor, load_predictor


def _register_envs() -> None:
    # String entry points only: registering imports gymnasium, not highway-env, envs or agents.
    from scalenet_sim.gym_ids import register_envs

    register_envs()


_register_envs()

__all__ = [
    "Prediction",
    "Predictor",
    "SceneGraph",
    "__version__",
    "build_scene_graph",
    "build_scene_graph_batch",
    "load_predictor",
]
