"""The observation of :class:`envs.ScaleNetObservation`, declared once.

Every key's shape, dtype, frame, mask and bounds live in :data:`KEYS`; :class:`ObservationSpec`
turns them into the Gymnasium space for given sizes, makes the empty arrays the wrapper fills,
and clips to the bounds. The wrapper, the SB3 features extractor, the planner, the evaluator's
recorder, rendering and the docs table (:func:`markdown_table`, in the wrapper's docstring and
the README) all read it, so a key is added or changed in one place.

Sizes: M non-ego slots (``max_vehicles``), T history steps and F future steps of the predictor,
dt its time step. Slot 0 is the ego, slots 1..M the nearest others within the sensing radius.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

__all__ = [
    "EDGES",
    "EGO_POSE",
    "HISTORY",
    "HISTORY_MASK",
    "INNER",
    "KEYS",
    "MOTION_BOUND",
    "NODES",
    "NODE_MASK",
    "PREDICTIONS",
    "PREDICTION_MASK",
    "VELOCITY_BOUND",
    "WORLD_BOUND",
    "ObservationKey",
    "ObservationSpec",
    "markdown_table",
]

VELOCITY_BOUND = 80.0  # [m/s] beyond any highway-env speed
MOTION_BOUND = 320.0  # [m] 4 s at 80 m/s, beyond the radius, relative to the ego
WORLD_BOUND = 1.0e7  # [m] |x|, |y| of any highway-env road (10 000 km)


@dataclass(frozen=True)
class ObservationKey:
    """One key of the observation.

    Attributes:
        name: the key.
        shape: dimensions, symbolic (``"M+1"``, ``"M"``, ``"T"``, ``"F"``) or fixed.
        dtype: numpy dtype name.
        frame: the frame of its coordinates (``ego now``, ``world``), or ``""``.
        mask: the key of its validity mask, or ``""``.
        doc: what it holds, with units.
    """

    name: str
    shape: tuple[str | int, ...]
    dtype: str
    frame: str
    mask: str
    doc: str


INNER = "observation"
NODES = "nodes"
EDGES = "edges"
NODE_MASK = "node_mask"
HISTORY = "history"
HISTORY_MASK = "history_mask"
PREDICTIONS = "predictions"
PREDICTION_MASK = "prediction_mask"
EGO_POSE = "ego_pose"

#: The keys, in the order of the Dict space.
KEYS = (
    ObservationKey(INNER, (), "", "", "", "the wrapped env's own observation, unchanged"),
    ObservationKey(
        NODES, ("M+1", 5), "float32", "ego now", NODE_MASK,
        "X (eq. 1) now: x, y [m], vx, vy [m/s], heading [rad]",
    ),
    ObservationKey(
        EDGES, ("M+1", "M+1", 4), "float32", "", NODE_MASK,
        "Ê now, row-normalised over *every* vehicle in range",
    ),
    ObservationKey(NODE_MASK, ("M+1",), "int8", "", "", "slot holds a vehicle"),
    ObservationKey(
        HISTORY, ("T", "M+1", 5), "float32", "ego now", HISTORY_MASK,
        "the slots over the last (T − 1)·dt s (3.5 s), states as in nodes",
    ),
    ObservationKey(HISTORY_MASK, ("T", "M+1"), "int8", "", "", "slot observed at that step"),
    ObservationKey(
        PREDICTIONS, ("M", "F", 2), "float32", "ego now", PREDICTION_MASK,
        "slot 1..M's predicted positions at +dt … +F·dt [m]",
    ),
    ObservationKey(PREDICTION_MASK, ("M",), "int8", "", "", "slot has a prediction"),
    ObservationKey(
        EGO_POSE, (3,), "float64", "world", "",
        "the ego's pose now: x, y [m], heading [rad] — the origin of every ego-frame key",
    ),
)  # fmt: skip
_BY_NAME = {key.name: key for key in KEYS}


def markdown_table() -> str:
    """The keys as a table (the README's and the wrapper's docs)."""
    lines = ["| key | shape | dtype | frame | mask | content |", "|---|---|---|---|---|---|"]
    for key in KEYS:
        shape = "[" + ", ".join(map(str, key.shape)) + "]" if key.shape else "wrapped env's"
        lines.append(
            f"| `{key.name}` | {shape} | {key.dtype or '—'} | {key.frame or '—'} | "
            f"{('`' + key.mask + '`') if key.mask else '—'} | {key.doc} |"
        )
    return "\n".join(lines)


class ObservationSpec:
    """The observation for given sizes: shapes, the Gymnasium space, empty arrays, bounds.

    Args:
        max_vehicles: M, the non-ego slots.
        history_steps: T.
        future_steps: F.
        radius: the sensing radius [m] (positions are bounded by radius + :data:`MOTION_BOUND`).

    Values are bounded so an observation always lies in its space: positions by ±(radius + 320)
    m, velocities by ±80 m/s, headings by ±π, edges by [0, 1], the ego's world position by
    ±10⁷ m.
    """

    def __init__(
        self, max_vehicles: int, history_steps: int, future_steps: int, radius: float
    ) -> None:
        self.sizes = {"M": max_vehicles, "M+1": max_vehicles + 1, "T": history_steps}
        self.sizes["F"] = future_steps
        position = float(radius) + MOTION_BOUND
        self.position_bound = np.float32(position)
        self.state_high = np.array(
            [position, position, VELOCITY_BOUND, VELOCITY_BOUND, np.pi], dtype=np.float32
        )
        self.pose_high = np.array([WORLD_BOUND, WORLD_BOUND, np.pi], dtype=np.float64)

    def shape(self, name: str) -> tuple[int, ...]:
        """The concrete shape of key ``name``."""
        return tuple(self.sizes[d] if isinstance(d, str) else d for d in _BY_NAME[name].shape)

    def _box(self, name: str) -> spaces.Space:
        key, shape = _BY_NAME[name], self.shape(name)
        if key.dtype == "int8":
            return spaces.MultiBinary(shape if len(shape) > 1 else shape[0])
        if name in (NODES, HISTORY):
            high = np.broadcast_to(self.state_high, shape).copy()
            return spaces.Box(-high, high, dtype=np.float32)
        if name == EDGES:
            return spaces.Box(0.0, 1.0, shape, dtype=np.float32)
        if name == PREDICTIONS:
            bound = float(self.position_bound)
            return spaces.Box(-bound, bound, shape, dtype=np.float32)
        assert name == EGO_POSE
        return spaces.Box(-self.pose_high, self.pose_high, dtype=np.float64)

    def space(self, inner: spaces.Space) -> spaces.Dict:
        """The Dict space, with ``inner`` (the wrapped env's space) under ``observation``."""
        return spaces.Dict(
            {key.name: inner if key.name == INNER else self._box(key.name) for key in KEYS}
        )

    def empty(self) -> dict[str, np.ndarray]:
        """Zero arrays (masks all 0) for every key but ``observation``."""
        return {
            key.name: np.zeros(self.shape(key.name), np.dtype(key.dtype))
            for key in KEYS
            if key.name != INNER
        }

    def clip(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observation with every bounded key clipped to its bounds (new arrays)."""
        out = dict(observation)
        for name in (NODES, HISTORY):
            out[name] = np.clip(observation[name], -self.state_high, self.state_high)
        out[EDGES] = np.clip(observation[EDGES], 0.0, 1.0)
        out[PREDICTIONS] = np.clip(
            observation[PREDICTIONS], -self.position_bound, self.position_bound
        )
        out[EGO_POSE] = np.clip(observation[EGO_POSE], -self.pose_high, self.pose_high)
        return out
