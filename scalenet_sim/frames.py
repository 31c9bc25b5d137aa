"""Coordinate frames as a type: :class:`Pose`, the origin and x axis of a frame in the world.

Every coordinate in scalenet-sim is in one of three frames (Waymax names them the same way):

- **world**: highway-env's own coordinates [m], x along the road network's x axis;
- **ego**: origin at the ego's position, x axis along its heading — at *now* for observations
  (``nodes``, ``predictions``, ``history`` of the wrapper), at each step for the graph's nodes
  (eq. 1), at the last history step for the models' outputs;
- **own** frame of a vehicle: the ego frame translated to the vehicle's first history position
  (the LSTM inputs, paper Sec. V-A).

A :class:`Pose` converts between the world and the frame it defines, for numpy arrays and torch
tensors alike, with positions ``[..., 2]`` or full states ``[..., 5]`` (x, y, vx, vy, heading).
Its fields may be arrays that broadcast against the leading axes of the points (one pose per
time step, say). Arrays named ``*_world``, ``*_ego`` or ``*_own`` say which frame they are in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import torch

__all__ = ["Pose", "wrap_angle"]

Array = TypeVar("Array", np.ndarray, torch.Tensor)


def wrap_angle(angle: Array) -> Array:
    """Angles wrapped to [-π, π] (numpy or torch)."""
    if isinstance(angle, torch.Tensor):
        return torch.atan2(torch.sin(angle), torch.cos(angle))
    return np.arctan2(np.sin(angle), np.cos(angle))


def _trig(heading: Any, like: Any) -> tuple[Any, Any]:
    if isinstance(like, torch.Tensor):
        h = torch.as_tensor(heading, dtype=like.dtype, device=like.device)
        return torch.cos(h), torch.sin(h)
    if isinstance(heading, float | int):
        return math.cos(heading), math.sin(heading)
    return np.cos(heading), np.sin(heading)


def _stack(like: Any, columns: list[Any]) -> Any:
    if isinstance(like, torch.Tensor):
        return torch.stack(columns, dim=-1)
    return np.stack(columns, axis=-1)


@dataclass(frozen=True)
class Pose:
    """A frame: origin ``(x, y)`` [m] and x-axis direction ``heading`` [rad], in the world.

    The fields are floats, or arrays broadcasting against the leading axes of what is converted.
    """

    x: Any
    y: Any
    heading: Any

    @classmethod
    def of(cls, pose: Any) -> Pose:
        """A pose from ``[..., 3]`` (x, y, heading) or ``[..., 5]`` states (x, y, vx, vy, heading).

        The last column is taken as the heading, so a vehicle's state is its own pose.
        """
        if isinstance(pose, Pose):
            return pose
        values = pose if isinstance(pose, torch.Tensor) else np.asarray(pose, dtype=np.float64)
        if values.shape[-1] not in (3, 5):
            raise ValueError(
                f"a pose is (x, y, heading) or a (x, y, vx, vy, heading) state; got shape "
                f"{tuple(values.shape)}"
            )
        if values.ndim == 1 and not isinstance(values, torch.Tensor):
            return cls(float(values[0]), float(values[1]), float(values[-1]))
        return cls(values[..., 0], values[..., 1], values[..., -1])

    @classmethod
    def of_vehicle(cls, vehicle: Any) -> Pose:
        """The pose of a simulator vehicle (anything with ``position`` and ``heading``)."""
        return cls(float(vehicle.position[0]), float(vehicle.position[1]), float(vehicle.heading))

    def as_array(self) -> np.ndarray:
        """``[..., 3]`` float64 (x, y, heading)."""
        return np.stack(np.broadcast_arrays(self.x, self.y, self.heading), -1).astype(np.float64)

    # ------------------------------------------------------------------ positions

    def to_frame(self, points_world: Array) -> Array:
        """World positions ``[..., 2]`` → this frame (translated, then rotated by −heading)."""
        cos, sin = _trig(self.heading, points_world)
        dx = points_world[..., 0] - self.x
        dy = points_world[..., 1] - self.y
        return _stack(points_world, [cos * dx + sin * dy, -sin * dx + cos * dy])

    def from_frame(self, points_local: Array) -> Array:
        """Positions ``[..., 2]`` in this frame → world (the inverse of :meth:`to_frame`)."""
        cos, sin = _trig(self.heading, points_local)
        px, py = points_local[..., 0], points_local[..., 1]
        return _stack(points_local, [self.x + cos * px - sin * py, self.y + sin * px + cos * py])

    # ------------------------------------------------------------------ states

    def states_to_frame(self, states_world: Array) -> Array:
        """World states ``[..., 5]`` → this frame.

        Positions as :meth:`to_frame`, velocities rotated, headings relative to this frame's,
        wrapped to [-π, π].
        """
        cos, sin = _trig(self.heading, states_world)
        position = self.to_frame(states_world[..., :2])
        vx, vy = states_world[..., 2], states_world[..., 3]
        velocity = [cos * vx + sin * vy, -sin * vx + cos * vy]
        heading = wrap_angle(states_world[..., 4] - self.heading)
        return _stack(states_world, [position[..., 0], position[..., 1], *velocity, heading])
