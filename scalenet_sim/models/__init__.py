"""Trajectory models: SCALE-Net, its EGCN layer, and the V-LSTM and CS-LSTM baselines.

Every model maps a batch of scenes (:class:`scalenet_sim.graph.SceneTensors`) to the future
positions ``[B, N, 8, 2]`` of its target vehicles in each scene's last-step ego frame.
"""

from __future__ import annotations

from scalenet_sim.models.common import TrajectoryConfig, TrajectoryModel
from scalenet_sim.models.cslstm import CSLSTM, CSLSTMConfig
from scalenet_sim.models.egcn import EGCN, edge_attention, normalize_attention
from scalenet_sim.models.scalenet import VLSTM, ScaleNet, ScaleNetConfig, VLSTMConfig

__all__ = [
    "CSLSTM",
    "EGCN",
    "MODEL_TYPES",
    "VLSTM",
    "CSLSTMConfig",
    "ScaleNet",
    "ScaleNetConfig",
    "TrajectoryConfig",
    "TrajectoryModel",
    "VLSTMConfig",
    "build_model",
    "edge_attention",
    "normalize_attention",
]

#: model type name → model class (each class names its config class).
MODEL_TYPES: dict[str, type[TrajectoryModel]] = {
    cls.model_type: cls for cls in (ScaleNet, VLSTM, CSLSTM)
}


def build_model(model_type: str, config: TrajectoryConfig | dict | None = None) -> TrajectoryModel:
    """Instantiate a model by type name with a config object, a dict of fields, or the defaults."""
    if model_type not in MODEL_TYPES:
        raise ValueError(
            f"unknown model type {model_type!r}; expected one of {sorted(MODEL_TYPES)}"
        )
    cls = MODEL_TYPES[model_type]
    if isinstance(config, dict):
        config = cls.config_class.from_dict(config, source=f"{model_type} config")
    return cls(config or cls.config_class())  # type: ignore[call-arg]
