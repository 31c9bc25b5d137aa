"""Checkpoints that would load but compute garbage are refused at load, by tensor or by field.

Every damaged checkpoint here starts from a real one written by ``save_checkpoint``; damaged
weights get an honestly recomputed SHA-256, so only the value checks can catch them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from scalenet_sim import load_predictor
from scalenet_sim.checkpoint import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
    sha256_file,
)
from scalenet_sim.models import VLSTM, ScaleNet, ScaleNetConfig, VLSTMConfig
from scalenet_sim.models.common import MAX_DEPTH, MAX_STEPS, MAX_WIDTH
from scalenet_sim.predictors import SHIPPED_CHECKPOINTS
from tests.conftest import highway_scene

SMALL = VLSTMConfig(encoder_hidden=16, decoder_hidden=16, mlp_hidden=(16,))


@pytest.fixture
def checkpoint(tmp_path) -> Path:
    return save_checkpoint(VLSTM(SMALL), tmp_path / "vlstm")


@pytest.fixture
def scalenet_checkpoint(tmp_path) -> Path:
    config = ScaleNetConfig(
        gcn_features=(8, 8, 8), encoder_hidden=16, decoder_hidden=16, mlp_hidden=(16,)
    )
    return save_checkpoint(ScaleNet(config), tmp_path / "scalenet")


def _damage_tensor(checkpoint: Path, name: str, index: int, value: float) -> None:
    """Write ``value`` into one entry of tensor ``name`` and record the new file's true digest."""
    weights = checkpoint / WEIGHTS_FILE
    tensors = load_file(str(weights))
    tensors[name].view(-1)[index] = value
    save_file(tensors, str(weights))
    path = checkpoint / CONFIG_FILE
    document = json.loads(path.read_text())
    document["weights_sha256"] = sha256_file(weights)
    path.write_text(json.dumps(document))


def _set(checkpoint: Path, field: str, value: object, section: str = "model_config") -> None:
    """Set ``document[section][field]`` (the top level if ``section`` is empty).

    ``json.dumps`` writes ``float("inf")`` / ``float("nan")`` as the bare literals ``Infinity`` /
    ``NaN``, as a careless writer (or a hand edit) would.
    """
    path = checkpoint / CONFIG_FILE
    document = json.loads(path.read_text())
    (document[section] if section else document)[field] = value
    path.write_text(json.dumps(document))


def _refuse_real_models(monkeypatch) -> list[str]:
    """Make building a V-LSTM record the default device and fail unless it is ``meta``."""
    built: list[str] = []
    original = VLSTM.__init__

    def init(self, config=None) -> None:
        device = torch.get_default_device().type
        built.append(device)
        assert device == "meta", "a model was allocated for a config that must be refused"
        original(self, config)

    monkeypatch.setattr(VLSTM, "__init__", init)
    return built


# ---------------------------------------------------------------------------- weights


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_weights_with_a_matching_digest_are_refused_by_tensor(checkpoint, value) -> None:
    _damage_tensor(checkpoint, "mlp.0.weight", 7, value)
    with pytest.raises(
        CheckpointError,
        match=rf"{WEIGHTS_FILE}: tensor 'mlp.0.weight' holds 1 non-finite value\(s\) "
        r"\(NaN or ±inf\) of 256;.*must be finite",
    ):
        load_checkpoint(checkpoint)


def test_the_first_bad_tensor_is_named_and_the_others_counted(checkpoint) -> None:
    _damage_tensor(checkpoint, "decoder.weight_hh_l0", 0, math.nan)
    _damage_tensor(checkpoint, "decoder.weight_hh_l0", 3, math.inf)
    _damage_tensor(checkpoint, "encoder.bias_ih_l0", 1, math.nan)
    with pytest.raises(
        CheckpointError,
        match=r"tensor 'encoder.bias_ih_l0' holds 1 non-finite.*1 more tensor\(s\) too, "
        r"e.g. \['decoder.weight_hh_l0'\]",
    ):
        load_checkpoint(checkpoint)


def test_a_negative_batch_norm_variance_is_refused(scalenet_checkpoint) -> None:
    _damage_tensor(scalenet_checkpoint, "norm.running_var", 2, -0.5)
    with pytest.raises(
        CheckpointError, match=r"tensor 'norm.running_var' is a batch-norm variance.*min -0.5"
    ):
        load_checkpoint(scalenet_checkpoint)


def test_sound_damage_free_weights_still_load_exactly(checkpoint) -> None:
    _damage_tensor(checkpoint, "mlp.0.weight", 7, 1.5)  # finite: a legitimate weight
    model, _ = load_checkpoint(checkpoint)
    assert model.mlp[0].weight.view(-1)[7] == 1.5


# ---------------------------------------------------------------------------- config literals


@pytest.mark.parametrize(("value", "literal"), [(math.inf, "Infinity"), (math.nan, "NaN")])
def test_a_non_finite_dt_literal_is_refused_by_field(checkpoint, value, literal) -> None:
    _set(checkpoint, "dt", value)
    assert f'"dt": {literal}' in (checkpoint / CONFIG_FILE).read_text()
    with pytest.raises(
        CheckpointError,
        match=rf"{CONFIG_FILE}: field 'model_config.dt' is {literal}; every value outside "
        r"'metadata' must be a finite number",
    ):
        load_checkpoint(checkpoint)


def test_non_finite_literals_are_refused_in_lists_and_file_fields(checkpoint) -> None:
    _set(checkpoint, "mlp_hidden", [16, -math.inf])
    with pytest.raises(CheckpointError, match=r"field 'model_config.mlp_hidden\[1\]' is -Infinity"):
        load_checkpoint(checkpoint)
    _set(checkpoint, "mlp_hidden", [16])
    _set(checkpoint, "format_version", math.nan, section="")
    with pytest.raises(CheckpointError, match=r"field 'format_version' is NaN"):
        load_checkpoint(checkpoint)


def test_metadata_may_keep_a_nan(checkpoint) -> None:
    """Provenance such as a diverged run's validation loss is kept; it never enters the model."""
    _set(checkpoint, "val", {"loss": math.nan, "rmse": [1.0, math.inf]}, section="metadata")
    model, info = load_checkpoint(checkpoint)
    assert math.isnan(info.metadata["val"]["loss"]) and info.metadata["val"]["rmse"][1] == math.inf
    assert type(info.metadata["val"]["loss"]) is float
    assert isinstance(model, VLSTM)


def test_an_overflowing_number_is_refused_as_not_finite(checkpoint) -> None:
    path = checkpoint / CONFIG_FILE
    path.write_text(path.read_text().replace('"dt": 0.5', '"dt": 1e400'))  # parses as inf
    with pytest.raises(
        CheckpointError, match=r"field 'dt' must be a finite number \(not NaN or ±inf\); got inf"
    ):
        load_checkpoint(checkpoint)


def test_an_integer_too_long_to_parse_is_a_checkpoint_error(checkpoint) -> None:
    path = checkpoint / CONFIG_FILE
    text = path.read_text().replace('"encoder_hidden": 16', '"encoder_hidden": ' + "9" * 5000)
    path.write_text(text)
    with pytest.raises(CheckpointError, match=rf"{CONFIG_FILE}: not valid JSON"):
        load_checkpoint(checkpoint)


# ---------------------------------------------------------------------------- config ranges


def test_a_gigantic_width_is_refused_before_any_model_is_built(checkpoint, monkeypatch) -> None:
    built = _refuse_real_models(monkeypatch)
    _set(checkpoint, "encoder_hidden", 1_000_000_000_000)
    with pytest.raises(
        CheckpointError,
        match=rf"{CONFIG_FILE} model_config: VLSTMConfig.encoder_hidden must be an integer in "
        rf"\[1, {MAX_WIDTH}\] \(MAX_WIDTH in scalenet_sim.models.common\); got 1000000000000",
    ):
        load_checkpoint(checkpoint)
    assert built == []  # not even on the meta device


def test_a_width_given_as_a_float_is_refused(checkpoint, monkeypatch) -> None:
    built = _refuse_real_models(monkeypatch)
    _set(checkpoint, "encoder_hidden", 1e12)
    with pytest.raises(
        CheckpointError, match=r"field 'encoder_hidden' must be an integer; got 1000000000000.0"
    ):
        load_checkpoint(checkpoint)
    assert built == []


def test_an_in_range_config_that_does_not_fit_the_weights_never_allocates(
    checkpoint, monkeypatch
) -> None:
    """The config is compared with the weights on the meta device before a real model exists."""
    built = _refuse_real_models(monkeypatch)
    _set(checkpoint, "encoder_hidden", MAX_WIDTH)
    _set(checkpoint, "decoder_hidden", MAX_WIDTH)
    with pytest.raises(
        CheckpointError, match=r"tensor '.*' has shape \(64.*the config implies \(16384"
    ):
        load_checkpoint(checkpoint)
    assert built == ["meta"]


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("encoder_hidden", 0, rf"encoder_hidden must be an integer in \[1, {MAX_WIDTH}\].*; got 0"),
        ("decoder_hidden", -3, rf"decoder_hidden must be an integer in \[1, {MAX_WIDTH}\]"),
        ("mlp_hidden", [16, 0], rf"mlp_hidden must be integers in \[1, {MAX_WIDTH}\]"),
        ("mlp_hidden", [16, 5000], rf"mlp_hidden must be integers in \[1, {MAX_WIDTH}\]"),
        ("mlp_hidden", [16] * (MAX_DEPTH + 1), rf"mlp_hidden must be 0 to {MAX_DEPTH} sizes"),
        ("history_steps", 0, rf"history_steps must be an integer in \[1, {MAX_STEPS}\]"),
        ("history_steps", 10**6, r"history_steps must be .*\(MAX_STEPS in .*\); got 1000000"),
        ("future_steps", MAX_STEPS + 1, rf"future_steps must be an integer in \[1, {MAX_STEPS}\]"),
        ("dt", 0.0, r"VLSTMConfig.dt must be a number in \(0, 10\] s; got 0.0"),
        ("dt", 3600.0, r"VLSTMConfig.dt must be a number in \(0, 10\] s; got 3600.0"),
        ("position_scale", 1e-9, r"position_scale must be a number in \[0.0001, 10000\]"),
        ("velocity_scale", -0.1, r"velocity_scale must be a number in \[0.0001, 10000\]"),
    ],
)
def test_out_of_range_config_values_are_named_with_the_range(
    checkpoint, monkeypatch, field, value, message
) -> None:
    built = _refuse_real_models(monkeypatch)
    _set(checkpoint, field, value)
    with pytest.raises(CheckpointError, match=rf"{CONFIG_FILE} model_config: .*{message}"):
        load_checkpoint(checkpoint)
    assert built == []


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("gcn_features", [8, -1, 8], rf"gcn_features must be integers in \[1, {MAX_WIDTH}\]"),
        ("gcn_features", [], r"gcn_features must be 1 to 64 sizes"),
        ("attention_filters", [4, 0, 4], r"attention_filters must be integers in \[1, 4096\]"),
        ("attention_guard", 5.0, r"attention_guard must be a number in \[0, 1\]; got 5.0"),
    ],
)
def test_scalenet_sizes_are_bounded(scalenet_checkpoint, field, value, message) -> None:
    _set(scalenet_checkpoint, field, value)
    with pytest.raises(CheckpointError, match=rf"ScaleNetConfig.{message}"):
        load_checkpoint(scalenet_checkpoint)


def test_cslstm_sizes_are_bounded(tmp_path) -> None:
    from scalenet_sim.models import CSLSTM, CSLSTMConfig

    path = save_checkpoint(CSLSTM(CSLSTMConfig(embedding=8, encoder_hidden=8)), tmp_path / "cs")
    for field, value, message in [
        ("dynamics", 10**9, r"CSLSTMConfig.dynamics must be an integer in \[1, 4096\]"),
        ("grid", [13, 100_000], r"CSLSTMConfig.grid must be \(longitudinal in \[5, 256\]"),
        ("cell_size", [1e9, 4.0], r"CSLSTMConfig.cell_size must be two sizes in \(0, 100\] m"),
        ("conv_channels", [64, 0], r"CSLSTMConfig.conv_channels must be two channel counts"),
    ]:
        original = json.loads((path / CONFIG_FILE).read_text())["model_config"][field]
        _set(path, field, value)
        with pytest.raises(CheckpointError, match=message):
            load_checkpoint(path)
        _set(path, field, original)
    load_checkpoint(path)


def test_configs_built_in_code_get_the_same_bounds() -> None:
    with pytest.raises(ValueError, match=r"VLSTMConfig.encoder_hidden must be an integer in"):
        VLSTMConfig(encoder_hidden=10**12)
    with pytest.raises(
        ValueError, match=r"VLSTMConfig.dt must be a number in \(0, 10\] s; got nan"
    ):
        VLSTMConfig(dt=math.nan)
    with pytest.raises(ValueError, match=r"field 'dt' must be a finite number .*; got inf"):
        VLSTMConfig.from_dict({"dt": math.inf})


# ---------------------------------------------------------------------------- shipped ones


@pytest.mark.parametrize("name", ["scalenet", "vlstm", "cslstm"])
def test_shipped_checkpoints_pass_every_check(name, rng) -> None:
    model, info = load_checkpoint(SHIPPED_CHECKPOINTS / name)
    assert info.model_type == name
    assert all(torch.isfinite(t).all() for t in model.state_dict().values())
    predictor = load_predictor(name)
    states, valid = highway_scene(rng, 6, spread=20.0)
    prediction = predictor.predict(states, valid)
    assert prediction.valid[1:].all() and np.isfinite(prediction.future).all()


def test_shipped_relational_variant_is_the_unit_weight_layer_with_its_provenance(rng) -> None:
    """``scalenet-r``: a SCALE-Net checkpoint whose config is the registered variant's, whose
    fresh build has the same parameters, and whose predictions are not the paper model's."""
    from scalenet_sim.models import build_model
    from scalenet_sim.predictors import SHIPPED_VARIANTS

    model_type, variant = SHIPPED_VARIANTS["scalenet-r"]
    model, info = load_checkpoint(SHIPPED_CHECKPOINTS / "scalenet-r")
    assert info.model_type == model_type == "scalenet"
    for field, value in variant.items():
        assert getattr(model.config, field) == value, field
    fresh = build_model(model_type, variant)
    assert {k: v.shape for k, v in fresh.state_dict().items()} == {
        k: v.shape for k, v in model.state_dict().items()
    }
    assert all(torch.isfinite(t).all() for t in model.state_dict().values())
    metadata = info.metadata
    assert metadata["schedule"]["model_config"] == variant
    assert metadata["warm_start_from"][0]["path"] == "runs/shipped-v1/vlstm"
    assert set(metadata["test_metrics"]) == {"test", "heterogeneous", "aggressive", "default"}
    for report in metadata["test_metrics"].values():
        assert 0.1 < report["rmse"]["1s"] < report["rmse"]["4s"] < 4.0

    relational, paper = load_predictor("scalenet-r"), load_predictor("scalenet")
    assert relational.name == "scalenet-r"
    states, valid = highway_scene(rng, 8, spread=20.0)
    a, b = relational.predict(states, valid), paper.predict(states, valid)
    assert a.valid[1:].all() and np.isfinite(a.future).all()
    assert np.abs(a.future - b.future)[1:].max() > 1e-3
