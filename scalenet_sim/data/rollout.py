"""Rollouts: every vehicle's trajectory on the 0.5 s grid, and their on-disk format.

A rollout is one simulated episode (or one NGSIM recording) on the model's time grid:

- ``states[T, V, 5]`` float32 — world-frame (x [m], y [m], vx [m/s], vy [m/s], heading [rad]) of
  every vehicle ever seen, T frames 0.5 s apart;
- ``valid[T, V]`` bool — the vehicle exists at that frame;
- ``lane[T, V]`` int16 — lane index (highway-env ``lane_index[2]``, NGSIM ``Lane_ID``); lower is
  further left; −1 where unknown;
- ``crashed[T, V]`` bool — the vehicle has crashed (highway-env stops crashed vehicles dead);
- ``time[T]`` float64 — the simulator's own clock [s] at each frame (frames × 1/simulation_frequency
  for highway-env), so the grid can be checked against it.

On disk a rollout is one ``.npz`` file holding exactly those arrays plus ``seed`` and ``source``
(a JSON string: env id, config, …). A dataset directory holds ``rollouts/<split>/<name>.npz`` and
``manifest.json``; see :mod:`scalenet_sim.data.generate`.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["GRID_DT", "Rollout", "load_rollout", "save_rollout"]

#: Time between frames of the model's grid [s].
GRID_DT = 0.5


@dataclass(frozen=True)
class Rollout:
    """One episode on the 0.5 s grid (see the module docstring for the arrays)."""

    states: np.ndarray
    valid: np.ndarray
    lane: np.ndarray
    crashed: np.ndarray
    time: np.ndarray
    seed: int = 0
    source: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t, v = self.valid.shape
        expected = {"states": (t, v, 5), "lane": (t, v), "crashed": (t, v), "time": (t,)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"Rollout.{name} must have shape {shape} (valid is {self.valid.shape}); got "
                    f"{getattr(self, name).shape}"
                )

    @property
    def n_frames(self) -> int:
        """T."""
        return int(self.valid.shape[0])

    @property
    def n_vehicles(self) -> int:
        """V, every vehicle ever seen."""
        return int(self.valid.shape[1])


def save_rollout(rollout: Rollout, path: str | os.PathLike[str]) -> Path:
    """Write ``rollout`` to ``path`` (.npz) atomically; an existing file is never replaced."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; rollouts are never overwritten")
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".npz.tmp", delete=False) as tmp:
        np.savez_compressed(
            tmp,
            states=rollout.states.astype(np.float32),
            valid=rollout.valid,
            lane=rollout.lane.astype(np.int16),
            crashed=rollout.crashed,
            time=rollout.time.astype(np.float64),
            seed=np.int64(rollout.seed),
            source=np.array(json.dumps(rollout.source)),
        )
    os.replace(tmp.name, path)
    return path


def load_rollout(path: str | os.PathLike[str]) -> Rollout:
    """Read a rollout written by :func:`save_rollout`, with a clear error for a foreign file."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as error:
        raise ValueError(f"{path}: not a readable rollout (.npz) file ({error})") from None
    missing = {"states", "valid", "lane", "crashed", "time"} - set(arrays)
    if missing:
        raise ValueError(f"{path}: not a rollout file, missing arrays {sorted(missing)}")
    return Rollout(
        states=arrays["states"],
        valid=arrays["valid"].astype(bool),
        lane=arrays["lane"],
        crashed=arrays["crashed"].astype(bool),
        time=arrays["time"],
        seed=int(arrays["seed"]) if "seed" in arrays else 0,
        source=json.loads(str(arrays["source"])) if "source" in arrays else {},
    )
