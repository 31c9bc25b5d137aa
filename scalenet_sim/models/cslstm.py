"""CS-LSTM: LSTM encoder-decoder with convolutional social pooling (Deo & Trivedi, 2018).

The paper's partially scalable baseline: every vehicle's history is encoded by a shared LSTM; the
encodings of the neighbours of a target are placed in a fixed grid around it (the *social
tensor*), which two convolutions and a max-pool turn into a social context. The context and the
target's own encoding feed an LSTM decoder. Neighbours outside the grid are ignored — that fixed
grid is what makes the model only partially scalable. This is the variant without manoeuvre
classes, trained with the same RMSE loss as the other models.

The grid is laid out along the axes of the scene's last-step ego frame (longitudinal = the ego's
heading), not along each target's heading or lane: right for straight multi-lane roads, where
every vehicle drives roughly parallel to the ego; approximate on merges and roundabouts.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from scalenet_sim.graph import SceneTensors
from scalenet_sim.models.common import (
    MAX_WIDTH,
    Histories,
    TrajectoryConfig,
    TrajectoryModel,
    gather_histories,
    lstm_flops,
    require_field,
    require_int_range,
    run_decoder,
    run_encoder,
    scale_states,
)

__all__ = ["CSLSTM", "CSLSTMConfig"]

MAX_GRID_CELLS = 256
"""Most social-tensor cells along either axis: 256 × 4.572 m ≈ 1.2 km longitudinally, far beyond
any sensing radius (the paper's grid is 13 × 3). The tensor has ``M · C · lon · lat`` entries."""
MAX_CELL_SIZE = 100.0
"""Largest grid cell side [m] (the paper's is 4.572 m × one 4 m lane)."""


@dataclass(frozen=True)
class CSLSTMConfig(TrajectoryConfig):
    """Sizes of Deo & Trivedi (2018); a grid cell is 15 ft long and one highway-env lane wide."""

    embedding: int = 32
    """Input embedding before the encoder (LeakyReLU 0.1)."""
    encoder_hidden: int = 64
    """Encoder LSTM state size."""
    dynamics: int = 32
    """Size of the target's own dynamics embedding."""
    decoder_hidden: int = 128
    """Decoder LSTM state size."""
    grid: tuple[int, int] = (13, 3)
    """Social-tensor cells (longitudinal, lateral), centred on the target."""
    cell_size: tuple[float, float] = (4.572, 4.0)
    """Cell size (longitudinal, lateral) [m]: 15 ft × a 4 m highway-env lane."""
    conv_channels: tuple[int, int] = (64, 16)
    """Output channels of the 3×3 and the 3×1 social convolutions."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("embedding", "encoder_hidden", "dynamics", "decoder_hidden"):
            require_int_range(self, name, 1, MAX_WIDTH, "MAX_WIDTH")
        require_field(
            self,
            "grid",
            len(self.grid) == 2
            and 5 <= self.grid[0] <= MAX_GRID_CELLS
            and 3 <= self.grid[1] <= MAX_GRID_CELLS,
            f"(longitudinal in [5, {MAX_GRID_CELLS}], lateral in [3, {MAX_GRID_CELLS}]) cells "
            "(MAX_GRID_CELLS in scalenet_sim.models.cslstm)",
        )
        # Written so that NaN fails too (every comparison with NaN is False).
        require_field(
            self,
            "cell_size",
            len(self.cell_size) == 2 and all(0 < c <= MAX_CELL_SIZE for c in self.cell_size),
            f"two sizes in (0, {MAX_CELL_SIZE:g}] m",
        )
        require_field(
            self,
            "conv_channels",
            len(self.conv_channels) == 2 and all(1 <= c <= MAX_WIDTH for c in self.conv_channels),
            f"two channel counts in [1, {MAX_WIDTH}] (MAX_WIDTH in scalenet_sim.models.common)",
        )


class CSLSTM(TrajectoryModel):
    """Convolutional social pooling LSTM, batched over every target of every scene."""

    model_type = "cslstm"
    config_class = CSLSTMConfig
    config: CSLSTMConfig

    def __init__(self, config: CSLSTMConfig | None = None) -> None:
        config = config or CSLSTMConfig()
        super().__init__(config)
        self.embed = nn.Linear(5, config.embedding)
        self.encoder = nn.LSTM(config.embedding, config.encoder_hidden, batch_first=True)
        self.dyn = nn.Linear(config.encoder_hidden, config.dynamics)
        c1, c2 = config.conv_channels
        self.conv1 = nn.Conv2d(config.encoder_hidden, c1, 3)
        self.conv2 = nn.Conv2d(c1, c2, (3, 1))
        self.pool = nn.MaxPool2d((2, 1), padding=(1, 0))
        self.act = nn.LeakyReLU(0.1)
        lon, lat = config.grid
        self.conv_shapes = ((lon - 2, lat - 2), (lon - 4, lat - 2))
        pooled = (lon - 4 + 2 - 2) // 2 + 1
        self.social_size = c2 * pooled * (lat - 2)
        self.decoder = nn.LSTM(
            config.dynamics + self.social_size, config.decoder_hidden, batch_first=True
        )
        self.out = nn.Linear(config.decoder_hidden, 2)

    def _encode(self, histories: Histories) -> torch.Tensor:
        inputs = self.act(self.embed(scale_states(histories.own, self.config)))
        return run_encoder(self.encoder, inputs, histories.lengths)[0]

    def social_tensor(
        self, scene: SceneTensors, histories: Histories, encodings: torch.Tensor
    ) -> torch.Tensor:
        """``[M, C, lon, lat]``: neighbour encodings summed into the grid cells around each target.

        Args:
            scene: the batch.
            histories: the targets.
            encodings: ``[B, N, C]`` encodings of every vehicle in the graph (0 for the others).
        """
        config = self.config
        lon, lat = config.grid
        positions = scene.states_last[:, -1, :, :2]  # [B, N, 2]
        in_graph = scene.valid[:, -1]  # [B, N]
        relative = positions[histories.batch] - histories.last[:, None, :2]  # [M, N, 2]
        cell = torch.floor(
            relative / relative.new_tensor(config.cell_size)
            + relative.new_tensor([lon / 2, lat / 2])
        ).to(torch.int64)
        n = positions.shape[1]
        is_self = torch.arange(n, device=cell.device)[None, :] == histories.vehicle[:, None]
        inside = (
            in_graph[histories.batch]
            & ~is_self
            & (cell[..., 0] >= 0)
            & (cell[..., 0] < lon)
            & (cell[..., 1] >= 0)
            & (cell[..., 1] < lat)
        )
        target, neighbour = torch.nonzero(inside, as_tuple=True)
        flat = target * (lon * lat) + cell[target, neighbour, 0] * lat + cell[target, neighbour, 1]
        channels = encodings.shape[-1]
        grid = encodings.new_zeros(len(histories) * lon * lat, channels)
        grid.index_add_(0, flat, encodings[histories.batch[target], neighbour])
        return grid.reshape(len(histories), lon, lat, channels).permute(0, 3, 1, 2)

    def social_context(
        self, scene: SceneTensors, histories: Histories
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each target's own encoding ``[M, C]`` and pooled social context ``[M, social_size]``.

        Every vehicle of the graph is encoded, the neighbours of each target are summed into its
        grid (:meth:`social_tensor`), convolved and pooled: what the decoder reads besides the
        target's own dynamics (and what ``benchmarks/egcn_probe.py`` probes).
        """
        in_graph = scene.valid[:, -1]
        everyone = gather_histories(scene, in_graph)
        encoded = self._encode(everyone)
        encodings = encoded.new_zeros(*in_graph.shape, encoded.shape[-1])
        encodings[everyone.batch, everyone.vehicle] = encoded
        own = encodings[histories.batch, histories.vehicle]
        social = self.social_tensor(scene, histories, encodings)
        social = self.pool(self.act(self.conv2(self.act(self.conv1(social)))))
        return own, social.flatten(1)

    def predict_raw(self, scene: SceneTensors, histories: Histories) -> torch.Tensor:
        """Encode every vehicle, pool the neighbours of each target, decode its future."""
        own, social = self.social_context(scene, histories)
        context = torch.cat((self.act(self.dyn(own)), social), dim=-1)
        steps = self.config.future_steps
        return self.out(run_decoder(self.decoder, context, steps))

    def flops(self, n_vehicles: int) -> dict[str, int]:
        """Matrix-product and convolution FLOPs of one scene, by component."""
        config = self.config
        targets = max(n_vehicles - 1, 0)
        c1, c2 = config.conv_channels
        (h1, w1), (h2, w2) = self.conv_shapes
        return {
            "embedding": 2 * n_vehicles * config.history_steps * 5 * config.embedding,
            "encoder": lstm_flops(
                config.embedding, config.encoder_hidden, n_vehicles, config.history_steps
            ),
            "social": 2
            * targets
            * (
                config.encoder_hidden * config.dynamics
                + h1 * w1 * c1 * config.encoder_hidden * 9
                + h2 * w2 * c2 * c1 * 3
            ),
            "decoder": lstm_flops(
                self.decoder.input_size,
                config.decoder_hidden,
                targets,
                config.future_steps,
                constant_input=True,
            ),
            "mlp": 2 * targets * config.future_steps * config.decoder_hidden * 2,
        }
