"""Trajectory data: rollouts on the 0.5 s grid, highway-env generation, NGSIM, scene windows."""

from __future__ import annotations

from scalenet_sim.data.rollout import GRID_DT, Rollout, load_rollout, save_rollout
from scalenet_sim.data.windows import (
    LCL,
    LCR,
    LK,
    MANEUVERS,
    SceneWindows,
    count_windows,
    extract_scene,
    scene_windows,
)

__all__ = [
    "GRID_DT",
    "LCL",
    "LCR",
    "LK",
    "MANEUVERS",
    "Rollout",
    "SceneWindows",
    "count_windows",
    "extract_scene",
    "load_rollout",
    "save_rollout",
    "scene_windows",
]
