"""Pieces shared by the trajectory models: configs, history gathering, LSTM helpers, output heads.

Frames used here (see :mod:`scalenet_sim.graph`):

- *last-step ego frame*: origin at the ego's position at the last history step, x axis along its
  heading there. Predictions are expressed in it.
- *own frame* of vehicle i: the last-step ego frame translated so that its origin is vehicle i's
  first position of its history (paper, Sec. V-A). Only positions change; velocities and headings
  keep the last-step ego frame's axes.

History of a vehicle: the contiguous run of valid steps that ends at the last step. A vehicle seen
at the last step but not earlier (it just appeared, or it re-appeared after a gap) has a *partial
history* of length L < T; the recurrent encoder then runs over exactly those L steps (packed
sequences), and earlier observations before a gap are ignored.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from scalenet_sim.graph import SceneTensors

__all__ = [
    "MAX_DEPTH",
    "MAX_DT",
    "MAX_STEPS",
    "MAX_WIDTH",
    "SCALE_RANGE",
    "Histories",
    "TrajectoryConfig",
    "TrajectoryModel",
    "constant_velocity",
    "gather_histories",
    "lstm_flops",
    "make_mlp",
    "run_decoder",
    "run_encoder",
]

OutputMode = Literal["residual_cv", "position"]
Activation = Literal["relu", "tanh", "none"]

# Sane ranges of the config fields. A config comes from a checkpoint's config.json as often as
# from code, and a value outside these ranges is a damaged or hand-edited file, not research: it
# is refused by name before any model is built, so it can neither allocate a gigantic model nor
# load and then compute NaN. The bounds are generous — well above anything in the paper or the
# sweeps — and can be raised here if a study needs more.

MAX_WIDTH = 4096
"""Largest layer width (LSTM state, embedding, MLP, EGCN and convolution sizes). The paper uses
256; a 4096-wide LSTM already has 134 M weights (0.5 GiB in fp32), beyond any per-vehicle
predictor that must run at every policy step."""
MAX_DEPTH = 64
"""Most entries of a per-layer size tuple (``mlp_hidden``, ``gcn_features``, …); the paper uses
one MLP layer and three EGCN layers."""
MAX_STEPS = 256
"""Most history or future steps: 128 s at 0.5 s, far past highway-env's episodes and the 3.5 s /
4 s of the paper."""
MAX_DT = 10.0
"""Largest time between frames [s]; the paper's grid is 0.5 s. ``dt`` must also be > 0."""
SCALE_RANGE = (1e-4, 1e4)
"""Allowed input scales (``position_scale``, ``velocity_scale``): the default 0.1 maps 100 m to 10;
1e-4 maps 10 km to 1, 1e4 maps 0.1 mm to 1. Outside this range the inputs vanish or overflow
(positions are divided by the scale again on the way out)."""


@dataclass(frozen=True)
class TrajectoryConfig:
    """Fields common to every learned trajectory model (all frozen, all JSON-serialisable)."""

    history_steps: int = 8
    """T: history frames, 3.5 s at 0.5 s (paper Sec. V-B)."""
    future_steps: int = 8
    """Predicted frames, 4 s at 0.5 s."""
    dt: float = 0.5
    """Time between frames [s]."""
    position_scale: float = 0.1
    """Positions enter the networks as metres × this (a fixed input scaling, 1/10 m)."""
    velocity_scale: float = 0.1
    """Velocities enter the networks as m/s × this."""
    output: OutputMode = "residual_cv"
    """What the output MLP gives: ``"residual_cv"`` — the offset from a constant-velocity
    extrapolation of the last state (positions = CV + MLP); ``"position"`` — the position in the
    vehicle's own frame. Either way the model returns positions in the last-step ego frame."""

    def __post_init__(self) -> None:
        for name in ("history_steps", "future_steps"):
            require_int_range(self, name, 1, MAX_STEPS, "MAX_STEPS")
        # Written so that NaN fails too (every comparison with NaN is False).
        require_field(self, "dt", 0 < self.dt <= MAX_DT, f"a number in (0, {MAX_DT:g}] s")
        low, high = SCALE_RANGE
        for name in ("position_scale", "velocity_scale"):
            require_field(
                self, name, low <= getattr(self, name) <= high, f"a number in [{low:g}, {high:g}]"
            )
        self._check_choice("output")

    def _check_choice(self, name: str) -> None:
        """Check that a ``Literal`` field holds one of its allowed values."""
        hint = typing.get_type_hints(type(self))[name]
        allowed = typing.get_args(hint)
        require_field(self, name, getattr(self, name) in allowed, f"one of {list(allowed)}")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field."""
        fields = dataclasses.asdict(self).items()
        return {k: list(v) if isinstance(v, tuple) else v for k, v in fields}

    @classmethod
    def from_dict(
        cls, values: Mapping[str, Any], *, source: str = "config", complete: bool = False
    ) -> TrajectoryConfig:
        """Build a config from a dict, refusing unknown fields and wrong types by name.

        Args:
            values: field name → value (lists are accepted for tuple fields).
            source: where the dict came from, for error messages (e.g. a file name).
            complete: require every field (checkpoints do: a field left to its default could
                silently change what the weights mean), except the class's ``ADDED_FIELDS``:
                fields added later, each mapped to the value that reproduces what configs
                written before it meant.
        """
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(fields))
        if unknown:
            raise ValueError(
                f"{source}: unknown field(s) {unknown} for {cls.__name__}; expected a subset of "
                f"{sorted(fields)}"
            )
        added = getattr(cls, "ADDED_FIELDS", {})
        missing = sorted(set(fields) - set(values) - set(added))
        if complete and missing:
            raise ValueError(f"{source}: missing field(s) {missing} of {cls.__name__}")
        # A field added after a checkpoint was written reads as the behaviour it had then.
        values = {**{k: v for k, v in added.items() if k not in values}, **values}
        hints = typing.get_type_hints(cls)
        converted: dict[str, Any] = {}
        for name, value in values.items():
            hint = hints[name]
            if typing.get_origin(hint) is tuple:
                if not isinstance(value, list | tuple):
                    raise ValueError(f"{source}: field {name!r} must be a list; got {value!r}")
                element = typing.get_args(hint)[0]
                for item in value:
                    _check_scalar(item, element, f"{source}: field {name!r}", each=True)
                value = tuple(value)
            else:
                _check_scalar(value, hint, f"{source}: field {name!r}")
            converted[name] = value
        try:
            return cls(**converted)
        except (ValueError, TypeError) as error:
            raise ValueError(f"{source}: {error}") from None


def _check_scalar(value: Any, hint: Any, where: str, each: bool = False) -> None:
    """Raise ValueError unless ``value`` fits an int, float, bool or Literal[str] hint."""
    what = "every element of " + where.split(": ", 1)[-1] if each else where
    if hint is bool:
        ok, expected = isinstance(value, bool), "true or false"
    elif hint is int:
        ok, expected = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif hint is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        expected = "a number"
        if ok and not math.isfinite(value):
            # NaN and ±inf pass every type check and then poison every prediction.
            ok, expected = False, "a finite number (not NaN or ±inf)"
    elif typing.get_origin(hint) is Literal:
        ok, expected = value in typing.get_args(hint), f"one of {list(typing.get_args(hint))}"
    else:  # pragma: no cover - every config field has one of the hints above
        return
    if not ok:
        prefix = where.split(": ", 1)[0] + ": " if each else ""
        raise ValueError(f"{prefix}{what} must be {expected}; got {value!r}")


def require_field(config: object, name: str, ok: bool, expected: str) -> None:
    """Raise ``ValueError("<Config>.<name> must be <expected>; got <value>")`` unless ``ok``."""
    if not ok:
        raise ValueError(
            f"{type(config).__name__}.{name} must be {expected}; got {getattr(config, name)!r}"
        )


def require_int_range(config: object, name: str, low: int, high: int, bound: str = "") -> None:
    """Require the int field ``name`` of ``config`` to lie in ``[low, high]``.

    Args:
        config: the config dataclass.
        name: the field.
        low: smallest allowed value.
        high: largest allowed value.
        bound: the module constant that sets ``high``, named in the error message.
    """
    why = f" ({bound} in scalenet_sim.models.common)" if bound else ""
    require_field(
        config, name, low <= getattr(config, name) <= high, f"an integer in [{low}, {high}]{why}"
    )


def require_sizes(config: object, name: str, min_length: int = 0) -> None:
    """Require the tuple field ``name`` to hold layer sizes, each in ``[1, MAX_WIDTH]``.

    Args:
        config: the config dataclass.
        name: the field.
        min_length: fewest sizes; the most is :data:`MAX_DEPTH`.
    """
    sizes = getattr(config, name)
    require_field(
        config,
        name,
        min_length <= len(sizes) <= MAX_DEPTH,
        f"{min_length} to {MAX_DEPTH} sizes (MAX_DEPTH in scalenet_sim.models.common)",
    )
    require_field(
        config,
        name,
        all(1 <= size <= MAX_WIDTH for size in sizes),
        f"integers in [1, {MAX_WIDTH}] (MAX_WIDTH in scalenet_sim.models.common)",
    )


@dataclass(frozen=True)
class Histories:
    """The histories of the M vehicles a model runs its recurrent encoder over.

    Attributes:
        batch: ``[M]`` scene index. vehicle: ``[M]`` slot index in the scene.
        own: ``[M, T, 5]`` states in the vehicle's own frame (unscaled; 0 before the run starts).
        lengths: ``[M]`` int64 history length L (the valid run ending at the last step).
        origin: ``[M, 2]`` own-frame origin in the last-step ego frame.
        last: ``[M, 5]`` the last state in the last-step ego frame.
    """

    batch: torch.Tensor
    vehicle: torch.Tensor
    own: torch.Tensor
    lengths: torch.Tensor
    origin: torch.Tensor
    last: torch.Tensor

    def __len__(self) -> int:
        return int(self.batch.shape[0])


def gather_histories(scene: SceneTensors, mask: torch.Tensor) -> Histories:
    """Collect the own-frame histories of the vehicles selected by ``mask`` (``[B, N]`` bool)."""
    batch, vehicle = torch.nonzero(mask, as_tuple=True)
    valid = scene.valid[batch, :, vehicle]  # [M, T]
    n_steps = valid.shape[1]
    # Length of the run of valid steps ending at the last step.
    lengths = torch.cumprod(valid.flip(-1).to(torch.int64), dim=-1).sum(-1)
    states = scene.states_last[batch, :, vehicle]  # [M, T, 5]
    start = (n_steps - lengths).clamp(max=n_steps - 1)
    origin = states[torch.arange(len(batch), device=states.device), start, :2]
    in_run = torch.arange(n_steps, device=states.device)[None, :] >= start[:, None]
    own = states.clone()
    own[..., :2] -= origin[:, None, :]
    own = own * in_run[..., None]
    return Histories(batch, vehicle, own, lengths, origin, states[:, -1])


def scale_states(states: torch.Tensor, config: TrajectoryConfig) -> torch.Tensor:
    """Apply the fixed input scaling of ``config`` to ``[..., 5]`` states."""
    p, v = config.position_scale, config.velocity_scale
    scale = torch.tensor([p, p, v, v, 1.0], dtype=states.dtype, device=states.device)
    return states * scale


def _loop_ready(lstm: nn.Module) -> bool:
    """Whether :func:`run_encoder` / :func:`run_decoder` may run ``lstm`` as a cell loop.

    Inference only (no autograd: training keeps ``nn.LSTM``'s fused kernels and their backward),
    and only a plain single-layer unidirectional ``nn.LSTM`` (not a quantised one).
    """
    return (
        not torch.is_grad_enabled()
        and type(lstm) is nn.LSTM
        and lstm.num_layers == 1
        and not lstm.bidirectional
        and lstm.proj_size == 0
        and lstm.bias
    )


def _cell_loop(
    lstm: nn.LSTM,
    projected: torch.Tensor,
    state: tuple[torch.Tensor, torch.Tensor] | None,
    active: torch.Tensor | None = None,
    keep_outputs: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
    """Run the LSTM recursion on input projections that are already computed.

    Args:
        lstm: supplies ``weight_hh_l0`` (gate order i, f, g, o, as ``nn.LSTM``).
        projected: ``[S, M, 4H]`` ``x_t W_ihᵀ + b_ih + b_hh`` per step, or ``[1, M, 4H]`` for an
            input that is the same at every step (then broadcast over ``S`` steps, see ``steps``).
        state: ``(h0, c0)``, each ``[M, H]``; None: zeros (the first step then needs no
            ``h W_hhᵀ`` product).
        active: ``[S, M]`` bool; a row that is not active at a step keeps its state (right-aligned
            sequences of different lengths: a row is inactive before its start, so it starts from
            the zero state exactly as a packed sequence of its own length would).
        keep_outputs: also return ``h`` after every step.
    """
    w_hh = lstm.weight_hh_l0.t()
    hidden = w_hh.shape[0]
    steps = projected.shape[0]
    h, c = state if state is not None else (None, None)
    outputs: list[torch.Tensor] = []
    for t in range(steps):
        x = projected[t]
        gates = x if h is None else torch.addmm(x, h, w_hh)
        sig = torch.sigmoid(gates)
        i, f, o = sig[:, :hidden], sig[:, hidden : 2 * hidden], sig[:, 3 * hidden :]
        g = torch.tanh(gates[:, 2 * hidden : 3 * hidden])
        c_new = i * g if c is None else torch.addcmul(f * c, i, g)
        h_new = o * torch.tanh(c_new)
        if active is not None and h is not None:
            keep = active[t][:, None]
            h_new, c_new = torch.where(keep, h_new, h), torch.where(keep, c_new, c)
        elif active is not None:  # zero state before the start
            keep = active[t][:, None]
            h_new, c_new = h_new * keep, c_new * keep
        h, c = h_new, c_new
        if keep_outputs:
            outputs.append(h)
    assert h is not None and c is not None
    return h, c, outputs


def run_encoder(
    lstm: nn.LSTM, inputs: torch.Tensor, lengths: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run an LSTM over right-aligned histories of varying length.

    Under inference (autograd off) a plain ``nn.LSTM`` runs as a cell loop: the input projection
    of every step in one product, then the recursion; a history shorter than T starts from the
    zero state at its first step (the same numbers as packing it, without the packing). With
    autograd on (training) ``nn.LSTM`` itself runs, packed when some history is shorter.

    Args:
        lstm: a single-layer ``batch_first`` LSTM.
        inputs: ``[M, T, F]``; sequence m occupies its last ``lengths[m]`` steps.
        lengths: ``[M]`` int64 in [1, T].

    Returns:
        ``(h, c)``, each ``[M, H]``: the state after each sequence's last step.
    """
    n_steps = inputs.shape[1]
    full = bool((lengths == n_steps).all())
    if _loop_ready(lstm):
        bias = lstm.bias_ih_l0 + lstm.bias_hh_l0
        by_step = inputs.transpose(0, 1).reshape(-1, inputs.shape[-1])  # [T·M, F]
        projected = torch.addmm(bias, by_step, lstm.weight_ih_l0.t())
        projected = projected.view(n_steps, inputs.shape[0], -1)
        active = None
        if not full:
            steps = torch.arange(n_steps, device=inputs.device)[:, None]
            active = steps >= (n_steps - lengths)[None, :]  # [T, M]
        h, c, _ = _cell_loop(lstm, projected, None, active)
        return h, c
    if full:
        _, (h, c) = lstm(inputs)
        return h[0], c[0]
    # Left-align, then pack so that every sequence runs over exactly its own steps.
    offset = (n_steps - lengths)[:, None] + torch.arange(n_steps, device=inputs.device)[None, :]
    index = offset.clamp(max=n_steps - 1)[..., None].expand(-1, -1, inputs.shape[-1])
    aligned = torch.gather(inputs, 1, index)
    packed = pack_padded_sequence(aligned, lengths.cpu(), batch_first=True, enforce_sorted=False)
    _, (h, c) = lstm(packed)
    return h[0], c[0]


def run_decoder(
    lstm: nn.LSTM,
    step_input: torch.Tensor,
    steps: int,
    state: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """Run an LSTM for ``steps`` steps fed the same input at every step.

    Under inference a plain ``nn.LSTM`` runs as a cell loop whose input projection
    ``x W_ihᵀ + b`` is computed once, not once per step (the numbers of feeding the repeated
    input to ``nn.LSTM``, which is what runs with autograd on).

    Args:
        lstm: a single-layer ``batch_first`` LSTM.
        step_input: ``[M, I]`` the input of every step.
        steps: the number of steps S.
        state: ``(h0, c0)``, each ``[M, H]``, or None for zeros.

    Returns:
        ``[M, S, H]`` the hidden state after every step.
    """
    if _loop_ready(lstm):
        bias = lstm.bias_ih_l0 + lstm.bias_hh_l0
        projected = torch.addmm(bias, step_input, lstm.weight_ih_l0.t())
        _, _, outputs = _cell_loop(
            lstm, projected[None].expand(steps, -1, -1), state, keep_outputs=True
        )
        return torch.stack(outputs, dim=1)
    repeated = step_input[:, None, :].expand(-1, steps, -1)
    if state is None:
        out, _ = lstm(repeated)
    else:
        out, _ = lstm(repeated, (state[0][None], state[1][None]))
    return out


_ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "none": nn.Identity}


def make_activation(name: str) -> nn.Module:
    """``"relu"``, ``"tanh"`` or ``"none"`` as a module."""
    return _ACTIVATIONS[name]()


def make_mlp(sizes: tuple[int, ...], activation: str = "relu") -> nn.Sequential:
    """Linear layers of the given sizes with ``activation`` between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(make_activation(activation))
    return nn.Sequential(*layers)


def mlp_flops(sizes: tuple[int, ...], rows: int) -> int:
    """FLOPs of :func:`make_mlp` applied to ``rows`` inputs."""
    return sum(2 * rows * a * b for a, b in itertools.pairwise(sizes))


def lstm_flops(
    input_size: int,
    hidden: int,
    sequences: int,
    steps: int,
    *,
    constant_input: bool = False,
    initial_state: bool = False,
) -> int:
    """Matrix-product FLOPs of a single-layer LSTM as run under inference.

    As :func:`run_encoder` and :func:`run_decoder` run it:
    ``2 · 4H · I`` per sequence for the input projection — at every step, or once with
    ``constant_input`` (the decoder) — and ``2 · 4H · H`` per sequence-step for the recursion,
    except the first step when it starts from the zero state (no ``initial_state``).
    """
    projections = 1 if constant_input else steps
    recurrent = steps if initial_state else max(steps - 1, 0)
    return 2 * 4 * hidden * (input_size * projections + hidden * recurrent) * sequences


def constant_velocity(last: torch.Tensor, steps: int, dt: float) -> torch.Tensor:
    """Constant-velocity extrapolation ``p + v · k·dt``, k = 1..steps.

    Args:
        last: ``[..., 5]`` last states (x, y, vx, vy, heading).
        steps: number of future steps.
        dt: time between steps [s].

    Returns:
        ``[..., steps, 2]`` positions in the frame of ``last``.
    """
    k = torch.arange(1, steps + 1, dtype=last.dtype, device=last.device) * dt
    return last[..., None, :2] + last[..., None, 2:4] * k[:, None]


class TrajectoryModel(nn.Module):
    """Base of the learned predictors: ``forward(scene) -> future[B, N, F, 2]``.

    Subclasses set :attr:`model_type` and :attr:`config_class` and implement :meth:`predict_raw`,
    which maps the gathered histories of the target vehicles to raw network outputs ``[M, F, 2]``
    (in scaled units); the base composes them into positions by :attr:`TrajectoryConfig.output`.
    """

    model_type: ClassVar[str]
    config_class: ClassVar[type[TrajectoryConfig]]

    def __init__(self, config: TrajectoryConfig) -> None:
        super().__init__()
        if not isinstance(config, self.config_class):
            raise TypeError(
                f"{type(self).__name__} needs a {self.config_class.__name__}; got "
                f"{type(config).__name__}"
            )
        self.config = config

    def predict_raw(self, scene: SceneTensors, histories: Histories) -> torch.Tensor:
        """Raw outputs ``[M, F, 2]`` for the vehicles of ``histories``."""
        raise NotImplementedError

    def forward(self, scene: SceneTensors, targets: torch.Tensor | None = None) -> torch.Tensor:
        """Predict the future positions of the target vehicles of every scene.

        Args:
            scene: the batch, from :func:`scalenet_sim.graph.scene_tensors`.
            targets: optional ``[B, N]`` bool subset of ``scene.target`` to predict (default: all).

        Returns:
            ``[B, N, F, 2]`` positions in each scene's last-step ego frame, 0 where not predicted.
        """
        mask = scene.target if targets is None else targets & scene.target
        histories = gather_histories(scene, mask)
        config = self.config
        future = scene.states_last.new_zeros(*mask.shape, config.future_steps, 2)
        if len(histories) == 0:
            return future
        raw = self.predict_raw(scene, histories) / config.position_scale
        if config.output == "residual_cv":
            positions = constant_velocity(histories.last, config.future_steps, config.dt) + raw
        else:
            positions = histories.origin[:, None, :] + raw
        future[histories.batch, histories.vehicle] = positions.to(future.dtype)
        return future

    def flops(self, n_vehicles: int) -> dict[str, int]:
        """Matrix-product FLOPs of one scene with ``n_vehicles`` in the graph, by component.

        The ego is one of the vehicles; the other ``n_vehicles − 1`` are predicted, every one
        with a full history.
        """
        raise NotImplementedError
