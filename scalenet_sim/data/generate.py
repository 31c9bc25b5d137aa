"""Generate trajectory datasets from highway-env.

Each rollout is one episode in which *every* vehicle, the controlled one included, drives by
highway-env's own IDM + MOBIL model (the controlled vehicle is swapped for an ``IDMVehicle`` at
reset), recorded on the 0.5 s grid: the policy runs at 2 Hz and the simulation at an even
frequency, so each step is exactly ``(simulation_frequency / 2)`` frames of
``1 / simulation_frequency`` s. Traffic is drawn per rollout from the configured ranges; a
fraction of rollouts is *congested* (every vehicle's target speed drawn low, stop-and-go).
With ``warmup_s`` > 0 the traffic first drives that long unrecorded, so the data starts after
the spawn transient.

Layout of a dataset directory::

    DIR/manifest.json                      config, seeds, counts, versions
    DIR/rollouts/<split>/<seed:07d>.npz    one rollout each (scalenet_sim.data.rollout)

Rollout i has seed ``config.seed + i``; its split is decided by i alone (the first
``split[0]`` fraction of indices is ``train``, then ``val``, then ``test``), so no rollout can
appear in two splits, and a rollout's content depends only on its seed — the dataset is identical
whatever the number of workers. Generation is resumable: rollouts already on disk are kept.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import time
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from scalenet_sim.data.rollout import GRID_DT, Rollout, load_rollout, save_rollout
from scalenet_sim.workers import exit_with_parent

__all__ = ["SPLITS", "GenerationConfig", "generate_dataset", "rollout_highway"]

SPLITS = ("train", "val", "test")
SUPPORTED_ENVS = ("highway-v0", "highway-fast-v0", "merge-v0", "exit-v0", "roundabout-v0")


@dataclass(frozen=True)
class GenerationConfig:
    """How to generate a dataset (every field is recorded in the manifest)."""

    env_id: str = "highway-v0"
    """highway-env scenario: highway-v0 (and highway-fast-v0), merge-v0, exit-v0, roundabout-v0."""
    rollouts: int = 40
    """Number of episodes."""
    seed: int = 0
    """Seed of rollout 0; rollout i uses seed + i."""
    duration: float = 40.0
    """Episode length [s]."""
    simulation_frequency: int = 10
    """[Hz]; must be even so that a 2 Hz policy step is exactly 0.5 s."""
    vehicles_count: tuple[int, int] = (20, 60)
    """Range of highway-env ``vehicles_count``, drawn uniformly per rollout (where it exists)."""
    vehicles_density: tuple[float, float] = (0.5, 2.5)
    """Range of highway-env ``vehicles_density``, drawn uniformly per rollout (where it exists)."""
    lanes_count: tuple[int, int] = (3, 5)
    """Range of ``lanes_count`` (inclusive), where the env has it."""
    congested_fraction: float = 0.25
    """Fraction of rollouts in the congested regime."""
    congested_speed: tuple[float, float] = (4.0, 16.0)
    """Target-speed range [m/s] of every vehicle in a congested rollout."""
    congested_density: tuple[float, float] = (2.0, 3.0)
    """``vehicles_density`` range of congested rollouts."""
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    """Fractions of rollout indices for train / val / test."""
    traffic: tuple[str, ...] = ("default",)
    """Driver populations (presets of envs.traffic) drawn uniformly per rollout; default is
    highway-env's own drivers."""
    warmup_s: float = 0.0
    """[s] simulated after the reset (every vehicle driving, congested target speeds already
    set) before the first recorded frame, rounded to whole simulation frames: the spawn
    transient (vehicles placed at 20–30 m/s and told to drive slower, gaps that no driver chose)
    stays out of the data. Vehicles that crash during it are then taken off the road (wrecks
    of the transient would stop dead for the whole rollout and mark every window around them
    as a crash window); each rollout's ``source`` says how many were. 0 (the default, which
    every dataset generated before this field existed used) records from the reset on."""

    #: Fields added after datasets were generated → the value manifests without them meant, so
    #: such a dataset can still be resumed with the config that made it.
    ADDED_FIELDS: ClassVar[Mapping[str, Any]] = MappingProxyType({"warmup_s": 0.0})

    def __post_init__(self) -> None:
        problems = []
        if self.env_id not in SUPPORTED_ENVS:
            problems.append(f"env_id must be one of {list(SUPPORTED_ENVS)}; got {self.env_id!r}")
        sim = self.simulation_frequency
        if not isinstance(sim, int) or sim <= 0 or sim % 2:
            step = f"{int(sim // 2)}/{sim} s" if isinstance(sim, int) and sim > 0 else "undefined"
            problems.append(
                f"simulation_frequency must be an even number of Hz so that a 2 Hz policy step is "
                f"exactly {GRID_DT} s; got {sim!r} (a step would last {step})"
            )
        if self.rollouts < 1:
            problems.append(f"rollouts must be >= 1; got {self.rollouts}")
        if self.duration < 8.0:
            problems.append(f"duration must be >= 8 s (one 16-frame window); got {self.duration}")
        for name in (
            "vehicles_count",
            "vehicles_density",
            "lanes_count",
            "congested_speed",
            "congested_density",
        ):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                problems.append(f"{name} must be a range 0 < lo <= hi; got {(lo, hi)}")
        warm = self.warmup_s
        if isinstance(warm, bool) or not isinstance(warm, int | float) or not 0 <= warm < math.inf:
            problems.append(f"warmup_s must be a number of seconds >= 0; got {warm!r}")
        if not 0.0 <= self.congested_fraction <= 1.0:
            problems.append(f"congested_fraction must be in [0, 1]; got {self.congested_fraction}")
        if len(self.split) != 3 or min(self.split) < 0 or not math.isclose(sum(self.split), 1.0):
            problems.append(f"split must be 3 fractions summing to 1; got {self.split}")
        from envs.traffic import PRESETS

        object.__setattr__(self, "traffic", tuple(self.traffic))
        unknown = [t for t in self.traffic if t not in PRESETS]
        if not self.traffic or unknown:
            problems.append(
                f"traffic must name presets of envs.traffic ({sorted(PRESETS)}); got "
                f"{list(self.traffic)}"
            )
        if problems:
            raise ValueError("GenerationConfig: " + "; ".join(problems))

    def split_of(self, index: int) -> str:
        """The split of rollout ``index``."""
        train_end = round(self.split[0] * self.rollouts)
        val_end = train_end + round(self.split[1] * self.rollouts)
        return "train" if index < train_end else "val" if index < val_end else "test"

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    def matches(self, recorded: dict[str, Any]) -> bool:
        """Whether a manifest's ``config`` is this config (fields it predates at their
        ``ADDED_FIELDS`` value)."""
        return {**self.ADDED_FIELDS, **recorded} == self.to_dict()


def _draw_traffic(config: GenerationConfig, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    congested = bool(rng.random() < config.congested_fraction)
    density_range = config.congested_density if congested else config.vehicles_density
    return {
        "congested": congested,
        "vehicles_count": int(rng.integers(config.vehicles_count[0], config.vehicles_count[1] + 1)),
        "vehicles_density": float(rng.uniform(*density_range)),
        "lanes_count": int(rng.integers(config.lanes_count[0], config.lanes_count[1] + 1)),
        "speed_seed": int(rng.integers(2**31)),
        # drawn last, and only from a mixture: a default-traffic dataset draws what it always did
        "population": (
            config.traffic[int(rng.integers(len(config.traffic)))]
            if len(config.traffic) > 1
            else config.traffic[0]
        ),
    }


def rollout_highway(config: GenerationConfig, index: int) -> Rollout:
    """Simulate rollout ``index`` of ``config`` and record it on the 0.5 s grid."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the ids)

    from envs.highway import (
        VehicleIds,
        drive_ego_by_idm,
        simulate_frames,
        vehicle_lane,
        vehicle_state,
    )
    from envs.traffic import DriverPopulation

    seed = config.seed + index
    traffic = _draw_traffic(config, seed)
    env = gym.make(config.env_id)
    if traffic["population"] != "default":  # every NPC's driver drawn at reset
        env = DriverPopulation(env, traffic["population"])
    defaults = env.unwrapped.default_config()
    env_config: dict[str, Any] = {
        "simulation_frequency": config.simulation_frequency,  # [Hz]
        "policy_frequency": 2,  # [Hz]: one step = 0.5 s
        "duration": config.duration,  # [s]
        "offroad_terminal": False,
    }
    for key in ("vehicles_count", "vehicles_density", "lanes_count"):
        if key in defaults:
            env_config[key] = traffic[key]
    env.unwrapped.configure(env_config)
    env.reset(seed=seed)
    base = env.unwrapped
    # Every vehicle drives by IDM + MOBIL, the controlled one too.
    road = base.road
    drive_ego_by_idm(base)
    if traffic["congested"]:
        rng = np.random.default_rng(traffic["speed_seed"])
        for vehicle in road.vehicles:
            target = float(rng.uniform(*config.congested_speed))
            vehicle.target_speed = target
            vehicle.speed = min(vehicle.speed, target)
    warmup_frames = round(config.warmup_s * config.simulation_frequency)
    simulate_frames(base, warmup_frames)
    # Wrecks of the spawn transient are not settled traffic: they leave the road with it.
    wrecks = [vehicle for vehicle in road.vehicles if vehicle.crashed] if warmup_frames else []
    road.vehicles[:] = [vehicle for vehicle in road.vehicles if vehicle not in wrecks]
    ids = VehicleIds()  # column of each vehicle: 0, 1, … in order of first sight
    rows: list[dict[int, tuple[np.ndarray, int, bool]]] = []
    clock: list[float] = []
    n_steps = round(config.duration / GRID_DT) + 1
    for step in range(n_steps):
        if step > 0:
            # The replaced controlled vehicle no longer drives, so termination signals are
            # meaningless here: the rollout always lasts ``duration``.
            env.step(1)
        row = {}
        for vehicle in road.vehicles:
            row[ids(vehicle)] = (vehicle_state(vehicle), vehicle_lane(vehicle), vehicle.crashed)
        rows.append(row)
        clock.append(base.steps / config.simulation_frequency)
    env.close()
    t, v = len(rows), 1 + max((n for row in rows for n in row), default=-1)
    states = np.zeros((t, v, 5), dtype=np.float32)
    valid = np.zeros((t, v), dtype=bool)
    lane = np.full((t, v), -1, dtype=np.int16)
    crashed = np.zeros((t, v), dtype=bool)
    for f, row in enumerate(rows):
        for n, (state, lane_id, crash) in row.items():
            states[f, n], valid[f, n], lane[f, n] = state, True, lane_id
            crashed[f, n] = bool(crash)
    source = {"env_id": config.env_id, "env_config": env_config, "traffic": traffic}
    if warmup_frames:  # rollouts without a warm-up keep the source they always had
        source["warmup"] = {"frames": warmup_frames, "removed_crashed_vehicles": len(wrecks)}
    return Rollout(states, valid, lane, crashed, np.asarray(clock), seed=seed, source=source)


def _rollout_path(directory: Path, config: GenerationConfig, index: int) -> Path:
    return directory / "rollouts" / config.split_of(index) / f"{config.seed + index:07d}.npz"


def _worker(args: tuple[GenerationConfig, int, str]) -> int:
    config, index, directory = args
    path = _rollout_path(Path(directory), config, index)
    if not path.exists():
        save_rollout(rollout_highway(config, index), path)
    return index


def generate_dataset(
    config: GenerationConfig,
    directory: str | os.PathLike[str],
    workers: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Generate (or finish generating) a dataset in ``directory`` and write its manifest.

    Args:
        config: what to generate.
        directory: output directory. If it already holds a manifest, its config must equal
            ``config`` (a different config is refused rather than mixed in); finished rollouts are
            kept and only the missing ones are simulated.
        workers: parallel worker processes (spawned, so safe with any start method; rollouts
            always run in spawned workers, so the result never depends on the caller's process).
        progress: show a progress bar.

    Returns:
        The manifest.
    """
    from scalenet_sim.data.windows import count_windows

    directory = Path(directory)
    manifest_path = directory / "manifest.json"
    if manifest_path.exists():
        existing = json.loads(manifest_path.read_text())
        if not config.matches(existing.get("config") or {}):
            raise ValueError(
                f"{manifest_path} was generated with a different config; use another directory "
                f"(existing: {existing.get('config')}, requested: {config.to_dict()})"
            )
    directory.mkdir(parents=True, exist_ok=True)
    started = time.time()
    todo = [i for i in range(config.rollouts) if not _rollout_path(directory, config, i).exists()]
    jobs = [(config, i, str(directory)) for i in todo]
    bar = _progress(len(todo), "rollouts", progress)
    if jobs:
        # Always in fresh spawned processes: highway-env mutates IDMVehicle's class constants
        # when an intersection env is built (intersection_env.py sets DISTANCE_WANTED and the
        # comfort accelerations on the class), so a rollout simulated in the caller's process
        # could depend on what that process did before. Spawned workers only ever run rollouts.
        context = multiprocessing.get_context("spawn")
        size = max(1, min(workers, len(jobs)))
        # exit_with_parent: a kill -9 of this process must not leave its workers running
        with context.Pool(size, initializer=exit_with_parent) as pool:
            for _ in pool.imap_unordered(_worker, jobs):
                bar.update(1)
    bar.close()
    manifest = _manifest(config, directory, count_windows, time.time() - started)
    tmp = manifest_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    os.replace(tmp, manifest_path)
    return manifest


def _manifest(config: GenerationConfig, directory: Path, count_windows, wall: float) -> dict:
    import gymnasium
    import highway_env

    from scalenet_sim._version import __version__

    splits: dict[str, Any] = {}
    for split in SPLITS:
        files = sorted((directory / "rollouts" / split).glob("*.npz"))
        counts: dict[str, Any] = {"rollouts": len(files), "congested_rollouts": 0}
        populations: dict[str, int] = {}
        windows: dict[str, int] = {}
        for path in files:
            rollout = load_rollout(path)
            drawn = rollout.source.get("traffic", {})
            counts["congested_rollouts"] += int(drawn.get("congested", False))
            population = drawn.get("population", "default")
            populations[population] = populations.get(population, 0) + 1
            for key, value in count_windows(rollout).items():
                windows[key] = windows.get(key, 0) + value
        splits[split] = {
            **counts,
            "populations": populations,
            "windows": windows,
            "seeds": [int(p.stem) for p in files],
        }
    return {
        "format": "scalenet-sim/dataset",
        "format_version": 1,
        "config": config.to_dict(),
        "splits": splits,
        "populations": _population_tables(config.traffic),
        "versions": {
            "scalenet-sim": __version__,
            "highway-env": highway_env.__version__
            if hasattr(highway_env, "__version__")
            else _dist_version("highway-env"),
            "gymnasium": gymnasium.__version__,
        },
        "generation_wall_s_last_run": wall,
    }


def _population_tables(names: tuple[str, ...]) -> dict[str, Any]:
    """Each preset's parameter ranges as generated (None: highway-env's own drivers), so a
    dataset says what its drivers were even if a preset changes later."""
    import dataclasses

    from envs.traffic import PRESETS

    return {
        name: None if PRESETS[name] is None else dataclasses.asdict(PRESETS[name])
        for name in names
    }


def _dist_version(name: str) -> str:
    from importlib.metadata import version

    return version(name)


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, unit: str, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, dynamic_ncols=True)
