"""Every vehicle's recent past, recorded from simulation frames and read on the 0.5 s grid.

highway-env vehicles have no id and the simulation advances several frames per policy step, so
:class:`VehicleHistory` gives each vehicle object its own stable integer id (a new id if the object
dies and Python reuses its address), stores each vehicle's state at every recorded *simulation
frame* for the last few seconds, and samples those frames onto the grid ``now − 0.5·k`` on demand.
A grid time that falls on a frame takes that frame; one that falls between two frames of the same
vehicle interpolates linearly (heading along the shorter arc); a grid time outside a vehicle's
recorded frames — before it appeared or after it vanished — is invalid. Memory is bounded: frames
older than the horizon, and vehicles unseen for longer than it, are dropped.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from envs.highway import VehicleIds, vehicle_state

__all__ = ["VehicleHistory", "vehicle_state"]

_TOLERANCE = 1e-6  # [s] a frame this close to a grid time *is* on the grid


class VehicleHistory:
    """Frames of every vehicle over the last ``horizon`` seconds.

    Args:
        steps: grid points returned by :meth:`grid` (default 8: now and 3.5 s back; the wrapper
            passes its predictor's ``history_steps``).
        dt: grid spacing [s].
        max_gap: longest gap between two frames of a vehicle that may be interpolated [s].
    """

    def __init__(self, steps: int = 8, dt: float = 0.5, max_gap: float = 0.5) -> None:
        self.steps = steps
        self.dt = dt
        self.max_gap = max_gap
        self.horizon = (steps - 1) * dt + max_gap
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new episode)."""
        self._frames: dict[int, deque[tuple[float, np.ndarray]]] = {}
        self._last_seen: dict[int, float] = {}
        self._ids = VehicleIds()
        self.now = -np.inf

    def vehicle_id(self, vehicle: Any) -> int:
        """The stable id of a vehicle object (assigned on first sight)."""
        return self._ids(vehicle)

    def alias(self, vehicle: Any, like: Any) -> None:
        """Record ``vehicle`` (a stand-in in ``like``'s place) under ``like``'s id."""
        self._ids.alias(vehicle, like)

    def record(self, time: float, vehicles: Iterable[Any]) -> list[int]:
        """Store one simulation frame at ``time`` [s]; returns the ids of ``vehicles``."""
        if time < self.now - _TOLERANCE:
            raise ValueError(f"frames must be recorded in time order: {time} after {self.now}")
        self.now = time
        ids = []
        for vehicle in vehicles:
            vid = self.vehicle_id(vehicle)
            frames = self._frames.setdefault(vid, deque())
            if frames and abs(frames[-1][0] - time) <= _TOLERANCE:
                frames.pop()  # the same instant recorded twice keeps the latest state
            frames.append((time, vehicle_state(vehicle)))
            self._last_seen[vid] = time
            ids.append(vid)
        self._prune(time)
        return ids

    def _prune(self, time: float) -> None:
        oldest = time - self.horizon - _TOLERANCE
        for vid in [v for v, seen in self._last_seen.items() if seen < oldest]:
            del self._frames[vid], self._last_seen[vid]
        for frames in self._frames.values():
            # Keep one frame older than the horizon so the oldest grid point can interpolate.
            while len(frames) > 1 and frames[1][0] <= oldest:
                frames.popleft()
        self._ids.forget(self._frames)

    @property
    def n_vehicles(self) -> int:
        """Vehicles currently held."""
        return len(self._frames)

    @property
    def n_frames(self) -> int:
        """Frames currently held, all vehicles together."""
        return sum(len(f) for f in self._frames.values())

    def grid(self, ids: Sequence[int], now: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """States of ``ids`` at ``now − dt·(steps − 1 − k)``, k = 0 … steps − 1.

        Returns:
            ``states[steps, len(ids), 5]`` (world frame, 0 where invalid) and ``valid``.
        """
        now = self.now if now is None else now
        return self.at(ids, now - self.dt * np.arange(self.steps - 1, -1, -1))

    def retained(self, time: float) -> bool:
        """Whether frames at ``time`` are still held (not older than the horizon)."""
        return self.now - time <= self.horizon + _TOLERANCE

    def at(self, ids: Sequence[int], times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States of ``ids`` at any ``times`` [s] (ascending), sampled from the recorded frames.

        A time on a frame takes it; one between two frames of a vehicle at most ``max_gap`` apart
        interpolates (heading along the shorter arc); others are invalid — as are times no longer
        :meth:`retained`.

        Returns:
            ``states[len(times), len(ids), 5]`` (world frame, 0 where invalid) and ``valid``.
        """
        times = np.asarray(times, dtype=np.float64)
        states = np.zeros((len(times), len(ids), 5))
        valid = np.zeros((len(times), len(ids)), dtype=bool)
        for slot, vid in enumerate(ids):
            frames = self._frames.get(vid)
            if not frames:
                continue
            t = np.fromiter((f[0] for f in frames), dtype=np.float64, count=len(frames))
            x = np.stack([f[1] for f in frames])
            right = np.searchsorted(t, times - _TOLERANCE)  # first frame at or after each time
            for k, (time, r) in enumerate(zip(times, right, strict=True)):
                if r < len(t) and abs(t[r] - time) <= _TOLERANCE:
                    states[k, slot], valid[k, slot] = x[r], True
                elif 0 < r < len(t) and t[r] - t[r - 1] <= self.max_gap + _TOLERANCE:
                    w = (time - t[r - 1]) / (t[r] - t[r - 1])
                    a, b = x[r - 1], x[r]
                    states[k, slot, :4] = (1 - w) * a[:4] + w * b[:4]
                    turn = np.angle(np.exp(1j * (b[4] - a[4])))
                    states[k, slot, 4] = a[4] + w * turn
                    valid[k, slot] = True
        return states, valid
