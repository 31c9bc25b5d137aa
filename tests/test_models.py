"""Models: shapes, masks, partial histories, recurrent cost on valid vehicles only, FLOP counts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from scalenet_sim.graph import pad_scenes, scene_tensors
from scalenet_sim.models import (
    CSLSTM,
    MODEL_TYPES,
    VLSTM,
    ScaleNet,
    ScaleNetConfig,
    VLSTMConfig,
    build_model,
)
from tests.conftest import highway_scene

MODELS = sorted(MODEL_TYPES)


def _tensors(scenes, egos=None, radius=50.0):
    states, valid = pad_scenes([s for s, _ in scenes], [v for _, v in scenes])
    egos = torch.zeros(len(scenes), dtype=torch.int64) if egos is None else torch.tensor(egos)
    return scene_tensors(torch.from_numpy(states), torch.from_numpy(valid), egos, radius)


@pytest.mark.parametrize("model_type", MODELS)
def test_output_shape_masks_and_finiteness(model_type: str, rng: np.random.Generator) -> None:
    scenes = [highway_scene(rng, 6), highway_scene(rng, 3), highway_scene(rng, 1)]
    scene = _tensors(scenes, egos=[0, 2, 0])
    model = build_model(model_type).eval()
    out = model(scene)
    assert out.shape == (3, 6, 8, 2)
    assert torch.isfinite(out).all()
    # Nothing is predicted for the ego, the padding, or vehicles outside the graph.
    not_target = ~scene.target
    assert torch.all(out[not_target] == 0)
    assert torch.all(out[scene.target].abs().sum(-1) > 0)


@pytest.mark.parametrize("model_type", MODELS)
def test_recurrent_cost_is_proportional_to_valid_vehicles(model_type, rng) -> None:
    states, valid = highway_scene(rng, 5)
    # 95 padded slots, and 2 real vehicles outside the radius.
    far = highway_scene(rng, 2)[0]
    far[..., 0] += 500.0
    padded_states = np.concatenate([states, far, np.zeros((8, 95, 5))], axis=1)
    padded_valid = np.concatenate([valid, np.ones((8, 2), bool), np.zeros((8, 95), bool)], axis=1)
    model = build_model(model_type).eval()
    sizes: list[int] = []
    for module in model.modules():
        if isinstance(module, torch.nn.LSTM):
            module.register_forward_hook(
                lambda m, inputs, out: sizes.append(int(out[1][0].shape[1]))
            )
    model(_tensors([(padded_states, padded_valid)]))
    # 4 targets; CS-LSTM also encodes the ego as a neighbour (5 vehicles in the graph).
    expected = [5, 4] if model_type == "cslstm" else [4, 4]
    assert sizes == expected


@pytest.mark.parametrize("model_type", MODELS)
def test_partial_history_is_predicted_from_its_own_steps_only(model_type, rng) -> None:
    states, valid = highway_scene(rng, 4)
    valid[:5, 2] = False  # vehicle 2 appeared 1 s ago: a 3-step history
    model = build_model(model_type).eval()
    base = model(_tensors([(states, valid)], radius=1e9))
    garbage = states.copy()
    garbage[:5, 2] = rng.normal(size=(5, 5)) * 1e3
    again = model(_tensors([(garbage, valid)], radius=1e9))
    torch.testing.assert_close(again, base)
    assert torch.isfinite(base).all() and base[0, 2].abs().sum() > 0
    # The 3 steps it has do matter.
    moved = states.copy()
    moved[5:, 2, 2] += 3.0
    assert not torch.allclose(model(_tensors([(moved, valid)], radius=1e9))[0, 2], base[0, 2])


def test_vlstm_partial_history_equals_running_the_lstm_on_those_steps(rng) -> None:
    states, valid = highway_scene(rng, 2)
    valid[:5, 1] = False
    model = VLSTM().eval()
    got = model(_tensors([(states, valid)]))[0, 1]
    # The same vehicle with a 3-step history given as a 3-step scene.
    short = VLSTM(VLSTMConfig(history_steps=3))
    short.load_state_dict(model.state_dict())
    short.eval()
    expected = short(_tensors([(states[5:], valid[5:])]))[0, 1]
    torch.testing.assert_close(got, expected)


def test_scalenet_interaction_changes_predictions_vlstm_does_not(rng) -> None:
    states, valid = highway_scene(rng, 3)
    neighbour = states.copy()
    neighbour[:, 2, 2] += 5.0  # vehicle 2 drives faster; vehicle 1 is unchanged
    for cls, changes in ((ScaleNet, True), (VLSTM, False)):
        model = cls().eval()
        a = model(_tensors([(states, valid)]))[0, 1]
        b = model(_tensors([(neighbour, valid)]))[0, 1]
        assert (not torch.allclose(a, b)) is changes, cls.__name__


def test_batch_norm_in_training_uses_valid_vehicles_only(rng) -> None:
    # The same scene with 20 extra padded slots gives the same outputs and batch statistics.
    states, valid = highway_scene(rng, 4, spread=20.0)
    torch.manual_seed(0)
    a = ScaleNet().train()
    torch.manual_seed(0)
    b = ScaleNet().train()
    plain = _tensors([(states, valid)])
    wide = _tensors(
        [
            (
                np.concatenate([states, np.zeros((8, 20, 5))], 1),
                np.concatenate([valid, np.zeros((8, 20), bool)], 1),
            )
        ]
    )
    torch.testing.assert_close(a(plain), b(wide)[:, :4])
    torch.testing.assert_close(a.norm.running_mean, b.norm.running_mean)
    torch.testing.assert_close(a.norm.running_var, b.norm.running_var)
    assert not torch.allclose(a.norm.running_mean, torch.zeros_like(a.norm.running_mean))


def test_batch_norm_training_with_a_single_vehicle_does_not_fail() -> None:
    model = ScaleNet().train()
    out = model(_tensors([(np.zeros((8, 1, 5)), np.ones((8, 1), bool))]))
    assert out.shape == (1, 1, 8, 2)


@pytest.mark.parametrize("model_type", MODELS)
def test_every_parameter_gets_a_finite_gradient(model_type, rng) -> None:
    model = build_model(model_type).train()
    scene = _tensors([highway_scene(rng, 7), highway_scene(rng, 5)], egos=[0, 1])
    out = model(scene)
    out[scene.target].square().mean().backward()
    for name, parameter in model.named_parameters():
        assert parameter.grad is not None, name
        assert torch.isfinite(parameter.grad).all(), name
        assert parameter.grad.abs().sum() > 0, name


@pytest.mark.parametrize("model_type", MODELS)
def test_flop_count_matches_torch_counter_outside_the_lstms(model_type, rng) -> None:
    n = 12
    states, valid = highway_scene(rng, n, spread=30.0)
    scene = _tensors([(states, valid)], radius=1e9)
    model = build_model(model_type).eval()
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        model(scene)
    flops = model.flops(n)
    # torch's counter does not see inside aten::lstm; everything else must agree exactly.
    outside = sum(v for k, v in flops.items() if k not in ("encoder", "decoder"))
    assert counter.get_total_flops() == outside
    lstm = model.encoder
    assert (
        flops["encoder"]
        == 2
        * 4
        * lstm.hidden_size
        * (lstm.input_size + lstm.hidden_size)
        * (n if model_type == "cslstm" else n - 1)
        * 8
    )


def test_cslstm_social_tensor_places_neighbours_in_their_cells() -> None:
    model = CSLSTM().eval()
    states = np.zeros((8, 4, 5))
    states[:, 1, :2] = [10.0, 0.0]  # target
    states[:, 2, :2] = [10.0 + 4.572 * 2 + 0.1, 4.0]  # 2 cells ahead, one lane to the left (+y)
    states[:, 3, :2] = [10.0 - 100.0, 0.0]  # outside the grid
    scene = _tensors([(states, np.ones((8, 4), bool))], radius=1e9)
    from scalenet_sim.models.common import gather_histories

    histories = gather_histories(scene, torch.tensor([[False, True, False, False]]))
    encodings = torch.arange(4, dtype=torch.float32)[None, :, None].expand(1, 4, 3) + 1
    grid = model.social_tensor(scene, histories, encodings)[0]  # [C, 13, 3]
    occupied = torch.nonzero(grid[0]).tolist()
    # ego (encoding 1) at -10 m: cell floor(-10/4.572 + 6.5) = 4, same lane (1).
    assert sorted(occupied) == [[4, 1], [8, 2]]
    assert grid[0, 8, 2] == 3 and grid[0, 4, 1] == 1


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match=r"ScaleNetConfig.attention_filters must be one value per"):
        ScaleNetConfig(gcn_features=(8, 8), attention_filters=(4,))
    with pytest.raises(ValueError, match=r"VLSTMConfig.output must be one of"):
        VLSTMConfig(output="velocity")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['hidden'\]"):
        ScaleNetConfig.from_dict({"hidden": 3})
    with pytest.raises(ValueError, match=r"field 'encoder_hidden' must be an integer"):
        VLSTMConfig.from_dict({"encoder_hidden": "big"})
    with pytest.raises(ValueError, match=r"unknown model type 'gru'"):
        build_model("gru")
    assert ScaleNetConfig.from_dict(ScaleNetConfig().to_dict()) == ScaleNetConfig()


@pytest.mark.parametrize(
    "config",
    [
        ScaleNetConfig(output="position"),
        ScaleNetConfig(decoder_input="none", decoder_activation="tanh"),
        ScaleNetConfig(edge_normalization="row_max", batch_norm=False, attention_filters=(2, 2, 2)),
        ScaleNetConfig(encoder_hidden=64, decoder_hidden=32, mlp_hidden=()),
    ],
)
def test_open_choices_of_the_paper_are_configurable(config, rng) -> None:
    out = ScaleNet(config).eval()(_tensors([highway_scene(rng, 5)]))
    assert out.shape == (1, 5, 8, 2) and torch.isfinite(out).all()
