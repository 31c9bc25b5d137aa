"""Features extractors of the Stable-Baselines3 policies, one per kind of observation.

Both read :class:`envs.ScaleNetObservation`'s Dict observation and plug into SB3 through
``policy_kwargs`` (:func:`agents.rl_config.policy_kwargs` says which kind gets which):

``kinematics``          :class:`KinematicsExtractor`: the wrapped env's own observation, flattened
``graph``               :class:`GraphPredictionExtractor` on SCALE-Net's scene graph now
``graph+predictions``   the same on the graph and every slot's predicted trajectory

or, for either graph kind, :class:`NearestAheadExtractor` (``TrainAgentConfig.nearest_ahead``):
the graph's nearest vehicles ahead at fixed rows, flattened, as Kinematics' MLP reads them.

:class:`GraphPredictionExtractor` embeds each slot (its state, and its predicted positions when
asked for), propagates over the normalised edge tensor (one EGCN-style step: a message per edge
channel), and pools with attention from the ego plus a masked max — invariant to the order of
slots 1..M and blind to empty slots. With ``relative_velocity`` each slot's input also holds its
velocity relative to the ego's (the closing speed): SCALE-Net's nodes carry every vehicle's own
velocity and its edges only |differences| (eqs. 2–4, unsigned), and the ego's edge row is its
own diagonal, so without it the signed closing speed that Kinematics' relative rows hand the MLP
exists nowhere before the read-out. With ``leader_readout`` the read-out also holds the vehicle
ahead in the ego's lane — the nearest present slot with x > 0 and |y| < half a lane width, its
input row (gap, lateral offset, velocities, and its predicted motion where predictions are read)
and its embedding after the message step, with a flag for "no leader" — the one neighbour a
car-follower's braking depends on, which attention and max pooling over every slot (behind and
beside too) must otherwise single out by themselves. Kinematics' MLP reads its nearest vehicle
ahead at a fixed row.

:class:`NearestAheadExtractor` is the representation control of the ablation: it gives the graph
kinds Kinematics' own field of view and read-out — highway-env's ``KinematicObservation`` (its
default ``see_behind=False``, ``order="sorted"``) lists the vehicles less than two vehicle
lengths behind the ego or anywhere ahead, nearest first by longitudinal distance, ego-relative,
at fixed rows of one flat vector — taken from the graph's nodes (within its sensing radius), so
``graph`` and ``graph+predictions`` differ only in the predicted-motion columns of the same rows,
and the pair differs from the kinematics agent only in where the rows come from and in those
columns.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from envs import spec

__all__ = ["GraphPredictionExtractor", "KinematicsExtractor", "NearestAheadExtractor"]


_POSITION_SCALE = 50.0  # [m] the sensing radius
_SPEED_SCALE = 30.0  # [m/s]
_LANE_WIDTH = 4.0  # [m] highway-env's StraightLane.DEFAULT_WIDTH
_LANE_HALF_WIDTH = 2.0  # [m] half of highway-env's lane width (StraightLane.DEFAULT_WIDTH, 4 m)
_LATERAL_SCALE = 10.0  # [m] two and a half lanes: adjacent lanes 0.4 apart
_BEHIND = 10.0  # [m] Kinematics' see_behind=False keeps vehicles up to 2 × 5 m (length) behind
#: highway-env's Kinematics normalisation (``normalize`` and ``clip`` on, its default
#: ``features_range``) on the RL training road (highway-fast's 3 lanes): x within ±5 × 40 m/s
#: (``Vehicle.MAX_SPEED``), y within ± lane width × lanes, velocities within ±2 × 40 m/s.
KINEMATICS_RANGE = {"x": 200.0, "y": _LANE_WIDTH * 3, "v": 80.0}
SCALINGS = ("graph", "kinematics")


class KinematicsExtractor(BaseFeaturesExtractor):
    """The ``kinematics`` kind: the policy sees only ``observation`` (the env's own), flattened."""

    def __init__(self, observation_space: spaces.Dict) -> None:
        inner = observation_space[spec.INNER]
        super().__init__(observation_space, int(np.prod(inner.shape)))

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Flatten ``observation``."""
        return observations[spec.INNER].flatten(1).float()


class GraphPredictionExtractor(BaseFeaturesExtractor):
    """Slot-order-invariant, mask-respecting features of the scene graph and predictions.

    Args:
        observation_space: the wrapper's Dict space.
        features_dim: size of the output.
        hidden: width of the per-vehicle embeddings.
        use_predictions: read ``predictions`` / ``prediction_mask`` (``graph+predictions``).
        relative_velocity: every slot's input also holds (vx, vy) minus the ego's, scaled like
            the velocities (zero for the ego itself).
        leader_readout: the read-out also holds the vehicle ahead in the ego's lane (its input
            row, its embedding and a presence flag; zeros and flag 0 when there is none).
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        features_dim: int = 128,
        hidden: int = 64,
        use_predictions: bool = True,
        relative_velocity: bool = False,
        leader_readout: bool = False,
    ) -> None:
        super().__init__(observation_space, features_dim)
        _check_keys("GraphPredictionExtractor", observation_space)
        self.use_predictions = use_predictions
        self.relative_velocity = relative_velocity
        self.leader_readout = leader_readout
        self.slots = observation_space[spec.NODES].shape[0]
        self.future_steps = observation_space[spec.PREDICTIONS].shape[1]
        self.channels = observation_space[spec.EDGES].shape[-1]
        width = 5 + 1 + (2 if relative_velocity else 0)
        width += (2 * self.future_steps + 1) if use_predictions else 0
        self.encoder = nn.Sequential(
            nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )
        self.self_weight = nn.Linear(hidden, hidden)
        self.edge_weight = nn.Linear(self.channels * hidden, hidden, bias=False)
        self.query = nn.Linear(hidden, hidden)
        self.key = nn.Linear(hidden, hidden)
        self.value = nn.Linear(hidden, hidden)
        self.input_width = width
        readout = 3 * hidden + ((width + hidden + 1) if leader_readout else 0)
        self.head = nn.Sequential(nn.Linear(readout, features_dim), nn.ReLU())

    def slot_inputs(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Per-slot input features ``[B, M+1, width]`` (scaled; zero for empty slots)."""
        nodes = obs[spec.NODES].float()
        scale = nodes.new_tensor(
            [_POSITION_SCALE, _POSITION_SCALE, _SPEED_SCALE, _SPEED_SCALE, np.pi]
        )
        parts = [nodes / scale]
        is_ego = torch.zeros_like(nodes[..., :1])
        is_ego[:, 0] = 1.0
        parts.append(is_ego)
        if self.relative_velocity:
            # the closing speed, signed: the slot's velocity minus the ego's (ego frame now)
            parts.append((nodes[..., 2:4] - nodes[:, :1, 2:4]) / _SPEED_SCALE)
        if self.use_predictions:
            batch = nodes.shape[0]
            future = obs[spec.PREDICTIONS].float()  # [B, M, F, 2], ego frame now
            # relative to the slot's position now: the motion it is predicted to make
            motion = (future - nodes[:, 1:, None, :2]) / _POSITION_SCALE
            has = obs[spec.PREDICTION_MASK].float()[..., None]  # [B, M, 1]
            motion = motion.flatten(2) * has
            pad = nodes.new_zeros(batch, 1, motion.shape[-1] + 1)
            parts.append(torch.cat([pad, torch.cat([motion, has], -1)], 1))
        mask = obs[spec.NODE_MASK].float()[..., None]
        return torch.cat(parts, -1) * mask

    @staticmethod
    def leader(obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The slot of the vehicle ahead in the ego's lane, ``([B] index into 1..M, [B] bool)``.

        The nearest present slot with x > 0 and |y| < half a lane width (ego frame now); the
        index is 0 (the first non-ego slot) and the flag False where there is none.
        """
        nodes = obs[spec.NODES].float()[:, 1:]
        present = obs[spec.NODE_MASK][:, 1:] > 0
        ahead = present & (nodes[..., 0] > 0) & (nodes[..., 1].abs() < _LANE_HALF_WIDTH)
        gap = torch.where(ahead, nodes[..., 0], torch.full_like(nodes[..., 0], float("inf")))
        has = ahead.any(-1)
        return torch.where(has, gap.argmin(-1), torch.zeros_like(has, dtype=torch.long)), has

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Features ``[B, features_dim]``: embed, one edge-channel message step, pool."""
        mask = obs[spec.NODE_MASK].float()  # [B, M+1]
        inputs = self.slot_inputs(obs)
        h = self.encoder(inputs) * mask[..., None]
        edges = obs[spec.EDGES].float() * mask[:, :, None, None] * mask[:, None, :, None]
        # one message per edge channel: Σ_j E_ij^k h_j, k = 1 … K
        messages = torch.einsum("bijk,bjh->bikh", edges, h).flatten(2)
        h = torch.relu(self.self_weight(h) + self.edge_weight(messages)) * mask[..., None]
        ego, others = h[:, 0], h[:, 1:]
        present = mask[:, 1:] > 0
        logits = torch.einsum("bh,bmh->bm", self.query(ego), self.key(others))
        logits = logits / np.sqrt(h.shape[-1])
        logits = logits.masked_fill(~present, float("-inf"))
        weights = torch.softmax(logits, -1).nan_to_num(0.0)  # no vehicles: zeros
        attended = torch.einsum("bm,bmh->bh", weights, self.value(others))
        pooled = others.masked_fill(~present[..., None], float("-inf")).amax(1)
        pooled = torch.where(present.any(-1, keepdim=True), pooled, torch.zeros_like(pooled))
        parts = [ego, attended, pooled]
        if self.leader_readout:
            index, has = self.leader(obs)
            rows = torch.arange(index.shape[0], device=index.device)
            flag = has.float()[:, None]
            parts += [inputs[:, 1:][rows, index] * flag, others[rows, index] * flag, flag]
        return self.head(torch.cat(parts, -1))


def _check_keys(name: str, observation_space: spaces.Dict) -> None:
    for key in (spec.NODES, spec.EDGES, spec.NODE_MASK, spec.PREDICTIONS, spec.PREDICTION_MASK):
        if key not in observation_space.spaces:
            raise ValueError(
                f"{name} reads the ScaleNetObservation Dict; key {key!r} is missing "
                f"(got {sorted(observation_space.spaces)})"
            )


class NearestAheadExtractor(BaseFeaturesExtractor):
    """The graph's ``vehicles`` nearest vehicles ahead at fixed rows, flattened (no learning).

    Row 0 is the ego, rows 1..``vehicles`` the present slots with x > −10 m (ego frame now:
    ahead, or less than two vehicle lengths behind), nearest first by |x| — Kinematics' field of
    view and order — zeros where there are fewer. Each row, with ``scaling`` ``"graph"``:
    presence, x / 50 m, y / 10 m, (vx, vy) minus the ego's / 30 m/s, (vx, vy) / 30 m/s (the ego
    row: presence and its own velocity); with ``scaling`` ``"kinematics"``, highway-env's
    Kinematics numbers (``absolute`` False, ``normalize`` and ``clip`` on): presence, the offset
    from the ego in the world frame x / 200 m, y / 12 m, the velocity minus the ego's / 80 m/s,
    each clipped to [−1, 1], and the ego row presence, its world x / 200 m and y / 12 m and its
    velocity / 80 m/s, clipped (:data:`KINEMATICS_RANGE`: the 3-lane training road's ranges) —
    Kinematics' own rows as far as the graph's sensing radius reaches; ``lanes`` sets the y
    range (highway-env's: 4 m per lane of the road, 12 m on the 3-lane training road). With
    ``use_predictions`` each row also holds the slot's predicted motion (each future position
    minus its position now, ego frame, / 50 m) and its prediction flag, zero for the ego. The
    policy's MLP (``net_arch`` [256, 256], as the kinematics agent's) does the rest, as it does
    on Kinematics' flattened rows.

    Args:
        observation_space: the wrapper's Dict space.
        vehicles: rows besides the ego's (Kinematics' ``vehicles_count`` 5 is the ego and 4).
        use_predictions: add the predicted-motion columns (``graph+predictions``).
        scaling: ``"graph"`` or ``"kinematics"``, the rows' numbers (above).
        lanes: ``scaling`` ``"kinematics"``: the lanes of the road trained on (the y range).
    """

    BASE_COLUMNS = 7
    KINEMATICS_COLUMNS = 5

    def __init__(
        self,
        observation_space: spaces.Dict,
        vehicles: int = 4,
        use_predictions: bool = True,
        scaling: str = "graph",
        lanes: int = 3,
    ) -> None:
        _check_keys("NearestAheadExtractor", observation_space)
        if isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1:
            raise ValueError(f"lanes must be a positive integer; got {lanes!r}")
        if isinstance(vehicles, bool) or not isinstance(vehicles, int) or vehicles < 1:
            raise ValueError(f"vehicles must be a positive integer; got {vehicles!r}")
        if scaling not in SCALINGS:
            raise ValueError(f"scaling must be one of {SCALINGS}; got {scaling!r}")
        future_steps = observation_space[spec.PREDICTIONS].shape[1]
        base = self.BASE_COLUMNS if scaling == "graph" else self.KINEMATICS_COLUMNS
        row = base + ((2 * future_steps + 1) if use_predictions else 0)
        super().__init__(observation_space, (1 + vehicles) * row)
        self.vehicles = vehicles
        self.use_predictions = use_predictions
        self.scaling = scaling
        self.lanes = lanes
        self.row_width = row

    def nearest(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``([B, vehicles] index into slots 1..M, [B, vehicles] bool)``, nearest first.

        Rows past the last vehicle in view hold index 0 and flag False.
        """
        nodes = obs[spec.NODES].float()[:, 1:]
        present = obs[spec.NODE_MASK][:, 1:] > 0
        in_view = present & (nodes[..., 0] > -_BEHIND)
        key = torch.where(in_view, nodes[..., 0].abs(), torch.full_like(nodes[..., 0], np.inf))
        slots = key.shape[1]
        if slots < self.vehicles:  # fewer slots than rows: pad with "nobody"
            key = torch.cat([key, key.new_full((key.shape[0], self.vehicles - slots), np.inf)], 1)
        order = torch.sort(key, dim=-1, stable=True).indices[:, : self.vehicles]
        has = torch.gather(key, 1, order).isfinite()
        return torch.where(has, order, torch.zeros_like(order)), has

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Features ``[B, (1 + vehicles) · row_width]``."""
        nodes = obs[spec.NODES].float()
        ego_velocity = nodes[:, :1, 2:4]
        index, has = self.nearest(obs)
        picked = torch.gather(nodes[:, 1:], 1, index[..., None].expand(-1, -1, nodes.shape[-1]))
        flag = has.float()[..., None]
        if self.scaling == "kinematics":
            span = {**KINEMATICS_RANGE, "y": _LANE_WIDTH * self.lanes}
            others, ego = self._kinematics_rows(obs, picked, ego_velocity, flag, span)
        else:
            others = [
                flag,
                picked[..., :1] / _POSITION_SCALE,
                picked[..., 1:2] / _LATERAL_SCALE,
                (picked[..., 2:4] - ego_velocity) / _SPEED_SCALE,
                picked[..., 2:4] / _SPEED_SCALE,
            ]
            ego = [nodes.new_ones(nodes.shape[0], 1, 1), nodes.new_zeros(nodes.shape[0], 1, 4)]
            ego.append(ego_velocity / _SPEED_SCALE)
        if self.use_predictions:
            future = obs[spec.PREDICTIONS].float()  # [B, M, F, 2], ego frame now
            known = obs[spec.PREDICTION_MASK].float()  # [B, M]
            rows = torch.arange(index.shape[0], device=index.device)[:, None]
            motion = (future[rows, index] - picked[..., None, :2]) / _POSITION_SCALE
            known = known[rows, index][..., None]
            others += [motion.flatten(2) * known, known]
            ego.append(nodes.new_zeros(nodes.shape[0], 1, 2 * future.shape[2] + 1))
        table = torch.cat([torch.cat(ego, -1), torch.cat(others, -1) * flag], 1)
        return table.flatten(1)

    @staticmethod
    def _kinematics_rows(
        obs: dict[str, torch.Tensor],
        picked: torch.Tensor,
        ego_velocity: torch.Tensor,
        flag: torch.Tensor,
        span: dict[str, float] = KINEMATICS_RANGE,
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """The rows' base columns as Kinematics computes them: world frame, its ranges, clipped."""
        pose = obs[spec.EGO_POSE].float()  # [B, 3]: world x, y, heading
        cos, sin = pose[:, 2].cos()[:, None, None], pose[:, 2].sin()[:, None, None]

        def world(xy: torch.Tensor) -> torch.Tensor:  # ego frame -> world axes
            x, y = xy[..., :1], xy[..., 1:2]
            return torch.cat([cos * x - sin * y, sin * x + cos * y], -1)

        position = picked.new_tensor([span["x"], span["y"]])
        offset = world(picked[..., :2]) / position
        closing = world(picked[..., 2:4] - ego_velocity) / span["v"]
        others = [flag, torch.cat([offset, closing], -1).clamp(-1.0, 1.0)]
        own = torch.cat([pose[:, None, :2] / position, world(ego_velocity) / span["v"]], -1)
        ego = [flag.new_ones(flag.shape[0], 1, 1), own.clamp(-1.0, 1.0)]
        return others, ego
