"""Scene windows: (start frame, centre vehicle) pairs cut from rollouts, with their labels.

A window is ``history + future`` consecutive frames (8 + 8 by default: 3.5 s observed, 4 s to
predict). Its *centre* plays the ego: any vehicle present over the whole window and not crashed in
it. The scene holds every vehicle present at the last history frame within ``radius`` of the
centre there; the centre itself is never a target. Labels:

- ``maneuver`` of the centre: lane change left (lane index decreases between the last history
  frame and the last future frame), right (increases), or lane keeping;
- ``crash``: some vehicle of the scene is crashed at some frame of the window. Such windows are a
  different regime (crashed vehicles stop dead) and are excluded from training by default.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scalenet_sim.data.rollout import Rollout

__all__ = [
    "LCL",
    "LCR",
    "LK",
    "MANEUVERS",
    "SceneWindows",
    "count_windows",
    "extract_scene",
    "scene_windows",
]

LCL, LCR, LK = 0, 1, 2
MANEUVERS = ("LCL", "LCR", "LK")


@dataclass(frozen=True)
class SceneWindows:
    """The windows of one rollout (parallel arrays, one entry per window)."""

    start: np.ndarray
    centre: np.ndarray
    maneuver: np.ndarray
    crash: np.ndarray
    n_vehicles: np.ndarray

    def __len__(self) -> int:
        return int(self.start.shape[0])


def scene_windows(
    rollout: Rollout, history: int = 8, future: int = 8, stride: int = 1, radius: float = 50.0
) -> SceneWindows:
    """Every window of ``rollout`` (see the module docstring)."""
    length = history + future
    starts, centres, maneuvers, crashes, counts = [], [], [], [], []
    for start in range(0, rollout.n_frames - length + 1, stride):
        span = slice(start, start + length)
        last = start + history - 1
        present = rollout.valid[span].all(axis=0)
        crashed_in_window = (rollout.crashed[span] & rollout.valid[span]).any(axis=0)
        candidates = np.flatnonzero(present & ~crashed_in_window)
        if len(candidates) == 0:
            continue
        position = rollout.states[last, :, :2].astype(np.float64)
        distance = np.linalg.norm(position[candidates, None] - position[None], axis=-1)
        members = (distance <= radius) & rollout.valid[last][None]
        lane_now = rollout.lane[last, candidates]
        lane_end = rollout.lane[start + length - 1, candidates]
        maneuver = np.where(lane_end < lane_now, LCL, np.where(lane_end > lane_now, LCR, LK))
        starts.append(np.full(len(candidates), start))
        centres.append(candidates)
        maneuvers.append(maneuver)
        crashes.append((members & crashed_in_window[None]).any(axis=1))
        counts.append(members.sum(axis=1))
    if not starts:
        empty = np.zeros(0, dtype=np.int64)
        return SceneWindows(empty, empty, empty.astype(np.int8), empty.astype(bool), empty)
    return SceneWindows(
        start=np.concatenate(starts).astype(np.int64),
        centre=np.concatenate(centres).astype(np.int64),
        maneuver=np.concatenate(maneuvers).astype(np.int8),
        crash=np.concatenate(crashes),
        n_vehicles=np.concatenate(counts).astype(np.int64),
    )


def count_windows(rollout: Rollout, **kwargs: float) -> dict[str, int]:
    """Window counts of a rollout per manoeuvre (crash-free windows) and of crash windows."""
    windows = scene_windows(rollout, **kwargs)  # type: ignore[arg-type]
    counts = {name: int(((windows.maneuver == k) & ~windows.crash).sum())
              for k, name in enumerate(MANEUVERS)}
    counts["crash"] = int(windows.crash.sum())
    return counts


def extract_scene(
    rollout: Rollout,
    start: int,
    centre: int,
    history: int = 8,
    future: int = 8,
    radius: float = 50.0,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The arrays of one window: ``states[H+F, n, 5]``, ``valid[H+F, n]``, and the centre's slot.

    Slots hold the vehicles present at the last history frame within ``radius`` of the centre,
    in the rollout's vehicle order (the centre included).
    """
    last = start + history - 1
    position = rollout.states[last, :, :2].astype(np.float64)
    distance = np.linalg.norm(position - position[centre], axis=-1)
    members = np.flatnonzero((distance <= radius) & rollout.valid[last])
    span = slice(start, start + history + future)
    states = rollout.states[span][:, members].astype(np.float64)
    valid = rollout.valid[span][:, members].copy()
    return states, valid, int(np.flatnonzero(members == centre)[0])
