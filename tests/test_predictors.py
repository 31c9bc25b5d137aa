"""The Predictor API and checkpoints: names, CV exactness, batching, round trips, bad files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from scalenet_sim.checkpoint import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from scalenet_sim.models import ScaleNet, ScaleNetConfig, build_model
from scalenet_sim.predictors import (
    SHIPPED_VARIANTS,
    ConstantVelocityPredictor,
    NeuralPredictor,
    Predictor,
    available_predictors,
    load_predictor,
    register_predictor,
)
from tests.conftest import highway_scene

LEARNED = ("cslstm", "scalenet", "vlstm")  # the model types
NAMED = (*LEARNED, "scalenet-r")  # every learned predictor shipped by name


def test_registered_names() -> None:
    assert {"cv", *NAMED} <= set(available_predictors())
    assert isinstance(load_predictor("cv"), ConstantVelocityPredictor)
    for name in NAMED:
        predictor = load_predictor(name, pretrained=False)
        assert isinstance(predictor, NeuralPredictor) and predictor.name == name
    same = load_predictor("cv")
    assert load_predictor(same) is same


def test_unknown_name_and_duplicate_registration() -> None:
    with pytest.raises(ValueError, match=r"unknown predictor 'lstm': expected one of \['cslstm'"):
        load_predictor("lstm")
    with pytest.raises(ValueError, match="already registered"):
        register_predictor("cv", lambda **kw: ConstantVelocityPredictor())


@pytest.mark.parametrize("name", NAMED)
def test_pretrained_without_shipped_checkpoint_says_what_to_do(name, monkeypatch, tmp_path) -> None:
    import scalenet_sim.predictors as predictors

    monkeypatch.setattr(predictors, "SHIPPED_CHECKPOINTS", tmp_path)
    with pytest.raises(FileNotFoundError, match=r"no trained .* pretrained=False"):
        load_predictor(name)


def _constant_velocity_world(rng: np.random.Generator, n: int, steps: int = 16):
    """Every vehicle (the ego too) moves at constant velocity in an arbitrary direction."""
    position = rng.uniform(-30, 30, (n, 2)) + 1000.0
    heading = rng.uniform(-math.pi, math.pi, n)
    speed = rng.uniform(0, 30, n)
    velocity = np.stack((np.cos(heading), np.sin(heading)), -1) * speed[:, None]
    t = np.arange(steps) * 0.5
    states = np.zeros((steps, n, 5))
    states[..., :2] = position + t[:, None, None] * velocity
    states[..., 2:4] = velocity
    states[..., 4] = heading
    return states


def test_cv_predicts_constant_velocity_motion_exactly(rng) -> None:
    world = _constant_velocity_world(rng, 6)
    history, future = world[:8], world[8:]
    prediction = load_predictor("cv", radius=1e9).predict(history, np.ones((8, 6), bool), ego=2)
    ego = history[-1, 2]
    c, s = math.cos(ego[4]), math.sin(ego[4])
    rel = future[..., :2] - ego[:2]
    truth = np.stack((c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]), -1)
    truth = truth.transpose(1, 0, 2)
    assert prediction.valid.tolist() == [True, True, False, True, True, True]
    np.testing.assert_allclose(
        prediction.future[prediction.valid], truth[prediction.valid], atol=1e-4
    )
    np.testing.assert_array_equal(prediction.future[2], 0.0)


@pytest.mark.parametrize("name", ["cv", *NAMED])
def test_prediction_validity(name, rng) -> None:
    states, valid = highway_scene(rng, 5, spread=10.0)
    states[:, 3, 0] += 300.0  # out of range
    valid[-1, 4] = False  # vanished
    valid[:6, 1] = False  # partial history: predicted
    prediction = load_predictor(name, pretrained=False).predict(states, valid, ego=0)
    assert prediction.future.shape == (5, 8, 2) and prediction.future.dtype == np.float32
    assert prediction.valid.tolist() == [False, True, True, False, False]
    assert np.isfinite(prediction.future).all()


@pytest.mark.parametrize("name", ["cv", *NAMED])
def test_ego_alone(name) -> None:
    prediction = load_predictor(name, pretrained=False).predict(
        np.zeros((8, 1, 5)), np.ones((8, 1), bool)
    )
    assert prediction.valid.tolist() == [False] and np.isfinite(prediction.future).all()


@pytest.mark.parametrize("name", ["cv", *NAMED])
def test_two_hundred_vehicles(name, rng) -> None:
    states, valid = highway_scene(rng, 200, spread=45.0)
    predictor = load_predictor(name, pretrained=False, radius=math.inf)
    prediction = predictor.predict(states, valid)
    assert prediction.valid.sum() == 199 and np.isfinite(prediction.future).all()


@pytest.mark.parametrize("name", ["cv", *NAMED])
def test_batch_equals_per_scene(name, rng) -> None:
    scenes = [highway_scene(rng, n, spread=20.0) for n in (4, 1, 9)]
    scenes[2][1][:4, 3] = False
    predictor = load_predictor(name, pretrained=False)
    batch = predictor.predict_batch([s for s, _ in scenes], [v for _, v in scenes], ego=[1, 0, 2])
    for (states, valid), ego, got in zip(scenes, [1, 0, 2], batch, strict=True):
        single = predictor.predict(states, valid, ego=ego)
        np.testing.assert_array_equal(got.valid, single.valid)
        np.testing.assert_allclose(got.future, single.future, atol=1e-5)


def test_wrong_history_length_and_shapes() -> None:
    predictor = load_predictor("cv")
    with pytest.raises(ValueError, match=r"T = 8 history steps .* got states with T = 5"):
        predictor.predict(np.zeros((5, 2, 5)), np.ones((5, 2), bool))
    with pytest.raises(ValueError, match=r"predict takes one scene.*predict_batch"):
        predictor.predict(np.zeros((2, 8, 2, 5)), np.ones((2, 8, 2), bool))
    bad = np.zeros((8, 2, 5))
    bad[3, 1, 2] = np.nan
    with pytest.raises(ValueError, match=r"vehicle 1 at time step 3"):
        predictor.predict(bad, np.ones((8, 2), bool))
    with pytest.raises(ValueError, match="radius must be a positive"):
        ConstantVelocityPredictor(radius=-1.0)


def test_a_new_predictor_plugs_in_by_subclassing() -> None:
    class Stationary(Predictor):
        name = "stationary"

        def predict_tensors(self, scene):
            last = scene.states_last[:, -1, :, None, :2].expand(-1, -1, self.future_steps, -1)
            return last * scene.target[..., None, None]

    states = np.zeros((8, 2, 5))
    states[:, 1, :2] = [5.0, 4.0]
    prediction = Stationary().predict(states, np.ones((8, 2), bool))
    np.testing.assert_allclose(prediction.future[1], np.tile([5.0, 4.0], (8, 1)))


# ---------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("name", LEARNED)
def test_checkpoint_round_trip_is_exact(name, tmp_path, rng) -> None:
    model = build_model(name)
    with torch.no_grad():  # make every tensor, buffers too, differ from a fresh init
        for tensor in model.state_dict().values():
            if tensor.is_floating_point():
                tensor.add_(torch.rand_like(tensor) * 0.01)
    metadata = {"data_recipe": {"env": "highway-v0"}, "metrics": {"rmse_4s": 1.23}}
    save_checkpoint(model, tmp_path / "ckpt", metadata=metadata)
    loaded, info = load_checkpoint(tmp_path / "ckpt")
    assert info.model_type == name and info.metadata == metadata
    assert loaded.config == model.config
    for key, tensor in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], tensor), key
    states, valid = highway_scene(rng, 6, spread=20.0)
    direct = NeuralPredictor(model).predict(states, valid)
    via_path = load_predictor(tmp_path / "ckpt" / CONFIG_FILE).predict(states, valid)
    np.testing.assert_array_equal(direct.future, via_path.future)


def test_save_refuses_to_overwrite(tmp_path) -> None:
    save_checkpoint(ScaleNet(), tmp_path)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_checkpoint(ScaleNet(), tmp_path)
    save_checkpoint(ScaleNet(), tmp_path, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == [CONFIG_FILE, WEIGHTS_FILE]


@pytest.fixture
def checkpoint(tmp_path):
    return save_checkpoint(ScaleNet(ScaleNetConfig(gcn_features=(8, 8, 8))), tmp_path / "c")


def _edit_config(checkpoint, **changes):
    path = checkpoint / CONFIG_FILE
    document = json.loads(path.read_text())
    for key, value in changes.items():
        if key.startswith("model_config."):
            document["model_config"][key.split(".", 1)[1]] = value
        else:
            document[key] = value
    path.write_text(json.dumps(document))


def test_corrupt_weights_are_named(checkpoint) -> None:
    weights = checkpoint / WEIGHTS_FILE
    data = bytearray(weights.read_bytes())
    data[-10] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=rf"{WEIGHTS_FILE}: SHA-256 does not match"):
        load_checkpoint(checkpoint)


def test_unreadable_weights_are_named(checkpoint) -> None:
    weights = checkpoint / WEIGHTS_FILE
    weights.write_bytes(b"not a safetensors file")
    from scalenet_sim.checkpoint import sha256_file

    _edit_config(checkpoint, weights_sha256=sha256_file(weights))
    with pytest.raises(CheckpointError, match=rf"{WEIGHTS_FILE}: not a readable safetensors"):
        load_checkpoint(checkpoint)


def test_foreign_file_is_named(checkpoint) -> None:
    _edit_config(checkpoint, format="huggingface")
    with pytest.raises(CheckpointError, match=r"config.json: field 'format' is 'huggingface'"):
        load_checkpoint(checkpoint)


def test_not_json_is_named(checkpoint) -> None:
    (checkpoint / CONFIG_FILE).write_text("{ nope")
    with pytest.raises(CheckpointError, match=r"config.json: not valid JSON"):
        load_checkpoint(checkpoint)


def test_mismatched_architecture_names_the_tensor(checkpoint) -> None:
    _edit_config(checkpoint, **{"model_config.gcn_features": [16, 8, 8]})
    with pytest.raises(CheckpointError, match=r"tensor 'egcn.0.w_gcn' has shape \(5, 8\)"):
        load_checkpoint(checkpoint)


def test_wrong_model_type_names_the_tensors(checkpoint) -> None:
    from scalenet_sim.models import VLSTMConfig

    _edit_config(checkpoint, model_type="vlstm", model_config=VLSTMConfig().to_dict())
    with pytest.raises(CheckpointError, match=r"do not match a vlstm model.*unexpected \['egcn"):
        load_checkpoint(checkpoint)


def test_unknown_config_field_and_version_are_named(checkpoint) -> None:
    _edit_config(checkpoint, **{"model_config.dropout": 0.1})
    with pytest.raises(CheckpointError, match=r"model_config: unknown field\(s\) \['dropout'\]"):
        load_checkpoint(checkpoint)
    _edit_config(checkpoint, format_version=99)
    with pytest.raises(CheckpointError, match=r"field 'format_version' is 99"):
        load_checkpoint(checkpoint)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("gcn_features", [8.5, 8, 8], r"every element of field 'gcn_features' must be an integer"),
        ("gcn_features", ["a", 8, 8], r"every element of field 'gcn_features' must be an integer"),
        ("mlp_hidden", [[1]], r"every element of field 'mlp_hidden' must be an integer"),
        ("position_scale", True, r"field 'position_scale' must be a number"),
        ("output", "velocity", r"field 'output' must be one of \['residual_cv', 'position'\]"),
    ],
)
def test_bad_config_values_are_named(checkpoint, field, value, message) -> None:
    _edit_config(checkpoint, **{f"model_config.{field}": value})
    with pytest.raises(CheckpointError, match=r"config.json model_config: .*" + message):
        load_checkpoint(checkpoint)


def test_a_config_missing_fields_is_refused_not_filled_with_defaults(checkpoint) -> None:
    document = json.loads((checkpoint / CONFIG_FILE).read_text())
    del document["model_config"]["output"], document["model_config"]["edge_normalization"]
    (checkpoint / CONFIG_FILE).write_text(json.dumps(document))
    with pytest.raises(
        CheckpointError, match=r"missing field\(s\) \['edge_normalization', 'output'\]"
    ):
        load_checkpoint(checkpoint)


def test_weights_file_must_stay_inside_the_checkpoint(checkpoint) -> None:
    _edit_config(checkpoint, weights_file="../../elsewhere.safetensors")
    with pytest.raises(CheckpointError, match=r"field 'weights_file' must be a file name inside"):
        load_checkpoint(checkpoint)
    _edit_config(checkpoint, weights_file=WEIGHTS_FILE, metadata=[1, 2])
    with pytest.raises(CheckpointError, match=r"field 'metadata' must be an object"):
        load_checkpoint(checkpoint)


def test_bad_load_predictor_arguments() -> None:
    with pytest.raises(ValueError, match=r"expects a predictor name.*got int 123"):
        load_predictor(123)  # type: ignore[arg-type]
    with pytest.raises(
        ValueError, match=r"predictor 'cv' does not take the argument\(s\) \['foo'\]"
    ):
        load_predictor("cv", foo=1)


def test_ego_seen_only_recently_still_gets_predictions(rng) -> None:
    states, valid = highway_scene(rng, 4, spread=20.0)
    valid[:5, 0] = False  # the episode is 1 s old
    for name in ["cv", *NAMED]:
        prediction = load_predictor(name, pretrained=False).predict(states, valid, ego=0)
        assert prediction.valid[1:].any() and np.isfinite(prediction.future).all()


def test_missing_files_are_named(tmp_path, checkpoint) -> None:
    with pytest.raises(CheckpointError, match="not a checkpoint directory"):
        load_checkpoint(tmp_path / "absent")
    (checkpoint / WEIGHTS_FILE).unlink()
    with pytest.raises(CheckpointError, match=rf"{WEIGHTS_FILE}: missing"):
        load_checkpoint(checkpoint)


def test_int8_precision_runs_quantised_layers(rng) -> None:
    # Speed and accuracy of int8 on trained weights are measured by benchmarks/precision.py (it
    # is no faster here and less accurate); this checks the path itself.
    states, valid = highway_scene(rng, 6, spread=20.0)
    torch.manual_seed(3)
    model = build_model("scalenet")
    fp32 = NeuralPredictor(model).predict(states, valid)
    int8 = NeuralPredictor(model, precision="int8").predict(states, valid)
    np.testing.assert_array_equal(int8.valid, fp32.valid)
    assert np.abs(int8.future - fp32.future).max() < 0.1  # metres, on these untrained weights
    assert not np.array_equal(int8.future, fp32.future)  # it really is another computation
    quantised = NeuralPredictor(model, precision="int8").model
    assert type(quantised.encoder) is torch.nn.LSTM  # reads the raw states: kept in fp32
    assert type(quantised.decoder) is not torch.nn.LSTM  # the dynamically quantised LSTM
    assert type(quantised.mlp[0]) is not torch.nn.Linear
    with pytest.raises(ValueError, match="precision must be 'fp32' or 'int8'"):
        NeuralPredictor(model, precision="fp16")


@pytest.mark.parametrize("name", NAMED)
def test_shipped_checkpoints_load_and_predict_finite_values(name, rng) -> None:
    predictor = load_predictor(name)  # the trained weights inside the package
    info = predictor.info
    model_type = SHIPPED_VARIANTS[name][0] if name in SHIPPED_VARIANTS else name
    assert info is not None and info.model_type == model_type and predictor.name == name
    for key in ("data_recipe", "schedule", "training_wall_s", "test_metrics"):
        assert key in info.metadata, key
    states, valid = highway_scene(rng, 8, spread=30.0)
    prediction = predictor.predict(states, valid)
    assert prediction.valid[1:].any() and np.isfinite(prediction.future).all()
    # Trained on highway traffic: constant-speed vehicles stay within a few metres of CV at 1 s.
    cv = load_predictor("cv").predict(states, valid)
    gap = np.linalg.norm(prediction.future[prediction.valid, 1] - cv.future[cv.valid, 1], axis=-1)
    assert np.median(gap) < 3.0


def test_min_history_falls_back_to_constant_velocity_for_short_histories() -> None:
    t, n = 8, 5
    states = np.zeros((t, n, 5))
    for i in range(n):
        v = 20.0 + 0.7 * i  # all stay within the 50 m radius of the ego (vehicle 0)
        states[:, i, 0] = 8.0 * i + v * 0.5 * np.arange(t)
        states[:, i, 1] = 4.0 * (i % 3)
        states[:, i, 2] = v
    valid = np.ones((t, n), bool)
    valid[:5, 2] = False  # vehicle 2 seen for its last 3 steps
    valid[:1, 3] = False  # vehicle 3 for 7
    cv_prediction = load_predictor("cv").predict(states, valid, ego=0)
    assert cv_prediction.valid[1:].all()
    cv = cv_prediction.future
    floor = load_predictor("scalenet", min_history=6).predict(states, valid, ego=0)
    raw = load_predictor("scalenet", min_history=1).predict(states, valid, ego=0)
    np.testing.assert_allclose(floor.future[2], cv[2], atol=1e-5)  # short: constant velocity
    np.testing.assert_allclose(floor.future[[1, 3, 4]], raw.future[[1, 3, 4]], atol=1e-5)
    assert not np.allclose(raw.future[2], cv[2], atol=1e-3)  # the network alone differs
    with pytest.raises(ValueError, match="min_history"):
        load_predictor("scalenet", min_history=0)


def test_shipped_variant_of_another_model_type_is_refused(monkeypatch, tmp_path) -> None:
    import scalenet_sim.predictors as predictors

    save_checkpoint(build_model("vlstm"), tmp_path / "scalenet-r")
    monkeypatch.setattr(predictors, "SHIPPED_CHECKPOINTS", tmp_path)
    expected = r"'scalenet-r' checkpoint .* 'vlstm' model; expected 'scalenet'"
    with pytest.raises(ValueError, match=expected):
        load_predictor("scalenet-r")
