"""Checkpoints: a directory with ``model.safetensors`` (weights) and ``config.json``.

``config.json`` holds everything needed to rebuild the model and to know where it came from::

    {
      "format": "scalenet-sim/checkpoint", "format_version": 1,
      "model_type": "scalenet", "model_config": {...every config field...},
      "weights_file": "model.safetensors", "weights_sha256": "<hex>",
      "metadata": {"data_recipe": ..., "schedule": ..., "metrics": ..., ...},
      "package_version": "0.1.0", "torch_version": "2.13.0+cpu"
    }

Loading never executes code from the files (safetensors holds only tensors, JSON only data), and
checks, in order: the JSON parses, with no ``NaN`` / ``Infinity`` literal outside ``metadata``; the
format and version are ours; the model type and every config field are known, of the right type,
finite and within the sane ranges of :mod:`scalenet_sim.models.common` (widths, steps, dt,
scales); the weights' SHA-256 matches; every tensor name and shape matches the model; every
floating tensor is finite (and batch-norm variances are ≥ 0). The model is first built on
PyTorch's ``meta`` device (no memory), and only built for real once the weights file matches it,
so an absurd config never allocates. Any failure raises :class:`CheckpointError` naming the file
and the field or tensor at fault: a checkpoint that loads computes numbers, not NaN.

A SHA-256 match only says the weights file is the one that was saved, not that it is sound: a
run that diverged saves NaN weights with an honest digest, hence the finiteness check.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from scalenet_sim.models import MODEL_TYPES, TrajectoryModel

__all__ = [
    "CONFIG_FILE",
    "FORMAT",
    "FORMAT_VERSION",
    "WEIGHTS_FILE",
    "CheckpointError",
    "CheckpointInfo",
    "check_format",
    "check_weights_fields",
    "load_checkpoint",
    "read_checkpoint_info",
    "read_weights",
    "save_checkpoint",
    "sha256_file",
]

FORMAT = "scalenet-sim/checkpoint"
FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded: missing, foreign, corrupt or mismatched."""


@dataclass(frozen=True)
class CheckpointInfo:
    """What a checkpoint's ``config.json`` says besides the weights."""

    path: Path
    model_type: str
    model_config: dict[str, Any]
    metadata: dict[str, Any] = field(default_factory=dict)
    package_version: str | None = None


def sha256_file(path: Path) -> str:
    """The SHA-256 of a file, in hexadecimal (read in 1 MiB blocks)."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_checkpoint(
    model: TrajectoryModel,
    directory: str | os.PathLike[str],
    *,
    metadata: dict[str, Any] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``model`` to ``directory`` (created; refused if it already holds a checkpoint).

    Args:
        model: a :class:`TrajectoryModel`.
        directory: target directory.
        metadata: JSON-serialisable provenance (data recipe, schedule, wall time, metrics, …).
        overwrite: replace an existing checkpoint in ``directory`` (never other files).

    Returns:
        The directory.
    """
    from scalenet_sim._version import __version__

    directory = Path(directory)
    config_path, weights_path = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    if not overwrite and (config_path.exists() or weights_path.exists()):
        raise FileExistsError(
            f"{directory} already holds a checkpoint; pass overwrite=True to replace it"
        )
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    # Write to temporary names and rename, so an interrupted save never leaves a half checkpoint.
    with tempfile.NamedTemporaryFile(dir=directory, suffix=".tmp", delete=False) as tmp:
        tmp_weights = Path(tmp.name)
    save_file(tensors, str(tmp_weights))
    document = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_type": model.model_type,
        "model_config": model.config.to_dict(),
        "weights_file": WEIGHTS_FILE,
        "weights_sha256": sha256_file(tmp_weights),
        "metadata": metadata or {},
        "package_version": __version__,
        "torch_version": torch.__version__,
    }
    tmp_config = config_path.with_suffix(".json.tmp")
    tmp_config.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")
    os.replace(tmp_weights, weights_path)
    os.replace(tmp_config, config_path)
    return directory


class _NonFiniteLiteral(float):
    """A ``NaN`` / ``Infinity`` / ``-Infinity`` literal of ``config.json``, kept by name.

    Python's json module accepts these literals (strict JSON does not); remembering them lets the
    loader refuse them by field.
    """

    literal: str

    def __new__(cls, literal: str) -> _NonFiniteLiteral:
        value = super().__new__(cls, float(literal.replace("Infinity", "inf")))
        value.literal = literal
        return value


def _non_finite_literals(value: Any, where: str) -> list[tuple[str, str]]:
    """``(dotted field, literal)`` of every non-finite literal inside ``value``."""
    if isinstance(value, _NonFiniteLiteral):
        return [(where, value.literal)]
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, list):
        items = ((f"[{i}]", v) for i, v in enumerate(value))
    else:
        return []
    found = []
    for key, item in items:
        name = f"{where}{key}" if key.startswith("[") or not where else f"{where}.{key}"
        found.extend(_non_finite_literals(item, name))
    return found


def _plain(value: Any) -> Any:
    """``value`` with every :class:`_NonFiniteLiteral` turned back into a plain float."""
    if isinstance(value, _NonFiniteLiteral):
        return float(value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def _parse_config(config_path: Path) -> dict[str, Any]:
    """Parse ``config.json``; refuse NaN / ±Infinity literals anywhere but under ``metadata``.

    ``metadata`` is provenance, written by ``json.dumps`` from whatever training recorded (a
    diverged run's NaN validation loss is a fact worth keeping), and never enters the model; the
    model config and the file fields must be finite.
    """
    try:
        document = json.loads(config_path.read_text(), parse_constant=_NonFiniteLiteral)
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        # ValueError covers json.JSONDecodeError and integers too long to convert.
        raise CheckpointError(f"{config_path}: not valid JSON ({error})") from None
    if not isinstance(document, dict):
        return document
    outside = {k: v for k, v in document.items() if k != "metadata"}
    bad = _non_finite_literals(outside, "")
    if bad:
        name, literal = bad[0]
        raise CheckpointError(
            f"{config_path}: field {name!r} is {literal}; every value outside 'metadata' must be "
            "a finite number (a non-finite config value loads and then predicts NaN or inf)"
        )
    return _plain(document)


def _resolve(path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    if path.is_file() and path.name in (CONFIG_FILE, WEIGHTS_FILE):
        path = path.parent
    if not path.is_dir():
        raise CheckpointError(
            f"{path}: not a checkpoint directory (expected a directory holding {CONFIG_FILE} and "
            f"{WEIGHTS_FILE}, or one of those files)"
        )
    return path


def read_checkpoint_info(path: str | os.PathLike[str]) -> CheckpointInfo:
    """Read and check a checkpoint's ``config.json`` without loading the weights."""
    return _read_config(path)[0]


def _read_config(path: str | os.PathLike[str]) -> tuple[CheckpointInfo, dict[str, Any]]:
    """The checked :class:`CheckpointInfo` of a checkpoint and its whole parsed ``config.json``."""
    directory = _resolve(path)
    config_path = directory / CONFIG_FILE
    if not config_path.is_file():
        raise CheckpointError(f"{config_path}: missing (a checkpoint needs {CONFIG_FILE})")
    document = _parse_config(config_path)
    check_format(document, config_path, FORMAT, FORMAT_VERSION, "checkpoint")
    model_type = document.get("model_type")
    if model_type not in MODEL_TYPES:
        raise CheckpointError(
            f"{config_path}: field 'model_type' is {model_type!r}; expected one of "
            f"{sorted(MODEL_TYPES)}"
        )
    model_config = document.get("model_config")
    if not isinstance(model_config, dict):
        raise CheckpointError(f"{config_path}: field 'model_config' must be an object")
    metadata = document.get("metadata", {})
    if not isinstance(metadata, dict):
        raise CheckpointError(f"{config_path}: field 'metadata' must be an object")
    check_weights_fields(document, config_path, "checkpoint", WEIGHTS_FILE)
    info = CheckpointInfo(
        path=directory,
        model_type=model_type,
        model_config=model_config,
        metadata=metadata,
        package_version=document.get("package_version"),
    )
    return info, document


def _check_values(tensors: dict[str, torch.Tensor], order: list[str], weights_path: Path) -> None:
    """Refuse non-finite floating tensors and negative batch-norm variances, naming the first.

    Args:
        tensors: the loaded tensors.
        order: their names in the model's order (the first bad one in it is named).
        weights_path: the file, for the message.
    """
    bad = []
    for name in order:
        tensor = tensors[name]
        if tensor.is_floating_point() or tensor.is_complex():
            finite = torch.isfinite(tensor)
            if not bool(finite.all()):
                bad.append((name, int((~finite).sum()), tensor.numel()))
    if bad:
        name, count, total = bad[0]
        others = ""
        if len(bad) > 1:
            others = f"; {len(bad) - 1} more tensor(s) too, e.g. {[b[0] for b in bad[1:4]]}"
        raise CheckpointError(
            f"{weights_path}: tensor {name!r} holds {count} non-finite value(s) (NaN or ±inf) of "
            f"{total}{others}; every weight must be finite — the checkpoint was saved from a "
            "diverged run or damaged (its SHA-256 only proves it is the file that was saved)"
        )
    for name in order:
        # BatchNorm divides by sqrt(running_var + eps): a negative variance gives NaN.
        if name.endswith("running_var") and bool((tensors[name] < 0).any()):
            low = float(tensors[name].min())
            raise CheckpointError(
                f"{weights_path}: tensor {name!r} is a batch-norm variance but holds negative "
                f"values (min {low:g}); expected every entry >= 0"
            )


def check_format(
    document: Any,
    config_path: Path,
    name: str,
    version: int,
    what: str,
    error: type[ValueError] = CheckpointError,
) -> None:
    """Check that a parsed ``config.json`` is an object of format ``name``, version ``version``.

    Raises:
        ``error``: naming the field (``format`` or ``format_version``), what it holds and what
        was expected.
    """
    if not isinstance(document, dict) or document.get("format") != name:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise error(
            f"{config_path}: field 'format' is {found!r}, expected {name!r} — not a scalenet-sim "
            f"{what}"
        )
    if document.get("format_version") != version:
        raise error(
            f"{config_path}: field 'format_version' is {document.get('format_version')!r}; this "
            f"version of scalenet-sim reads version {version}"
        )


def check_weights_fields(
    document: dict[str, Any],
    config_path: Path,
    what: str,
    default: str | None = None,
    error: type[ValueError] = CheckpointError,
) -> str:
    """Check the ``weights_file`` and ``weights_sha256`` fields of a config document.

    Args:
        document: the parsed ``config.json``.
        config_path: its path, for messages.
        what: ``"checkpoint"`` or ``"agent"``, for messages.
        default: the weights file when the field is absent (None: the field is required).
        error: the exception raised.

    Returns:
        The weights file's name (inside the directory of ``config_path``).
    """
    weights_file = document.get("weights_file", default)
    if not isinstance(weights_file, str) or Path(weights_file).name != weights_file:
        raise error(
            f"{config_path}: field 'weights_file' must be a file name inside the {what} "
            f"directory; got {weights_file!r}"
        )
    if not isinstance(document.get("weights_sha256"), str):
        raise error(f"{config_path}: field 'weights_sha256' is missing or not a string")
    return weights_file


def read_weights(
    weights_path: Path,
    sha256: str,
    expected: dict[str, torch.Tensor],
    model: str,
    config_path: Path,
    error: type[ValueError] = CheckpointError,
    expected_by: str = "the config implies",
) -> dict[str, torch.Tensor]:
    """Read a safetensors file that must match a model exactly, and check every value.

    Shared by the predictor checkpoints and the RL agent files: the file must exist, match
    ``sha256`` (recorded in ``config_path``), hold exactly the tensors of ``expected`` (names,
    shapes, dtypes; e.g. a meta-device model's ``state_dict()``), and hold finite values
    (:func:`_check_values`).

    Args:
        weights_path: the safetensors file.
        sha256: its recorded digest.
        expected: name → a tensor of the expected shape and dtype.
        model: what the tensors must fit, for messages (``"a scalenet model with this config"``).
        config_path: the file that names and hashes ``weights_path``, for messages.
        error: the exception raised (a ``ValueError`` subclass naming the file and field).
        expected_by: what the expected shapes come from, for messages.

    Returns:
        The tensors, by name.
    """
    if not weights_path.is_file():
        raise error(f"{weights_path}: missing (named by {config_path})")
    if sha256_file(weights_path) != sha256:
        raise error(
            f"{weights_path}: SHA-256 does not match field 'weights_sha256' of {config_path} — the "
            "file is corrupt or was replaced"
        )
    try:
        tensors = load_file(str(weights_path))
    except (SafetensorError, OSError, ValueError) as reason:
        raise error(f"{weights_path}: not a readable safetensors file ({reason})") from None
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise error(
            f"{weights_path}: tensors do not match {model}; missing {missing}, "
            f"unexpected {unexpected}"
        )
    for name, tensor in tensors.items():
        if tensor.shape != expected[name].shape or tensor.dtype != expected[name].dtype:
            raise error(
                f"{weights_path}: tensor {name!r} has shape {tuple(tensor.shape)} {tensor.dtype}, "
                f"{expected_by} {tuple(expected[name].shape)} {expected[name].dtype}"
            )
    try:
        _check_values(tensors, list(expected), weights_path)
    except CheckpointError as reason:
        raise error(str(reason)) from None
    return tensors


def load_checkpoint(
    path: str | os.PathLike[str], device: str | torch.device = "cpu"
) -> tuple[TrajectoryModel, CheckpointInfo]:
    """Rebuild a model from a checkpoint directory (or its ``config.json`` / weights file).

    Returns:
        ``(model, info)``, the model in eval mode on ``device``.

    Raises:
        CheckpointError: naming the file and the field when anything does not match.
    """
    info, document = _read_config(path)
    config_path = info.path / CONFIG_FILE
    cls = MODEL_TYPES[info.model_type]
    try:
        # Type, finiteness and range of every field (the bounds of scalenet_sim.models.common):
        # checked before any model exists.
        config = cls.config_class.from_dict(
            info.model_config, source=f"{config_path} model_config", complete=True
        )
        # The expected tensors, from a model on the meta device: shapes only, no memory.
        with torch.device("meta"):
            skeleton = cls(config)  # type: ignore[call-arg]
    except (ValueError, TypeError) as error:
        raise CheckpointError(str(error)) from None
    weights_path = info.path / str(document.get("weights_file", WEIGHTS_FILE))
    tensors = read_weights(
        weights_path,
        document["weights_sha256"],
        skeleton.state_dict(),
        f"a {info.model_type} model with this config",
        config_path,
    )
    # Built for real only now: its tensors are exactly those of the (existing, checked) file.
    model = cls(config)  # type: ignore[call-arg]
    model.load_state_dict(tensors, strict=True)
    return model.to(device).eval(), info
