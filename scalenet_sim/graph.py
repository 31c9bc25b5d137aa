"""SCALE-Net scene graphs: node features (eq. 1) and edge features (eqs. 2–5).

A *scene* is the recent history of every vehicle around one ego vehicle:

- ``states_world[T, N, 5]`` — (x [m], y [m], vx [m/s], vy [m/s], heading [rad]) in the world frame;
- ``valid[T, N]`` — whether vehicle ``n`` was observed at step ``t``;
- ``ego`` — the index of the ego vehicle (the one whose sensors define the scene).

From a scene this module builds the graph of the paper:

- **nodes** ``X[T, N, 5]`` (eq. 1): each vehicle's state in the ego frame *of that time step*
  (origin at the ego's position at step ``t``, x axis along the ego's heading at step ``t``;
  velocities and headings are expressed in that frame too);
- **edges** ``E[T, N, N, 4]`` (eqs. 2–5): ``E[t, i, j] = |X̄_j − X̄_i|`` over (x, y, vx, vy), the
  interaction context *from* vehicle ``j`` *to* vehicle ``i``. The ego's row is zero (nothing is
  predicted for the ego), and the diagonal follows eq. 5: ``E[t, i, i, k] = Σ_j E[t, i, j, k]``,
  or 1 where that sum is 0. Every entry in a row or column of an invalid vehicle is zero;
- **normalised edges** ``Ê`` — the vehicle-wise (row) normalisation used by the attention of
  eqs. 6–7, see :func:`normalize_edges`.

Vehicles that are not valid at the last step, or are farther than ``radius`` from the ego at the
last step, are not part of the graph: their ``valid`` is False at every step. The ego must be
valid at the last step; at an earlier step where it is not (the first seconds of an episode), no
ego frame exists and every vehicle counts as unobserved there.

The computation is written once, in batched torch (:func:`scene_tensors`), and serves both the
numpy API below and the models' forward pass; the numpy functions validate the input, call it and
return numpy arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from scalenet_sim.frames import Pose

__all__ = [
    "STATE_FIELDS",
    "EdgeNormalization",
    "SceneBuilder",
    "SceneGraph",
    "SceneGraphBatch",
    "SceneTensors",
    "as_batch",
    "build_scene_graph",
    "build_scene_graph_batch",
    "check_radius",
    "edge_features",
    "normalize_edges",
    "pad_scenes",
    "positions_to_frame",
    "scene_tensors",
    "to_frame",
    "validate_scene",
]

#: Largest magnitude accepted in a valid state slot (beyond it float32 arithmetic overflows).
MAX_ABS_STATE = 1e9

#: Column order of every state array in this package.
STATE_FIELDS: tuple[str, ...] = ("x", "y", "vx", "vy", "heading")

EdgeNormalization = Literal["row_sum", "row_max", "none"]


# --------------------------------------------------------------------------------------------
# Validation (numpy side): every public entry point goes through here, so bad input fails early
# with a message that names the argument, the vehicle and the time step.
# --------------------------------------------------------------------------------------------


def validate_scene(
    states: np.ndarray,
    valid: np.ndarray,
    ego: int = 0,
    radius: float = 50.0,
    *,
    scene: int | None = None,
) -> None:
    """Check one scene and raise ``ValueError`` with an actionable message if it is malformed.

    Args:
        states: ``[T, N, 5]`` float array, world frame, columns :data:`STATE_FIELDS`.
        valid: ``[T, N]`` bool array.
        ego: index of the ego vehicle; it must be valid at the last step. At a step where the ego
            is not valid there is no ego frame, so every vehicle counts as unobserved there.
        radius: sensing radius in metres, > 0 (``math.inf`` keeps every vehicle).
        scene: index of the scene inside a batch, only used to make messages precise.

    Raises:
        ValueError: on a wrong type, shape or dtype, an ego out of range or not valid at the last
            step, a non-positive radius, or a non-finite or absurdly large value in a valid slot.
    """
    where = "" if scene is None else f" (scene {scene} of the batch)"
    if not isinstance(states, np.ndarray) or not np.issubdtype(states.dtype, np.floating):
        got = type(states).__name__ if not isinstance(states, np.ndarray) else states.dtype
        raise ValueError(
            f"states{where} must be a floating-point numpy array of shape [T, N, 5] "
            f"(x, y, vx, vy, heading); got {got}"
        )
    if states.ndim != 3 or states.shape[2] != len(STATE_FIELDS) or 0 in states.shape[:2]:
        raise ValueError(
            f"states{where} must have shape [T, N, 5] with T >= 1 and N >= 1 "
            f"(columns {', '.join(STATE_FIELDS)}); got shape {states.shape}"
        )
    if not isinstance(valid, np.ndarray) or valid.dtype != np.bool_:
        got = type(valid).__name__ if not isinstance(valid, np.ndarray) else valid.dtype
        raise ValueError(f"valid{where} must be a numpy bool array of shape [T, N]; got {got}")
    if valid.shape != states.shape[:2]:
        raise ValueError(
            f"valid{where} must have shape [T, N] = {states.shape[:2]} to match states; "
            f"got {valid.shape}"
        )
    n_vehicles = states.shape[1]
    if isinstance(ego, bool) or not isinstance(ego, int | np.integer):
        raise ValueError(f"ego{where} must be an integer vehicle index; got {ego!r}")
    if not 0 <= ego < n_vehicles:
        raise ValueError(f"ego{where} must be in [0, {n_vehicles}) for N = {n_vehicles}; got {ego}")
    if not valid[-1, ego]:
        raise ValueError(
            f"the ego vehicle {ego}{where} must be valid at the last time step "
            f"({states.shape[0] - 1}): its pose there defines the frame of the predictions"
        )
    check_radius(radius)
    finite = np.isfinite(states).all(axis=-1)
    bad = valid & ~finite
    if bad.any():
        t, n = (int(v) for v in np.argwhere(bad)[0])
        raise ValueError(
            f"states{where} has a non-finite value for vehicle {n} at time step {t} "
            f"({dict(zip(STATE_FIELDS, states[t, n].tolist(), strict=True))}); valid slots must be "
            "finite — mark unobserved slots invalid instead"
        )
    large = valid & (np.abs(np.where(finite[..., None], states, 0.0)) > MAX_ABS_STATE).any(-1)
    if large.any():
        t, n = (int(v) for v in np.argwhere(large)[0])
        raise ValueError(
            f"states{where} has a value beyond ±{MAX_ABS_STATE:g} for vehicle {n} at time step {t}"
            f" ({states[t, n].tolist()}); metres, m/s and radians are expected"
        )


def check_radius(radius: object) -> None:
    """Raise ``ValueError`` unless ``radius`` is a positive number of metres (inf allowed)."""
    number = isinstance(radius, int | float | np.integer | np.floating)
    if isinstance(radius, bool) or not number or not radius > 0:  # type: ignore[operator]
        raise ValueError(f"radius must be a positive number of metres; got {radius!r}")


def pad_scenes(
    states: Sequence[np.ndarray], valid: Sequence[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Stack scenes with different vehicle counts into padded arrays.

    Args:
        states: B arrays ``[T, N_b, 5]`` with the same T.
        valid: B bool arrays ``[T, N_b]``.

    Returns:
        ``states[B, T, N_max, 5]`` (float64; padded slots 0) and ``valid[B, T, N_max]`` (padded
        slots False). A padded slot is never valid, so it changes no graph quantity.
    """
    if len(states) != len(valid):
        raise ValueError(f"got {len(states)} states arrays but {len(valid)} valid arrays")
    if len(states) == 0:
        raise ValueError("a batch needs at least one scene; got an empty sequence")
    shapes = {np.shape(s)[0] if np.ndim(s) == 3 else None for s in states}
    if len(shapes) != 1 or None in shapes:
        raise ValueError(
            "every scene of a batch must be a [T, N, 5] array with the same number of time steps "
            f"T; got shapes {[np.shape(s) for s in states]}"
        )
    n_max = max(np.shape(s)[1] for s in states)
    t = shapes.pop()
    out_states = np.zeros((len(states), t, n_max, len(STATE_FIELDS)), dtype=np.float64)
    out_valid = np.zeros((len(states), t, n_max), dtype=bool)
    for b, (s, v) in enumerate(zip(states, valid, strict=True)):
        n = np.shape(s)[1]
        if np.shape(v) != (t, n):
            raise ValueError(
                f"valid of scene {b} must have shape {(t, n)} to match its states; "
                f"got {np.shape(v)}"
            )
        out_states[b, :, :n] = np.where(np.asarray(v)[..., None], s, 0.0)
        out_valid[b, :, :n] = v
    return out_states, out_valid


# --------------------------------------------------------------------------------------------
# The computation, batched, in torch. Shapes carry a leading batch axis B.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneTensors:
    """A batch of scenes prepared for the models (torch tensors, float32 unless stated).

    Attributes:
        nodes: ``[B, T, N, 5]`` X of eq. 1 — each step in the ego frame of that step.
        edges: ``[B, T, N, N, 4]`` E of eqs. 2–5 (not normalised).
        valid: ``[B, T, N]`` bool — in the graph and observed at that step.
        states_last: ``[B, T, N, 5]`` every step in the ego frame of the *last* step (the frame the
            predictions are expressed in); zero where not ``valid``.
        target: ``[B, N]`` bool — the vehicles to predict: in the graph and not the ego.
        ego: ``[B]`` int64 ego index of each scene.
    """

    nodes: torch.Tensor
    edges: torch.Tensor
    valid: torch.Tensor
    states_last: torch.Tensor
    target: torch.Tensor
    ego: torch.Tensor

    @property
    def batch_size(self) -> int:
        """Number of scenes B."""
        return int(self.nodes.shape[0])

    def to(self, device: torch.device | str) -> SceneTensors:
        """Move every tensor to ``device``."""
        return SceneTensors(
            *(getattr(self, f).to(device) for f in self.__dataclass_fields__)  # type: ignore[arg-type]
        )


def to_frame(states: torch.Tensor, origin: torch.Tensor) -> torch.Tensor:
    """Express world-frame states in the frame of a pose (batched: one origin per leading index).

    Args:
        states: ``[..., 5]`` world-frame (x, y, vx, vy, heading).
        origin: ``[..., 5]`` broadcastable to ``states``; its (x, y) is the frame's origin and its
            heading the frame's x axis (its velocity columns are ignored).

    Returns:
        ``[..., 5]`` states in that frame (:meth:`scalenet_sim.frames.Pose.states_to_frame`).
    """
    return Pose.of(origin).states_to_frame(states)


def positions_to_frame(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """World positions ``[..., 2]`` in the frame of the pose ``origin`` (x, y, …, heading last).

    A shorthand for ``Pose.of(origin).to_frame(points)`` (:class:`scalenet_sim.frames.Pose`).
    """
    origin = np.asarray(origin, dtype=np.float64)
    pose = Pose(origin[..., 0], origin[..., 1], origin[..., -1])
    return pose.to_frame(np.asarray(points, dtype=np.float64))


def edge_features(nodes: torch.Tensor, valid: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
    """Edge features E of eqs. 2–5.

    Args:
        nodes: ``[B, T, N, 5]`` node features X (eq. 1).
        valid: ``[B, T, N]`` bool.
        ego: ``[B]`` int64 index of the ego of each scene.

    Returns:
        ``[B, T, N, N, 4]``: ``E[b, t, i, j] = |X̄_j − X̄_i|`` over (x, y, vx, vy) for i ≠ j, i not
        the ego, both valid (eqs. 2–4); ``E[b, t, i, i, k] = Σ_j E[b, t, i, j, k]`` or 1 where that
        sum is 0, for every valid i including the ego (eq. 5); zero elsewhere.
    """
    bar = nodes[..., :4]
    n = nodes.shape[-2]
    eye = torch.eye(n, dtype=torch.bool, device=nodes.device)
    not_ego = torch.arange(n, device=nodes.device)[None, :] != ego[:, None]  # [B, N]
    pair = valid[..., :, None] & valid[..., None, :] & ~eye  # [B, T, N, N]
    pair = pair & not_ego[:, None, :, None]
    off = torch.abs(bar[..., None, :, :] - bar[..., :, None, :]) * pair[..., None]
    row_sum = off.sum(dim=-2)  # [B, T, N, 4]
    diag = torch.where(row_sum != 0, row_sum, torch.ones_like(row_sum)) * valid[..., None]
    return off + torch.diag_embed(diag.transpose(-1, -2)).permute(0, 1, 3, 4, 2)


def normalize_edges(
    edges: torch.Tensor, valid: torch.Tensor, mode: EdgeNormalization = "row_sum"
) -> torch.Tensor:
    """Vehicle-wise (row) normalisation Ê of the edge features, channel by channel.

    ``"row_sum"`` (the default, and :attr:`SceneGraph.edges_normalized`):
    ``Ê[i, j, k] = E[i, j, k] / Σ_j' E[i, j', k]``. Every row of every channel sums to 1; with the
    diagonal of eq. 5 the vehicle's own entry gets exactly 1/2 and the others share the other 1/2 —
    the equal weighting of self- and sur-interaction the paper asks for. The ego's row is the unit
    vector on its diagonal. ``"row_max"`` divides by the row's maximum instead; ``"none"`` returns
    E unchanged. Rows of invalid vehicles (whose sum is 0) stay 0.

    Args:
        edges: ``[..., N, N, 4]``.
        valid: ``[..., N]`` bool (rows of invalid vehicles are zeroed).
        mode: ``"row_sum"``, ``"row_max"`` or ``"none"``.
    """
    if mode == "none":
        return edges
    if mode == "row_sum":
        scale = edges.sum(dim=-2, keepdim=True)
    elif mode == "row_max":
        scale = edges.amax(dim=-2, keepdim=True)
    else:
        raise ValueError(f"edge normalisation must be 'row_sum', 'row_max' or 'none'; got {mode!r}")
    safe = torch.where(scale > 0, scale, torch.ones_like(scale))
    return edges / safe * valid[..., :, None, None]


def scene_tensors(
    states: torch.Tensor,
    valid: torch.Tensor,
    ego: torch.Tensor,
    radius: float = 50.0,
    dtype: torch.dtype = torch.float32,
) -> SceneTensors:
    """Build the graph quantities of a batch of scenes (no validation: see :func:`validate_scene`).

    Frames are computed in float64 (world coordinates of highway-env reach kilometres, where
    float32 loses centimetres) and returned in ``dtype``.

    Args:
        states: ``[B, T, N, 5]`` world-frame states.
        valid: ``[B, T, N]`` bool.
        ego: ``[B]`` int64 ego indices.
        radius: sensing radius in metres, measured from the ego at the last step.
        dtype: floating dtype of the returned tensors.
    """
    states = states.to(torch.float64)
    batch = torch.arange(states.shape[0], device=states.device)
    ego_states = states[batch, :, ego]  # [B, T, 5]
    last = states[:, -1]  # [B, N, 5]
    distance = torch.linalg.vector_norm(last[..., :2] - ego_states[:, -1, None, :2], dim=-1)
    in_graph = valid[:, -1] & (distance <= radius)  # [B, N]
    ego_seen = valid[batch, :, ego]  # [B, T]: no ego frame where the ego is unobserved
    graph_valid = valid & in_graph[:, None, :] & ego_seen[:, :, None]
    mask = graph_valid[..., None]
    nodes = torch.where(mask, to_frame(states, ego_states[:, :, None, :]), 0.0).to(dtype)
    states_last = torch.where(mask, to_frame(states, ego_states[:, -1, None, None, :]), 0.0)
    n = states.shape[2]
    target = in_graph & (torch.arange(n, device=states.device)[None, :] != ego[:, None])
    return SceneTensors(
        nodes=nodes,
        edges=edge_features(nodes, graph_valid, ego),
        valid=graph_valid,
        states_last=states_last.to(dtype),
        target=target,
        ego=ego,
    )


# --------------------------------------------------------------------------------------------
# numpy API
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneGraph:
    """The SCALE-Net graph of one scene (numpy, float32).

    Attributes:
        nodes: ``[T, N, 5]`` X of eq. 1, each step in the ego frame of that step.
        edges: ``[T, N, N, 4]`` E of eqs. 2–5.
        edges_normalized: ``[T, N, N, 4]`` Ê, the row normalisation ``"row_sum"`` of
            :func:`normalize_edges`: ``Ê[t, i, j, k] = E[t, i, j, k] / Σ_j' E[t, i, j', k]``.
        valid: ``[T, N]`` bool — observed at that step and part of the graph (valid at the last
            step and within ``radius`` of the ego there).
        ego: index of the ego vehicle.
        radius: the sensing radius used, metres.
    """

    nodes: np.ndarray
    edges: np.ndarray
    edges_normalized: np.ndarray
    valid: np.ndarray
    ego: int
    radius: float


@dataclass(frozen=True)
class SceneGraphBatch:
    """The graphs of B scenes padded to a common N (numpy, float32).

    Attributes:
        nodes: ``[B, T, N, 5]``. edges: ``[B, T, N, N, 4]``. edges_normalized: ``[B, T, N, N, 4]``.
        valid: ``[B, T, N]`` (padded slots are False).
        ego: ``[B]`` ego indices. n_vehicles: ``[B]`` the N of each scene before padding.
        radius: sensing radius, metres.
    """

    nodes: np.ndarray
    edges: np.ndarray
    edges_normalized: np.ndarray
    valid: np.ndarray
    ego: np.ndarray
    n_vehicles: np.ndarray
    radius: float

    def __len__(self) -> int:
        return int(self.nodes.shape[0])

    def scene(self, b: int) -> SceneGraph:
        """The graph of scene ``b`` with the padding removed."""
        n = int(self.n_vehicles[b])
        return SceneGraph(
            nodes=self.nodes[b, :, :n],
            edges=self.edges[b, :, :n, :n],
            edges_normalized=self.edges_normalized[b, :, :n, :n],
            valid=self.valid[b, :, :n],
            ego=int(self.ego[b]),
            radius=self.radius,
        )


def as_batch(
    states: np.ndarray | Sequence[np.ndarray],
    valid: np.ndarray | Sequence[np.ndarray],
    ego: int | Sequence[int] | np.ndarray,
    radius: float,
    *,
    single: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate a batch given as padded arrays or as sequences of scenes, and pad it.

    ``single`` marks a batch of one scene given by a single-scene API (messages then do not
    mention a batch).
    """
    if isinstance(states, np.ndarray) and states.ndim == 4:
        if not isinstance(valid, np.ndarray) or valid.shape != states.shape[:3]:
            raise ValueError(
                f"valid must be a bool array of shape [B, T, N] = {states.shape[:3]} to match "
                f"states; got {getattr(valid, 'shape', type(valid).__name__)}"
            )
        scenes_states: Sequence[np.ndarray] = list(states)
        scenes_valid: Sequence[np.ndarray] = list(valid)
    elif isinstance(states, np.ndarray):
        raise ValueError(
            "states of a batch must be a [B, T, N, 5] array or a sequence of [T, N_b, 5] arrays; "
            f"got an array of shape {states.shape}"
        )
    else:
        scenes_states, scenes_valid = list(states), list(valid)
    n_scenes = len(scenes_states)
    egos = np.full(n_scenes, ego) if np.ndim(ego) == 0 else np.asarray(ego)
    if egos.shape != (n_scenes,):
        raise ValueError(f"ego must be one index or one per scene ({n_scenes}); got {ego!r}")
    if len(scenes_valid) != n_scenes:
        raise ValueError(f"got {n_scenes} scenes of states but {len(scenes_valid)} of valid")
    for b in range(n_scenes):
        e = egos[b].item() if isinstance(egos[b], np.generic) else egos[b]
        validate_scene(scenes_states[b], scenes_valid[b], e, radius, scene=None if single else b)
    padded_states, padded_valid = pad_scenes(scenes_states, scenes_valid)
    n_vehicles = np.array([s.shape[1] for s in scenes_states], dtype=np.int64)
    return padded_states, padded_valid, egos.astype(np.int64), n_vehicles


class SceneBuilder:
    """Scene tensors (eqs. 1–5, batched) from world-frame arrays of a fixed history length.

    What a predictor reads, built apart from any predictor: the wrapper builds its graph
    observation with it (its history length taken from the predictor it serves), and
    :class:`~scalenet_sim.predictors.Predictor` builds its inputs with it.

    Args:
        history_steps: T, the steps every scene must have.
        dt: their spacing [s] (for messages).
        radius: sensing radius [m] from the ego at the last step.
        name: who needs this T (for messages).
    """

    def __init__(
        self, history_steps: int = 8, dt: float = 0.5, radius: float = 50.0, name: str = "scene"
    ) -> None:
        check_radius(radius)
        self.history_steps = int(history_steps)
        self.dt = float(dt)
        self.radius = float(radius)
        self.name = name

    def __call__(
        self,
        states: np.ndarray | Sequence[np.ndarray],
        valid: np.ndarray | Sequence[np.ndarray],
        ego: int | Sequence[int] | np.ndarray = 0,
        *,
        single: bool = False,
    ) -> tuple[SceneTensors, np.ndarray]:
        """Validate and pad a batch; returns the tensors and each scene's vehicle count.

        Args:
            states: ``[B, T, N, 5]`` or a sequence of B ``[T, N_b, 5]`` world-frame arrays.
            valid: matching bool ``[B, T, N]`` or sequence of ``[T, N_b]``.
            ego: one ego index for all scenes or one per scene.
            single: the batch is one scene passed by a single-scene API (affects messages only).

        Raises:
            ValueError: bad arrays (:func:`validate_scene`), or T is not ``history_steps``.
        """
        padded_states, padded_valid, egos, n_vehicles = as_batch(
            states, valid, ego, self.radius, single=single
        )
        if padded_states.shape[1] != self.history_steps:
            raise ValueError(
                f"{self.name} predicts from T = {self.history_steps} history steps "
                f"({(self.history_steps - 1) * self.dt:g} s at {self.dt:g} s); got states with "
                f"T = {padded_states.shape[1]}"
            )
        scene = scene_tensors(
            torch.from_numpy(padded_states),
            torch.from_numpy(padded_valid),
            torch.from_numpy(egos),
            self.radius,
        )
        return scene, n_vehicles


def build_scene_graph_batch(
    states: np.ndarray | Sequence[np.ndarray],
    valid: np.ndarray | Sequence[np.ndarray],
    ego: int | Sequence[int] | np.ndarray = 0,
    radius: float = 50.0,
    *,
    single: bool = False,
) -> SceneGraphBatch:
    """Build the graphs of B scenes at once; scene b equals ``build_scene_graph`` of scene b.

    Args:
        states: ``[B, T, N, 5]`` array, or a sequence of B ``[T, N_b, 5]`` arrays (world frame).
        valid: matching ``[B, T, N]`` bool array or sequence of ``[T, N_b]`` arrays.
        ego: one ego index for all scenes, or one per scene.
        radius: sensing radius in metres from the ego at the last step.
        single: the batch is one scene passed by a single-scene API (affects messages only).
    """
    padded_states, padded_valid, egos, n_vehicles = as_batch(
        states, valid, ego, radius, single=single
    )
    tensors = scene_tensors(
        torch.from_numpy(padded_states),
        torch.from_numpy(padded_valid),
        torch.from_numpy(egos),
        float(radius),
    )
    normalized = normalize_edges(tensors.edges, tensors.valid, "row_sum")
    return SceneGraphBatch(
        nodes=tensors.nodes.numpy(),
        edges=tensors.edges.numpy(),
        edges_normalized=normalized.numpy(),
        valid=tensors.valid.numpy(),
        ego=egos,
        n_vehicles=n_vehicles,
        radius=float(radius),
    )


def build_scene_graph(
    states: np.ndarray, valid: np.ndarray, ego: int = 0, radius: float = 50.0
) -> SceneGraph:
    """Build the SCALE-Net graph (eqs. 1–5) of one scene.

    Args:
        states: ``[T, N, 5]`` world-frame (x, y, vx, vy, heading [rad]) of N vehicles over T steps.
        valid: ``[T, N]`` bool; invalid slots may hold anything (even NaN).
        ego: index of the ego vehicle (valid at every step).
        radius: metres from the ego at the last step; vehicles beyond it, or not valid at the last
            step, are left out of the graph (``valid`` False). ``math.inf`` keeps all.

    Returns:
        The :class:`SceneGraph`.

    Raises:
        ValueError: on malformed input (see :func:`validate_scene`).
    """
    if not isinstance(states, np.ndarray) or states.ndim != 3:
        validate_scene(states, valid, ego, radius)  # raises with the precise message
    return build_scene_graph_batch([states], [valid], [ego], radius, single=True).scene(0)
