"""One API for every trajectory predictor: constant velocity, V-LSTM, CS-LSTM and SCALE-Net.

>>> predictor = load_predictor("cv")
>>> prediction = predictor.predict(states, valid, ego=0)   # doctest: +SKIP
>>> prediction.future.shape, prediction.valid.shape        # doctest: +SKIP
((N, 8, 2), (N,))

``states[T, N, 5]`` are world-frame (x, y, vx, vy, heading) over the T = 8 history steps (3.5 s
at 0.5 s), ``valid[T, N]`` says which slots were observed. ``Prediction.future[n, k]`` is vehicle
n's position at +0.5·(k+1) s in the ego frame of the last history step (origin at the ego, x
along its heading), metres. ``Prediction.valid[n]`` is False for the ego, for vehicles farther
than the predictor's radius from the ego at the last step, and for vehicles not observed at the
last step; their ``future`` is 0.

Partial histories: a vehicle observed at the last step but only for its last L < T steps (it
just appeared, or re-appeared after a gap) *is* predicted, from those L steps: its own recurrent
encoder runs over exactly L steps, constant velocity uses its last state, and its own frame
starts at its first position of the run. Its observations before a gap do not enter its own
encoder; in SCALE-Net's graph they remain interaction context for the *other* vehicles at those
steps (the graph of a step holds whoever was observed then).
"""

from __future__ import annotations

import inspect
import numbers
import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from scalenet_sim.checkpoint import CheckpointInfo, load_checkpoint
from scalenet_sim.graph import SceneBuilder, SceneTensors, check_radius
from scalenet_sim.models import MODEL_TYPES, TrajectoryModel, build_model
from scalenet_sim.models.common import MAX_DT, MAX_STEPS, constant_velocity

__all__ = [
    "INT8_FLOAT_LAYERS",
    "SHIPPED_CHECKPOINTS",
    "SHIPPED_VARIANTS",
    "ConstantVelocityPredictor",
    "NeuralPredictor",
    "Prediction",
    "Predictor",
    "available_predictors",
    "load_predictor",
    "quantize_int8",
    "register_predictor",
]

#: Directory of the checkpoints shipped inside the package, one sub-directory per model name.
SHIPPED_CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"


@dataclass(frozen=True)
class Prediction:
    """Predicted futures of one scene.

    Attributes:
        future: ``[N, F, 2]`` float32 positions at +dt … +F·dt in the last-step ego frame [m].
        valid: ``[N]`` bool, which rows of ``future`` are predictions.
    """

    future: np.ndarray
    valid: np.ndarray


class Predictor(ABC):
    """Base class: subclasses implement :meth:`predict_tensors` on a batch of scene tensors.

    Args:
        radius: sensing radius [m] around the ego at the last step; farther vehicles are neither
            predicted nor used as context.
    """

    name: str = "predictor"
    history_steps: int = 8
    future_steps: int = 8
    dt: float = 0.5

    def __init__(self, radius: float = 50.0) -> None:
        check_radius(radius)
        self.radius = float(radius)

    @abstractmethod
    def predict_tensors(self, scene: SceneTensors) -> torch.Tensor:
        """``[B, N, F, 2]`` futures for the targets of ``scene`` (0 elsewhere)."""

    @property
    def scene_builder(self) -> SceneBuilder:
        """What builds this predictor's inputs: scenes of its T on its dt, within its radius."""
        return SceneBuilder(self.history_steps, self.dt, self.radius, name=self.name)

    def predict_batch(
        self,
        states: np.ndarray | Sequence[np.ndarray],
        valid: np.ndarray | Sequence[np.ndarray],
        ego: int | Sequence[int] | np.ndarray = 0,
    ) -> list[Prediction]:
        """Predict B scenes in one call.

        Args:
            states: ``[B, T, N, 5]`` or a sequence of B ``[T, N_b, 5]`` world-frame arrays.
            valid: matching bool ``[B, T, N]`` or sequence of ``[T, N_b]``.
            ego: one ego index for all scenes or one per scene.

        Returns:
            One :class:`Prediction` per scene, with that scene's own N.
        """
        return self._predict(states, valid, ego, single=False)

    def _predict(
        self,
        states: np.ndarray | Sequence[np.ndarray],
        valid: np.ndarray | Sequence[np.ndarray],
        ego: int | Sequence[int] | np.ndarray,
        *,
        single: bool,
    ) -> list[Prediction]:
        scene, n_vehicles = self.scene_builder(states, valid, ego, single=single)
        with torch.inference_mode():
            future = self.predict_tensors(scene).float().cpu().numpy()
        target = scene.target.numpy()
        return [
            Prediction(future=future[b, :n], valid=target[b, :n].copy())
            for b, n in enumerate(n_vehicles.tolist())
        ]

    def predict(self, states: np.ndarray, valid: np.ndarray, ego: int = 0) -> Prediction:
        """Predict one scene (``states[T, N, 5]``, ``valid[T, N]``); see the module docstring."""
        if not isinstance(states, np.ndarray) or states.ndim != 3:
            got = getattr(states, "shape", type(states).__name__)
            raise ValueError(
                "predict takes one scene: states must be a numpy float array of shape [T, N, 5] "
                f"(x, y, vx, vy, heading); got {got} (several scenes go to predict_batch)"
            )
        return self._predict([states], [valid], [ego], single=True)[0]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, radius={self.radius:g})"


class ConstantVelocityPredictor(Predictor):
    """Every vehicle keeps its last velocity: ``p(t + k·dt) = p(t) + v(t) · k·dt``.

    Args:
        radius: sensing radius [m].
        history_steps: T, the history steps it takes (only the last one is used; T fixes the
            scene shape, e.g. when the wrapper builds scenes for a learned predictor with T ≠ 8).
        future_steps: predicted steps.
        dt: time between steps [s].
    """

    name = "cv"

    def __init__(
        self,
        radius: float = 50.0,
        *,
        history_steps: int = Predictor.history_steps,
        future_steps: int = Predictor.future_steps,
        dt: float = Predictor.dt,
    ) -> None:
        super().__init__(radius)
        # numbers.*: the wrapper passes on another predictor's attributes, maybe numpy scalars.
        for label, steps in (("history_steps", history_steps), ("future_steps", future_steps)):
            integral = isinstance(steps, numbers.Integral) and not isinstance(steps, bool)
            if not integral or not 1 <= steps <= MAX_STEPS:
                raise ValueError(f"{label} must be an integer in [1, {MAX_STEPS}]; got {steps!r}")
        # Written so that NaN fails too.
        if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not 0 < dt <= MAX_DT:
            raise ValueError(f"dt must be a number in (0, {MAX_DT:g}] s; got {dt!r}")
        self.history_steps = int(history_steps)
        self.future_steps = int(future_steps)
        self.dt = float(dt)

    def predict_tensors(self, scene: SceneTensors) -> torch.Tensor:
        """Extrapolate every target's last state."""
        future = constant_velocity(scene.states_last[:, -1], self.future_steps, self.dt)
        return future * scene.target[..., None, None]


#: Default floor of :class:`NeuralPredictor`'s ``min_history`` [history steps of 0.5 s]: 1, no
#: floor. The shipped models were trained with randomly truncated histories and are better than
#: constant velocity at every horizon from one observed step on
#: (``benchmarks/results/short_history_interactive.json``); the models shipped before them were
#: not, and needed 6 (``benchmarks/results/short_history.json``).
DEFAULT_MIN_HISTORY = 1


class NeuralPredictor(Predictor):
    """A learned :class:`TrajectoryModel` behind the predictor API.

    Args:
        model: the network (put in eval mode).
        info: the checkpoint it came from, if any (``info.metadata`` has its provenance).
        device: where to run it.
        radius: sensing radius [m].
        precision: ``"fp32"``, or ``"int8"`` — the LSTMs and linear layers dynamically quantised
            to int8, except the input layers (:func:`quantize_int8`; CPU only;
            ``benchmarks/precision.py`` measures speed and accuracy).
        min_history: vehicles observed for fewer history steps than this are predicted at
            constant velocity instead; 1 (the default) disables the floor. A model trained only
            on full histories is worse than constant velocity with 5 steps or fewer (every
            vehicle in its first 2 s in range) and wants 6; ``benchmarks/short_history.py``
            measures where a checkpoint needs it (see the README).
    """

    def __init__(
        self,
        model: TrajectoryModel,
        info: CheckpointInfo | None = None,
        device: str | torch.device = "cpu",
        radius: float = 50.0,
        precision: str = "fp32",
        min_history: int = DEFAULT_MIN_HISTORY,
    ) -> None:
        super().__init__(radius)
        if isinstance(min_history, bool) or not isinstance(min_history, int) or min_history < 1:
            raise ValueError(f"min_history must be an integer >= 1; got {min_history!r}")
        self.min_history = min_history
        if precision not in ("fp32", "int8"):
            raise ValueError(f"precision must be 'fp32' or 'int8'; got {precision!r}")
        self.device = torch.device(device)
        if precision == "int8" and self.device.type != "cpu":
            raise ValueError("precision='int8' (dynamic quantisation) runs on the CPU only")
        self.precision = precision
        self.model = model.to(self.device).eval()
        if precision == "int8":
            self.model = quantize_int8(self.model)
        self.info = info
        self.name = model.model_type
        self.history_steps = model.config.history_steps
        self.future_steps = model.config.future_steps
        self.dt = model.config.dt

    def predict_tensors(self, scene: SceneTensors) -> torch.Tensor:
        """Run the network on the scene (constant velocity below ``min_history`` steps)."""
        scene = scene.to(self.device)
        future = self.model(scene)
        if self.min_history > 1:
            # steps seen, counted back from the last one (a vehicle's history is contiguous)
            seen = torch.cumprod(scene.valid.flip(1).to(torch.int64), dim=1).sum(1)  # [B, N]
            short = (seen < self.min_history) & scene.target
            if bool(short.any()):
                fallback = constant_velocity(scene.states_last[:, -1], self.future_steps, self.dt)
                future = torch.where(short[..., None, None], fallback.to(future.dtype), future)
        return future


INT8_FLOAT_LAYERS = ("embed", "encoder")
"""Layers :func:`quantize_int8` keeps in fp32: those that read the raw (scaled) states. Dynamic
quantisation maps a whole input tensor to 256 levels; over the range of a 3.5 s own-frame history
(≈ 100 m) a level is ≈ 0.4 m and ≈ 0.4 m/s, which wiped out the velocity the models extrapolate
(int8 everywhere: V-LSTM's RMSE at 4 s went from 0.89 to 3.1 m, as bad as constant velocity)."""


def quantize_int8(model: TrajectoryModel) -> TrajectoryModel:
    """A copy of ``model`` with its LSTMs and linear layers dynamically quantised to int8.

    The layers named in :data:`INT8_FLOAT_LAYERS` stay fp32 (see there).
    """
    import copy
    import warnings

    spec = {
        name: torch.ao.quantization.default_dynamic_qconfig
        for name, module in model.named_modules()
        if isinstance(module, torch.nn.LSTM | torch.nn.Linear)
        and name.split(".")[0] not in INT8_FLOAT_LAYERS
    }
    with warnings.catch_warnings():
        # torch.ao.quantization is marked deprecated in favour of torchao; its dynamic
        # quantisation still works in the supported torch range and needs no extra package.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", UserWarning)
        return torch.ao.quantization.quantize_dynamic(copy.deepcopy(model), spec, dtype=torch.qint8)


PredictorFactory = Callable[..., Predictor]
_REGISTRY: dict[str, PredictorFactory] = {}


def register_predictor(name: str, factory: PredictorFactory) -> None:
    """Make ``load_predictor(name, pretrained=..., device=..., radius=...)`` build a predictor.

    Raises:
        ValueError: if the name is taken.
    """
    if name in _REGISTRY:
        raise ValueError(f"a predictor named {name!r} is already registered")
    _REGISTRY[name] = factory


def available_predictors() -> list[str]:
    """The registered predictor names."""
    return sorted(_REGISTRY)


#: Shipped predictors that are not one of the model types at its defaults: name → (model type,
#: model config). ``scalenet-r`` is SCALE-Net with the unit-weight relational layer (the lane-slot
#: relations, relative messages and every slot message weighted 1 instead of eqs. 6–7's
#: attention), a departure from the paper measured ahead of every shipped predictor on the
#: interacting populations (README, "The unit-weight relational layer on the shipped
#: populations"). ``pretrained=False`` builds the same architecture with fresh weights.
SHIPPED_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "scalenet-r": (
        "scalenet",
        {
            "neighbourhood": "lanes",
            "relations": "lane_slots",
            "relative_messages": True,
            "relation_attention": False,
        },
    ),
}


def _learned_factory(
    name: str, model_type: str, model_config: dict[str, Any] | None = None
) -> PredictorFactory:
    def factory(
        pretrained: bool = True,
        device: str | torch.device = "cpu",
        radius: float = 50.0,
        precision: str = "fp32",
        min_history: int = DEFAULT_MIN_HISTORY,
    ) -> Predictor:
        options = {"radius": radius, "precision": precision, "min_history": min_history}
        if not pretrained:
            predictor = NeuralPredictor(
                build_model(model_type, model_config), device=device, **options
            )
            predictor.name = name
            return predictor
        path = SHIPPED_CHECKPOINTS / name
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"no trained {name!r} checkpoint is shipped with this version of "
                f"scalenet-sim (looked in {path}); pass pretrained=False for initialised weights, "
                "or the path of a checkpoint directory you trained"
            )
        model, info = load_checkpoint(path, device)
        if info.model_type != model_type:
            raise ValueError(
                f"the shipped {name!r} checkpoint in {path} is a {info.model_type!r} model; "
                f"expected {model_type!r}"
            )
        predictor = NeuralPredictor(model, info, device=device, **options)
        predictor.name = name
        return predictor

    return factory


register_predictor(
    "cv",
    lambda pretrained=True, device="cpu", radius=50.0: ConstantVelocityPredictor(radius=radius),
)
for _model_type in MODEL_TYPES:
    register_predictor(_model_type, _learned_factory(_model_type, _model_type))
for _name, (_model_type, _model_config) in SHIPPED_VARIANTS.items():
    register_predictor(_name, _learned_factory(_name, _model_type, _model_config))


def load_predictor(
    name_or_path: str | os.PathLike[str] | Predictor,
    pretrained: bool = True,
    *,
    device: str | torch.device = "cpu",
    radius: float = 50.0,
    **kwargs: Any,
) -> Predictor:
    """Get a predictor by registered name, checkpoint path, or pass one through.

    Args:
        name_or_path: ``"cv"``, ``"vlstm"``, ``"cslstm"``, ``"scalenet"``, ``"scalenet-r"`` (see
            :data:`SHIPPED_VARIANTS`) or another registered name, a checkpoint directory (or its
            ``config.json``), or a :class:`Predictor`.
        pretrained: for learned names, load the shipped trained weights (``False``: fresh
            initialisation). Ignored for paths and for ``"cv"``.
        device: ``"cpu"`` or ``"cuda"``.
        radius: sensing radius [m].
        **kwargs: passed to a registered factory.

    Raises:
        ValueError: the name is neither registered nor an existing path.
        FileNotFoundError: a learned name with ``pretrained=True`` has no shipped checkpoint.
        scalenet_sim.checkpoint.CheckpointError: the checkpoint is foreign, corrupt or mismatched.
    """
    if isinstance(name_or_path, Predictor):
        return name_or_path
    if not isinstance(name_or_path, str | os.PathLike):
        raise ValueError(
            f"load_predictor expects a predictor name, a checkpoint path or a Predictor; got "
            f"{type(name_or_path).__name__} {name_or_path!r}"
        )
    if isinstance(name_or_path, str) and name_or_path in _REGISTRY:
        factory = _REGISTRY[name_or_path]
        arguments = {"pretrained": pretrained, "device": device, "radius": radius, **kwargs}
        try:
            inspect.signature(factory).bind(**arguments)
        except TypeError:
            raise ValueError(
                f"predictor {name_or_path!r} does not take the argument(s) {sorted(kwargs)}"
            ) from None
        return factory(**arguments)
    path = Path(name_or_path)
    if path.exists():
        unknown = sorted(set(kwargs) - {"precision", "min_history"})
        if unknown:
            raise ValueError(f"a checkpoint predictor does not take the argument(s) {unknown}")
        model, info = load_checkpoint(path, device)
        return NeuralPredictor(model, info, device=device, radius=radius, **kwargs)
    raise ValueError(
        f"unknown predictor {str(name_or_path)!r}: expected one of {available_predictors()} or the "
        "path of a checkpoint directory"
    )
