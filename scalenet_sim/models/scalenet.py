"""SCALE-Net (EGCN interaction embedding + LSTM encoder-decoder) and V-LSTM (no interaction)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

import torch
from torch import nn

from scalenet_sim.graph import EdgeNormalization, SceneTensors
from scalenet_sim.models.common import (
    MAX_WIDTH,
    Activation,
    Histories,
    TrajectoryConfig,
    TrajectoryModel,
    lstm_flops,
    make_activation,
    make_mlp,
    mlp_flops,
    require_field,
    require_int_range,
    require_sizes,
    run_decoder,
    run_encoder,
    scale_states,
)
from scalenet_sim.models.egcn import EGCN, attention_from_rows

__all__ = [
    "LANE_WIDTH",
    "RELATIONS",
    "SLOT_FEATURES",
    "VLSTM",
    "ScaleNet",
    "ScaleNetConfig",
    "VLSTMConfig",
    "lane_neighbour_edges",
    "lane_neighbours",
    "lane_slots",
    "proximity_edges",
    "relation_masks",
    "slot_features",
]

DecoderInput = Literal["encoding", "none"]
EdgeFeatures = Literal["difference", "proximity", "signed"]
Neighbourhood = Literal["all", "lanes"]
ChannelAggregation = Literal["sum", "separate"]
Interaction = Literal["egcn", "lane_slots"]
Relations = Literal["none", "lane_slots"]

LANE_WIDTH = 4.0
"""[m] highway-env's lane width (``StraightLane.DEFAULT_WIDTH``): the lateral offset the
``"lanes"`` neighbourhood rounds to a lane."""


@dataclass(frozen=True)
class VLSTMConfig(TrajectoryConfig):
    """The LSTM encoder-decoder of SCALE-Net's trajectory predictor (paper Sec. V)."""

    encoder_hidden: int = 256
    """Encoder LSTM state size (paper: 256)."""
    decoder_hidden: int = 256
    """Decoder LSTM state size (paper: 256). When equal to ``encoder_hidden`` the decoder starts
    from the encoder's final state, otherwise from zeros."""
    decoder_input: DecoderInput = "encoding"
    """Decoder input at every future step: ``"encoding"`` — the encoder's final hidden state
    (repeated); ``"none"`` — nothing (a constant zero), the encoding reaches the decoder only
    through its initial state. The paper leaves this open."""
    decoder_activation: Activation = "relu"
    """Applied to the decoder outputs before the MLP (the paper's "ReLU activation")."""
    mlp_hidden: tuple[int, ...] = (128,)
    """Hidden sizes of the output MLP (decoder output → … → 2 per future step)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("encoder_hidden", "decoder_hidden"):
            require_int_range(self, name, 1, MAX_WIDTH, "MAX_WIDTH")
        require_sizes(self, "mlp_hidden")
        self._check_choice("decoder_input")
        self._check_choice("decoder_activation")


@dataclass(frozen=True)
class ScaleNetConfig(VLSTMConfig):
    """SCALE-Net: three EGCN layers + batch norm feeding the V-LSTM encoder-decoder."""

    gcn_features: tuple[int, ...] = (32, 32, 32)
    """f_gcn of each EGCN layer (the paper uses three; its Fig. 2 with the sizes is not in the
    text). f_gcn^0 = 5, the node features."""
    attention_filters: tuple[int, ...] = (4, 4, 4)
    """f_att of each EGCN layer (columns of W_att). Eq. 6 uses W_att only through the 4×4
    positive semi-definite matrix W_att W_attᵀ, whose rank is min(4, f_att): any f_att ≥ 4 spans
    the same family of attentions, so 4 is the largest value that adds expressiveness."""
    edge_features: EdgeFeatures = "difference"
    """What the attention reads: ``"difference"`` — the paper's E (eqs. 2–5, |X̄_j − X̄_i| per
    channel), under which a row's weight grows with a neighbour's distance; ``"proximity"`` (not
    in the paper) — ``exp(−|X̄_j − X̄_i| / s_k)`` per channel k with the scales
    ``proximity_scales``, so the nearest vehicles (a leader, a car alongside) weigh most; its
    diagonal follows eq. 5 on the transformed entries; ``"signed"`` (not in the paper) — the
    paper's entries with the sign of ``X̄_j − X̄_i`` put back (a car ahead and one behind at the
    same distance get opposite weights instead of equal ones), normalised by the same row sums
    of |E| (so the diagonal of eq. 5 still weighs 1/2 and each row's absolute weights sum to 1).
    Same parameters in every case."""
    proximity_scales: tuple[float, float, float, float] = (20.0, 4.0, 5.0, 1.0)
    """[m, m, m/s, m/s] s_k of ``"proximity"`` for (x, y, vx, vy): about a car-following
    distance, a lane width, a closing speed that matters, a lane change's lateral speed."""
    edge_normalization: EdgeNormalization = "row_sum"
    """Row normalisation Ê of the edges, see :func:`scalenet_sim.graph.normalize_edges`."""
    attention_guard: float = 1e-2
    """Relative floor of eq. 7's denominator (see ``normalize_attention`` in the egcn module)."""
    batch_norm: bool = True
    """Batch normalisation (over the valid vehicles) after the last EGCN layer, as in the paper."""
    node_velocity_change: bool = False
    """Not in the paper: give the first EGCN layer each vehicle's velocity change over the last
    second too (Δvx, Δvy between history step t and t − 2, scaled as velocities; 0 where either
    step is unobserved), so what a neighbour did lately (a leader braking) can reach a target
    through the graph, not only through its own encoder. H^0 then has 7 features."""
    neighbourhood: Neighbourhood = "all"
    """Which pairs the graph connects. ``"all"`` — the paper's: every pair within the sensing
    radius. ``"lanes"`` (not in the paper) — each vehicle's lane neighbours only, the vehicles an
    IDM/MOBIL driver reacts to: the nearest ahead and the nearest behind in its own lane and in
    each adjacent lane (lateral offset rounded to lanes of ``LANE_WIDTH``), at most six; the
    pairs are chosen afresh at every history step, the diagonal follows eq. 5 over the pairs
    kept. A leader's state then reaches its follower through a handful of pairs instead of
    being averaged with every vehicle within the radius."""
    channel_aggregation: ChannelAggregation = "sum"
    """How eq. 8 combines the four edge channels. ``"sum"`` — the paper's:
    ``Σ_k A_adj[:, :, k] H W_gcn`` with one ``W_gcn``, so a pair's four channels become one
    weight. ``"separate"`` (not in the paper) — one ``W_gcn^k`` per channel
    (``EGCN(separate_channels=True)``), so a channel's information about a pair is kept apart
    from the others' (with ``"signed"`` edges, a car ahead and one behind then reach a target
    with opposite x-channel weights instead of cancelling against the velocity channels)."""
    relations: Relations = "none"
    """Whether eq. 8 tells neighbours apart. ``"none"`` — the paper's: one ``W_gcn`` for every
    pair. ``"lane_slots"`` (not in the paper; needs ``neighbourhood="lanes"``) — an R-GCN-style
    EGCN: a neighbour's message goes through the weight of its lane slot (:func:`lane_slots`:
    own lane, the lane at +y, the lane at −y × ahead, behind) and the vehicle's own through a
    seventh, so the car in front and the one behind no longer reach a target through the same
    weights; eqs. 6–7's attention and row normalisation stay as they are. W_gcn is then
    ``[f_in, 7·f_out]`` per layer; still one pass per scene."""
    relative_messages: bool = False
    """With ``relations="lane_slots"`` (not in the paper): a lane-slot neighbour's message is its
    embedding minus the receiver's, ``(H_j − H_i) W_gcn^r`` (gaps and closing speeds at the first
    layer, as the lane-slot diagnostic reads them), the self relation's ``H_i`` itself
    (``EGCN(relative=True)``)."""
    relation_attention: bool = True
    """With ``relations="lane_slots"``: False (an ablation, not the paper) drops eqs. 6–7 — every
    lane-slot neighbour's (and the self's) message weighs 1, no attention, no row normalisation
    (``EGCN(attention=False)``), so with ``relative_messages`` the first layer reads the
    gaps and closing speeds to the six neighbours linearly, as the lane-slot diagnostic does."""
    interaction: Interaction = "egcn"
    """What joins each target's encoder input at every history step. ``"egcn"`` — the paper's
    H^L. ``"lane_slots"`` (not in the paper; a diagnostic, not SCALE-Net) — no graph
    convolution at all: the target's six lane neighbours at that step (:func:`lane_slots`), each
    as a presence flag and its relative (x, y, vx, vy) scaled as the inputs, 30 features in fixed
    slots — what ``benchmarks/interaction_headroom.py``'s probe reads, so a model trained this
    way shows what the same training recipe gets out of the neighbours without eqs. 6–8. The
    EGCN fields are then unused (no EGCN is built)."""

    #: Fields added after checkpoints were shipped → the value configs without them meant.
    ADDED_FIELDS = MappingProxyType(
        {
            "edge_features": "difference",
            "proximity_scales": (20.0, 4.0, 5.0, 1.0),
            "node_velocity_change": False,
            "neighbourhood": "all",
            "channel_aggregation": "sum",
            "interaction": "egcn",
            "relations": "none",
            "relative_messages": False,
            "relation_attention": True,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        require_sizes(self, "gcn_features", min_length=1)
        require_field(
            self,
            "attention_filters",
            len(self.attention_filters) == len(self.gcn_features),
            f"one value per EGCN layer ({len(self.gcn_features)})",
        )
        require_sizes(self, "attention_filters", min_length=1)
        # |Ã| ≤ 1 / guard (see normalize_attention): a floor above the row's absolute sum only
        # shrinks every attention, so 1 is the largest meaningful value. Also refuses NaN.
        require_field(self, "attention_guard", 0 <= self.attention_guard <= 1, "a number in [0, 1]")
        self._check_choice("edge_normalization")
        self._check_choice("edge_features")
        self._check_choice("neighbourhood")
        self._check_choice("channel_aggregation")
        self._check_choice("interaction")
        self._check_choice("relations")
        require_field(
            self,
            "relative_messages",
            isinstance(self.relative_messages, bool)
            and (not self.relative_messages or self.relations == "lane_slots"),
            "a bool, True only with relations 'lane_slots'",
        )
        require_field(
            self,
            "relation_attention",
            isinstance(self.relation_attention, bool)
            and (self.relation_attention or self.relations == "lane_slots"),
            "a bool, False only with relations 'lane_slots'",
        )
        require_field(
            self,
            "relations",
            self.relations == "none"
            or (self.neighbourhood == "lanes" and self.channel_aggregation == "sum"),
            "'none' unless neighbourhood is 'lanes' and channel_aggregation 'sum' (its relations "
            "are the lane slots, one weight per slot instead of one per channel)",
        )
        require_field(
            self,
            "proximity_scales",
            len(self.proximity_scales) == 4
            and all(isinstance(v, int | float) and math.isfinite(v) and v > 0
                    for v in self.proximity_scales),
            "four positive numbers (x, y, vx, vy)",
        )  # fmt: skip


def proximity_edges(edges: torch.Tensor, scales: Sequence[float]) -> torch.Tensor:
    """The ``"proximity"`` edges: ``exp(−E / s_k)`` on every pair the paper's E connects.

    ``edges`` is E ``[..., N, N, 4]`` (eqs. 2–5). A pair is connected where E is nonzero in some
    channel off the diagonal (both vehicles valid, the receiver not the ego); there the entry
    becomes ``exp(−E[..., k] / s_k)``, elsewhere 0, and the diagonal is eq. 5 again: the row's
    sum per channel, or 1 where that is 0.
    """
    n = edges.shape[-2]
    off_diagonal = ~torch.eye(n, dtype=torch.bool, device=edges.device)
    connected = (edges.abs().sum(dim=-1) > 0) & off_diagonal
    scale = torch.as_tensor(scales, dtype=edges.dtype, device=edges.device)
    near = torch.exp(-edges / scale) * connected[..., None]
    diagonal = near.sum(dim=-2)
    index = torch.arange(n, device=edges.device)
    near[..., index, index, :] = torch.where(diagonal > 0, diagonal, 1.0)
    return near


def lane_slots(
    nodes: torch.Tensor, edges: torch.Tensor, lane_width: float = LANE_WIDTH
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each receiver's six lane-neighbour slots: ``(index, found)``, both ``[..., N, 6]``.

    Slots in the order (own lane, the lane at +y, the lane at −y) × (ahead, behind): among the
    pairs E connects (off the diagonal, nonzero in some channel: both vehicles valid, the
    receiver not the ego), the vehicle j nearest in ``|x_j − x_i|`` ahead (``x_j > x_i``) or
    behind (``x_j ≤ x_i``) of i whose lateral offset ``y_j − y_i`` rounds to that lane.
    ``found`` is False where a slot is empty (its ``index`` is then meaningless).

    Args:
        nodes: ``[..., N, ≥ 2]`` node features X (eq. 1; x, y first, metres).
        edges: ``[..., N, N, 4]`` E (eqs. 2–5).
        lane_width: metres per lane.
    """
    x, y = nodes[..., 0], nodes[..., 1]
    dx = x[..., None, :] - x[..., :, None]  # [..., i, j] = x_j − x_i
    lane = torch.round((y[..., None, :] - y[..., :, None]) / lane_width)
    n = nodes.shape[-2]
    eye = torch.eye(n, dtype=torch.bool, device=nodes.device)
    connected = (edges.abs().sum(dim=-1) > 0) & ~eye
    distance = dx.abs()
    index, found = [], []
    for offset in (0.0, 1.0, -1.0):
        in_lane = connected & (lane == offset)
        for side in (in_lane & (dx > 0), in_lane & (dx <= 0)):
            nearest = torch.where(side, distance, math.inf).argmin(dim=-1, keepdim=True)
            index.append(nearest)
            found.append(torch.gather(side, -1, nearest))  # False where the lane side is empty
    return torch.cat(index, dim=-1), torch.cat(found, dim=-1)


def lane_neighbours(
    nodes: torch.Tensor, edges: torch.Tensor, lane_width: float = LANE_WIDTH
) -> torch.Tensor:
    """``keep[..., i, j]``: whether j is in one of receiver i's :func:`lane_slots`, ``[..., N, N]``.

    The nearest vehicle ahead and the nearest behind in i's own lane and in each adjacent lane.

    Args:
        nodes: ``[..., N, ≥ 2]`` node features X (eq. 1; x, y first, metres).
        edges: ``[..., N, N, 4]`` E (eqs. 2–5).
        lane_width: metres per lane.
    """
    index, found = lane_slots(nodes, edges, lane_width)
    # a count per pair, not a bool scatter: an empty slot's index may repeat a filled one's
    count = torch.zeros(edges.shape[:-1], dtype=torch.int32, device=edges.device)
    return count.scatter_add_(-1, index, found.to(torch.int32)) > 0


RELATIONS = 7
"""Relation types of ``ScaleNetConfig(relations="lane_slots")``: the six lane slots and the self."""


def relation_masks(
    index: torch.Tensor,
    found: torch.Tensor,
    valid: torch.Tensor,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """``M[..., i, r, j]``: 1 where j fills receiver i's lane slot r (r < 6) or j = i (r = 6).

    From :func:`lane_slots`' ``index`` and ``found`` (``[..., N, 6]``) and ``valid`` (``[..., N]``);
    ``[..., N, 7, N]`` of ``dtype``, 0 elsewhere.
    """
    n = index.shape[-2]
    masks = torch.nn.functional.one_hot(index, n).to(dtype) * found[..., None]
    own = torch.diag_embed(valid.to(dtype))[..., :, None, :]  # [..., N, 1, N]
    return torch.cat((masks, own), dim=-2)


SLOT_FEATURES = 30
"""Inputs of the ``"lane_slots"`` interaction per step: six slots × (presence, Δx, Δy, Δvx, Δvy)."""


def slot_features(
    nodes: torch.Tensor, edges: torch.Tensor, config: TrajectoryConfig
) -> torch.Tensor:
    """The ``"lane_slots"`` interaction: ``[..., N, 30]`` per receiver and step.

    For each of the six :func:`lane_slots`: a presence flag and the neighbour's (x, y, vx, vy)
    minus the receiver's, scaled as the model's inputs (``scale_states``); zeros where empty.
    """
    index, found = lane_slots(nodes, edges)
    bar = scale_states(nodes, config)[..., :4]  # [..., N, 4]
    flat = index.flatten(-2)  # [..., N·6]
    picked = torch.gather(bar, -2, flat[..., None].expand(*flat.shape, 4))
    picked = picked.view(*index.shape, 4)  # [..., N, 6, 4]
    relative = (picked - bar[..., :, None, :]) * found[..., None]
    out = torch.cat((found[..., None].to(nodes.dtype), relative), dim=-1)
    return out.flatten(-2)


def lane_neighbour_edges(
    edges: torch.Tensor, nodes: torch.Tensor, valid: torch.Tensor, lane_width: float = LANE_WIDTH
) -> torch.Tensor:
    """E of the ``"lanes"`` neighbourhood: the pairs of :func:`lane_neighbours` only.

    Off the diagonal, E where j is a lane neighbour of i and 0 elsewhere; the diagonal is eq. 5
    over what is kept (the row's sum per channel, or 1 where that is 0) for valid vehicles.

    Args:
        edges: ``[..., N, N, 4]`` E (eqs. 2–5).
        nodes: ``[..., N, 5]`` X.
        valid: ``[..., N]`` bool.
        lane_width: metres per lane.
    """
    off = edges * lane_neighbours(nodes, edges, lane_width)[..., None]
    row_sum = off.sum(dim=-2)  # [..., N, 4]
    diagonal = torch.where(row_sum != 0, row_sum, 1.0) * valid[..., None]
    index = torch.arange(edges.shape[-2], device=edges.device)
    off[..., index, index, :] = diagonal
    return off


def velocity_change(nodes: torch.Tensor, valid: torch.Tensor, steps: int = 2) -> torch.Tensor:
    """Each vehicle's velocity change over ``steps`` history steps, ``[B, T, N, 2]``.

    (vx, vy) at step t minus at step t − ``steps``, from node features ``[B, T, N, ≥ 4]``; 0
    where either step is not observed, and for the first ``steps`` steps.
    """
    out = torch.zeros(*nodes.shape[:-1], 2, dtype=nodes.dtype, device=nodes.device)
    both = (valid[:, steps:] & valid[:, :-steps])[..., None]
    out[:, steps:] = torch.where(both, nodes[:, steps:, :, 2:4] - nodes[:, :-steps, :, 2:4], 0.0)
    return out


def signed_rows(rows: torch.Tensor, nodes: torch.Tensor) -> torch.Tensor:
    """The ``"signed"`` edges in the receiver layout: ``P[g, i, l, k] · sign(X_i,k − X_l,k)``.

    ``rows`` is P of :func:`_receiver_rows` (``P[g, i, l, k] = Ê[g, l, i, k]``, the context from
    ``i`` to ``l``, ``|X̄_i − X̄_l|`` before normalisation) and ``nodes`` X ``[G, N, 5]`` (eq. 1).
    X̄ is X's (x, y, vx, vy). The diagonal (and any tie, where the entry is 0 anyway) keeps its
    sign: +1.
    """
    bar = nodes[..., :4]
    difference = bar[..., :, None, :] - bar[..., None, :, :]  # [G, i, l, k] = X_i − X_l
    return torch.where(difference < 0, -rows, rows)


def _receiver_rows(
    edges: torch.Tensor, valid: torch.Tensor, mode: EdgeNormalization
) -> torch.Tensor:
    """``P[g, i, l, k] = Ê[g, l, i, k]`` (``receiver_rows``), normalised and transposed in one pass.

    ``Ê = E · (valid / row scale)`` is written straight into P's layout.

    The same numbers as :func:`scalenet_sim.graph.normalize_edges` (a product by the reciprocal
    of the row scale instead of a division: ≤ 1 ulp apart).
    """
    if mode == "none":
        return edges.transpose(-3, -2).contiguous()
    if mode == "row_sum":
        scale = edges.sum(dim=-2, keepdim=True)
    elif mode == "row_max":
        scale = edges.amax(dim=-2, keepdim=True)
    else:
        raise ValueError(f"edge normalisation must be 'row_sum', 'row_max' or 'none'; got {mode!r}")
    factor = torch.where(scale > 0, 1.0 / scale, 1.0) * valid[..., :, None, None]  # [G, N, 1, 4]
    out = torch.empty_like(edges)
    return torch.mul(edges.transpose(-3, -2), factor.transpose(-3, -2), out=out)


class _Seq2Seq(TrajectoryModel):
    """The encoder-decoder shared by V-LSTM and SCALE-Net; subclasses add per-step features."""

    config: VLSTMConfig

    def __init__(self, config: VLSTMConfig, extra_features: int) -> None:
        super().__init__(config)
        self.encoder = nn.LSTM(5 + extra_features, config.encoder_hidden, batch_first=True)
        decoder_in = config.encoder_hidden if config.decoder_input == "encoding" else 1
        self.decoder = nn.LSTM(decoder_in, config.decoder_hidden, batch_first=True)
        self.decoder_activation = make_activation(config.decoder_activation)
        self.mlp_sizes = (config.decoder_hidden, *config.mlp_hidden, 2)
        self.mlp = make_mlp(self.mlp_sizes)

    def step_features(self, scene: SceneTensors, histories: Histories) -> torch.Tensor | None:
        """Extra encoder inputs ``[M, T, F]`` per history step (none for V-LSTM)."""
        return None

    def predict_raw(self, scene: SceneTensors, histories: Histories) -> torch.Tensor:
        """Encode each target's own-frame history (+ step features), decode F future steps."""
        config = self.config
        inputs = scale_states(histories.own, config)
        extra = self.step_features(scene, histories)
        if extra is not None:
            inputs = torch.cat((inputs, extra), dim=-1)
        h, c = run_encoder(self.encoder, inputs, histories.lengths)
        steps = config.future_steps
        # The decoder's input is the same at every step: run_decoder projects it once.
        dec_in = h if config.decoder_input == "encoding" else h.new_zeros(len(h), 1)
        state = (h, c) if config.decoder_hidden == config.encoder_hidden else None
        out = run_decoder(self.decoder, dec_in, steps, state)
        return self.mlp(self.decoder_activation(out))

    def _seq2seq_flops(self, targets: int) -> dict[str, int]:
        config = self.config
        return {
            "encoder": lstm_flops(
                self.encoder.input_size, config.encoder_hidden, targets, config.history_steps
            ),
            "decoder": lstm_flops(
                self.decoder.input_size,
                config.decoder_hidden,
                targets,
                config.future_steps,
                constant_input=True,
                initial_state=config.decoder_hidden == config.encoder_hidden,
            ),
            "mlp": mlp_flops(self.mlp_sizes, targets * config.future_steps),
        }

    def flops(self, n_vehicles: int) -> dict[str, int]:
        """Matrix-product FLOPs of one scene, by component (encoder, decoder, MLP)."""
        return self._seq2seq_flops(max(n_vehicles - 1, 0))


class VLSTM(_Seq2Seq):
    """V-LSTM: each vehicle's own history through the LSTM encoder-decoder, no interaction.

    The paper's non-scalable baseline. Batched over vehicles here; the paper runs it once per
    vehicle (the latency benchmark measures both).
    """

    model_type = "vlstm"
    config_class = VLSTMConfig

    def __init__(self, config: VLSTMConfig | None = None) -> None:
        super().__init__(config or VLSTMConfig(), extra_features=0)


class ScaleNet(_Seq2Seq):
    """SCALE-Net: EGCN interaction embedding (eqs. 6–8) + LSTM encoder-decoder (Sec. V).

    At every history step t, the graph of that step goes through the EGCN layers (all steps and
    scenes in one batched product per layer) and a batch normalisation over the valid vehicles.
    Each target's encoder input at step t is its own-frame state concatenated with its row of
    H^L(t). Only the target vehicles run through the LSTMs, so the recurrent cost is proportional
    to the number of valid vehicles, not to the padded slots.
    """

    model_type = "scalenet"
    config_class = ScaleNetConfig
    config: ScaleNetConfig

    def __init__(self, config: ScaleNetConfig | None = None) -> None:
        config = config or ScaleNetConfig()
        slots = config.interaction == "lane_slots"
        super().__init__(config, extra_features=SLOT_FEATURES if slots else config.gcn_features[-1])
        sizes = (7 if config.node_velocity_change else 5, *config.gcn_features)
        layers = zip(sizes[:-1], sizes[1:], config.attention_filters, strict=True)
        separate = config.channel_aggregation == "separate"
        # the lane-slot diagnostic has no eqs. 6–8: no EGCN layer, no batch norm
        self.egcn = nn.ModuleList(
            EGCN(
                a,
                b,
                f,
                guard=config.attention_guard,
                separate_channels=separate,
                relations=RELATIONS if config.relations == "lane_slots" else 0,
                relative=config.relative_messages,
                attention=config.relation_attention,
            )
            for a, b, f in ([] if slots else layers)
        )
        normed = config.batch_norm and not slots
        self.norm = nn.BatchNorm1d(config.gcn_features[-1]) if normed else None

    def interaction(self, scene: SceneTensors) -> torch.Tensor:
        """H^L of every vehicle at every history step, ``[B, T, N, f_gcn^L]`` (0 where invalid).

        Layout: Ê is built directly in the receiver layout ``P`` of eq. 6 (one pass over the
        edges: normalisation and transposition together), every layer's attention is two
        products on contiguous operands, and ``Σ_k Ê`` comes from P too — so the products
        dominate the cost (``benchmarks/latency.py`` reports the GEMM fraction).
        """
        b, t, n, _ = scene.nodes.shape
        valid = scene.valid.reshape(b * t, n)
        if self.config.interaction == "lane_slots":
            slots = slot_features(scene.nodes, scene.edges, self.config)
            return slots * scene.valid[..., None]
        hidden = self.egcn_layers(scene)[-1]
        if self.norm is not None and not self.training:
            # Eval: an affine map per channel, the same for every row; padded rows stay 0.
            normed = nn.functional.batch_norm(
                hidden.reshape(-1, hidden.shape[-1]),
                self.norm.running_mean,
                self.norm.running_var,
                self.norm.weight,
                self.norm.bias,
                False,
                0.0,
                self.norm.eps,
            )
            hidden = torch.where(valid[..., None], normed.view_as(hidden), 0.0)
        elif self.norm is not None and int(valid.sum()) > 1:
            normed = torch.zeros_like(hidden)
            normed[valid] = self.norm(hidden[valid])
            hidden = normed
        return hidden.reshape(b, t, n, -1)

    def egcn_layers(self, scene: SceneTensors) -> list[torch.Tensor]:
        """``[H^0, H^1, …, H^L]`` before the batch norm, each ``[B·T, N, f]`` (0 where invalid).

        H^0 is the scaled node features the first layer reads; :meth:`interaction` normalises
        H^L. For probes of what each layer holds (``benchmarks/egcn_probe.py``).
        """
        b, t, n, _ = scene.nodes.shape
        valid = scene.valid.reshape(b * t, n)
        edges = scene.edges.reshape(b * t, n, n, 4)
        slots = None
        if self.config.neighbourhood == "lanes":
            nodes = scene.nodes.reshape(b * t, n, 5)
            edges = lane_neighbour_edges(edges, nodes, valid)
            if self.config.relations == "lane_slots":
                slots = relation_masks(*lane_slots(nodes, edges), valid, edges.dtype)
        if self.config.edge_features == "proximity":
            edges = proximity_edges(edges, self.config.proximity_scales)
        rows = _receiver_rows(edges, valid, self.config.edge_normalization)
        if self.config.edge_features == "signed":
            rows = signed_rows(rows, scene.nodes.reshape(b * t, n, 5))
        first = scale_states(scene.nodes, self.config)
        if self.config.node_velocity_change:
            first = torch.cat((first, velocity_change(first, scene.valid)), dim=-1)
        hidden = [first.reshape(b * t, n, -1)]
        # Σ_k Ê[i, j, k] = Σ_k P[j, i, k]: four strided adds beat a reduction over a size-4 axis.
        channel_sum = columns = None
        if self.config.channel_aggregation == "separate":
            columns = rows.permute(0, 2, 3, 1).reshape(b * t, n, 4 * n)  # channel_columns(Ê)
        else:
            channel_sum = rows[..., 0] + rows[..., 1] + rows[..., 2] + rows[..., 3]
            channel_sum = channel_sum.transpose(-1, -2)
        if slots is not None and not self.config.relation_attention:  # unit weights
            columns = slots.reshape(b * t, n, RELATIONS * n)
        elif slots is not None:  # relation r's adjacency: Σ_k Ê on its pairs, side by side
            columns = (channel_sum[..., :, None, :] * slots).reshape(b * t, n, RELATIONS * n)
        for layer in self.egcn:
            logits = attention_from_rows(rows, layer.w_att) if layer.use_attention else None
            hidden.append(layer(hidden[-1], None, valid, logits, channel_sum, columns))
        return hidden

    def step_features(self, scene: SceneTensors, histories: Histories) -> torch.Tensor:
        """Each target's row of H^L at every history step of its run, ``[M, T, f_gcn^L]``."""
        interaction = self.interaction(scene)[histories.batch, :, histories.vehicle]
        steps = torch.arange(interaction.shape[1], device=interaction.device)
        in_run = steps[None, :] >= (interaction.shape[1] - histories.lengths)[:, None]
        return interaction * in_run[..., None]

    def flops(self, n_vehicles: int) -> dict[str, int]:
        """Matrix-product FLOPs of one scene, by component (EGCN, encoder, decoder, MLP)."""
        # Eq. 6 per layer from the shared receiver rows, then eq. 8 (EGCN.flops), on every step.
        steps = self.config.history_steps
        counts = {"egcn": sum(g.flops(n_vehicles, graphs=steps) for g in self.egcn)}
        counts.update(self._seq2seq_flops(max(n_vehicles - 1, 0)))
        return counts
