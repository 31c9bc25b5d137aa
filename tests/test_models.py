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
def test_flop_count_matches_torch_counter(model_type, rng) -> None:
    n = 12
    states, valid = highway_scene(rng, n, spread=30.0)
    scene = _tensors([(states, valid)], radius=1e9)
    model = build_model(model_type).eval()
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        model(scene)
    flops = model.flops(n)
    # Under inference the LSTMs run as cell loops of plain products: every FLOP is visible.
    assert counter.get_total_flops() == sum(flops.values())
    lstm = model.encoder
    sequences = n if model_type == "cslstm" else n - 1
    # Input projection at all 8 steps, recursion from the zero state at steps 2..8.
    h, i = lstm.hidden_size, lstm.input_size
    assert flops["encoder"] == 2 * 4 * h * (i * 8 + h * 7) * sequences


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
    with pytest.raises(ValueError, match=r"ScaleNetConfig.edge_features must be one of"):
        ScaleNetConfig(edge_features="distance")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"proximity_scales must be four positive numbers"):
        ScaleNetConfig(proximity_scales=(20.0, 4.0, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"proximity_scales must be four positive numbers"):
        ScaleNetConfig(proximity_scales=(20.0, 4.0, 5.0))  # type: ignore[arg-type]
    near = ScaleNetConfig(edge_features="proximity")
    assert ScaleNetConfig.from_dict(near.to_dict()) == near
    # checkpoints written before the edge options read as the paper's edges; others stay required
    older = ScaleNetConfig().to_dict()
    del older["edge_features"], older["proximity_scales"]
    assert ScaleNetConfig.from_dict(older, complete=True).edge_features == "difference"
    del older["gcn_features"]
    with pytest.raises(ValueError, match=r"missing field\(s\) \['gcn_features'\]"):
        ScaleNetConfig.from_dict(older, complete=True)


@pytest.mark.parametrize(
    "config",
    [
        ScaleNetConfig(output="position"),
        ScaleNetConfig(decoder_input="none", decoder_activation="tanh"),
        ScaleNetConfig(edge_normalization="row_max", batch_norm=False, attention_filters=(2, 2, 2)),
        ScaleNetConfig(encoder_hidden=64, decoder_hidden=32, mlp_hidden=()),
        ScaleNetConfig(edge_features="proximity", proximity_scales=(10.0, 2.0, 3.0, 0.5)),
        ScaleNetConfig(edge_features="signed"),
        ScaleNetConfig(node_velocity_change=True),
        ScaleNetConfig(neighbourhood="lanes", gcn_features=(16,), attention_filters=(4,)),
        ScaleNetConfig(channel_aggregation="separate", edge_features="signed"),
    ],
)
def test_open_choices_of_the_paper_are_configurable(config, rng) -> None:
    out = ScaleNet(config).eval()(_tensors([highway_scene(rng, 5)]))
    assert out.shape == (1, 5, 8, 2) and torch.isfinite(out).all()


def test_own_frame_inputs_by_hand_with_a_turning_ego() -> None:
    """The encoder input frame: last-step ego frame, translated to the vehicle's first position."""
    from scalenet_sim.models.common import gather_histories

    states = np.zeros((3, 2, 5))
    # Ego: at the origin heading 0, then at (0, 0) heading π/2 at the last step.
    states[:, 0, 4] = [0.0, 0.0, np.pi / 2]
    # Vehicle 1 in the world: (10, 0) -> (10, 5) -> (10, 10), moving +y at 10 m/s.
    states[:, 1, :2] = [[10.0, 0.0], [10.0, 5.0], [10.0, 10.0]]
    states[:, 1, 3] = 10.0
    states[:, 1, 4] = np.pi / 2
    scene = _tensors([(states, np.ones((3, 2), bool))], radius=1e9)
    histories = gather_histories(scene, scene.target)
    # Last-step ego frame: world (x, y) -> (y, -x); vehicle 1 at (0, -10), (5, -10), (10, -10).
    torch.testing.assert_close(histories.origin[0], torch.tensor([0.0, -10.0]))
    expected = torch.tensor(
        [[0.0, 0.0, 10.0, 0.0, 0.0], [5.0, 0.0, 10.0, 0.0, 0.0], [10.0, 0.0, 10.0, 0.0, 0.0]]
    )
    torch.testing.assert_close(histories.own[0], expected, atol=1e-5, rtol=0)
    # Nodes (eq. 1) instead use each step's own ego frame: at t = 0 vehicle 1 is at (10, 0).
    torch.testing.assert_close(scene.nodes[0, 0, 1, :2], torch.tensor([10.0, 0.0]))


@pytest.mark.parametrize("model_type", MODELS)
def test_encoders_run_over_exactly_the_valid_steps(model_type, rng) -> None:
    from torch.nn.utils.rnn import PackedSequence

    states, valid = highway_scene(rng, 4, spread=10.0)
    valid[:5, 2] = False  # 3 steps
    valid[:2, 3] = False  # 6 steps
    model = build_model(model_type).eval()
    lengths: list[list[int]] = []

    def record(module, inputs, output) -> None:
        packed = inputs[0]
        assert isinstance(packed, PackedSequence)
        counts = packed.batch_sizes.tolist()  # sequences still running at each step
        per_sequence = [sum(1 for c in counts if c > i) for i in range(counts[0])]
        lengths.append(sorted(per_sequence))

    model.encoder.register_forward_hook(record)
    model(_tensors([(states, valid)], radius=1e9))
    # Targets 1, 2, 3 (CS-LSTM also encodes the ego, a full-length neighbour).
    expected = [3, 6, 8, 8] if model_type == "cslstm" else [3, 6, 8]
    assert lengths == [expected]


def test_eq6_eq8_with_numbers_worked_by_hand() -> None:
    """N = 2, f_att = 1, W_att = e_1 (only the x channel), W_gcn = 1, one feature."""
    from scalenet_sim.models.egcn import EGCN

    layer = EGCN(1, 1, 1, guard=0.0).double()
    with torch.no_grad():
        layer.w_att.copy_(torch.tensor([[1.0], [0.0], [0.0], [0.0]]))
        layer.w_gcn.fill_(1.0)
    e_hat = torch.zeros(2, 2, 4, dtype=torch.float64)
    e_hat[0, 0] = torch.tensor([1.0, 1.0, 1.0, 1.0])  # ego row: its own unit diagonal
    e_hat[1, 0] = torch.tensor([0.5, 0.5, 0.5, 0.5])
    e_hat[1, 1] = torch.tensor([0.5, 0.5, 0.5, 0.5])
    # Eq. 6 with only channel x: A_ij = Σ_l Ê[l,i,x] Ê[l,j,x]
    #   A_00 = 1·1 + 0.5·0.5 = 1.25, A_01 = 1·0 + 0.5·0.5 = 0.25, A_11 = 0 + 0.25 = 0.25.
    from scalenet_sim.models.egcn import edge_attention

    a = edge_attention(e_hat, layer.w_att)
    torch.testing.assert_close(a, torch.tensor([[1.25, 0.25], [0.25, 0.25]], dtype=torch.float64))
    # Eq. 7: Ã row 0 = [1.25, 0.25] / 1.5, row 1 = [0.5, 0.5].
    # Σ_k A_adj = Ã ⊙ Σ_k Ê: row 0 = [5/6 · 4, 0], row 1 = [0.5 · 2, 0.5 · 2] = [1, 1].
    # Eq. 8 with H = [[2], [3]]: tanh([10/3 · 2, 1·2 + 1·3]) = tanh([20/3, 5]).
    h = torch.tensor([[2.0], [3.0]], dtype=torch.float64)
    out = layer(h, e_hat, torch.ones(2, dtype=torch.bool))
    torch.testing.assert_close(
        out[:, 0], torch.tanh(torch.tensor([20 / 3, 5.0], dtype=torch.float64))
    )


# ---------------------------------------------------------------- the inference fast path
# The implementation before the fast path (nn.LSTM with packing, the decoder fed its repeated
# input, eq. 6 in the stacked Gram layout, eq. 7 normalised before the product), kept here as
# the reference that the shipped checkpoints were trained and measured with.


def _reference_attention(edges_norm, w_atts):
    n, lead, layers = edges_norm.shape[-2], edges_norm.shape[:-3], len(w_atts)
    p = edges_norm.transpose(-3, -2).reshape(*lead, n, n * 4)
    grams = torch.cat([w @ w.transpose(0, 1) for w in w_atts], dim=1)
    rows = (p.reshape(-1, 4) @ grams).view(*lead, n, n, layers, 4)
    rows = rows.movedim(-2, -4).reshape(*lead, layers * n, n * 4)
    return (rows @ p.transpose(-1, -2)).view(*lead, layers, n, n).movedim(-3, 0)


def _reference_interaction(model: ScaleNet, scene) -> torch.Tensor:
    from scalenet_sim.graph import normalize_edges
    from scalenet_sim.models.common import scale_states
    from scalenet_sim.models.egcn import normalize_attention

    b, t, n, _ = scene.nodes.shape
    valid = scene.valid.reshape(b * t, n)
    edges = normalize_edges(scene.edges.reshape(b * t, n, n, 4), valid)
    hidden = scale_states(scene.nodes.reshape(b * t, n, 5), model.config)
    attention = _reference_attention(edges, [layer.w_att for layer in model.egcn])
    channel_sum = edges.sum(dim=-1)
    for layer, logits in zip(model.egcn, attention, strict=True):
        adjacency = normalize_attention(logits, valid, layer.guard) * channel_sum
        hidden = torch.tanh(adjacency @ (hidden @ layer.w_gcn)) * valid[..., None]
    normed = torch.zeros_like(hidden)
    normed[valid] = model.norm(hidden[valid])
    return normed.reshape(b, t, n, -1)


def _reference_forward(model: ScaleNet, scene) -> torch.Tensor:
    from torch.nn.utils.rnn import pack_padded_sequence

    from scalenet_sim.models.common import constant_velocity, gather_histories, scale_states

    config = model.config
    hist = gather_histories(scene, scene.target)
    features = _reference_interaction(model, scene)[hist.batch, :, hist.vehicle]
    steps_t = features.shape[1]
    in_run = torch.arange(steps_t)[None, :] >= (steps_t - hist.lengths)[:, None]
    inputs = torch.cat((scale_states(hist.own, config), features * in_run[..., None]), dim=-1)
    if bool((hist.lengths == steps_t).all()):
        _, (h, c) = model.encoder(inputs)
    else:
        offset = (steps_t - hist.lengths)[:, None] + torch.arange(steps_t)[None, :]
        index = offset.clamp(max=steps_t - 1)[..., None].expand(-1, -1, inputs.shape[-1])
        aligned = torch.gather(inputs, 1, index)
        packed = pack_padded_sequence(aligned, hist.lengths, batch_first=True, enforce_sorted=False)
        _, (h, c) = model.encoder(packed)
    dec_in = h[0][:, None, :].expand(-1, config.future_steps, -1)
    out, _ = model.decoder(dec_in, (h, c))
    raw = model.mlp(model.decoder_activation(out)) / config.position_scale
    positions = constant_velocity(hist.last, config.future_steps, config.dt) + raw
    future = scene.states_last.new_zeros(*scene.target.shape, config.future_steps, 2)
    future[hist.batch, hist.vehicle] = positions
    return future


def _mixed_batch(rng):
    """Three scenes: full histories; vehicles that appeared 1 s and 2.5 s ago; an ego alone."""
    full = highway_scene(rng, 7)
    partial = highway_scene(rng, 5)
    partial[1][:5, 2] = False
    partial[1][:2, 4] = False
    return _tensors([full, partial, highway_scene(rng, 1)], radius=1e9)


def test_shipped_scalenet_matches_the_reference_implementation(rng) -> None:
    from scalenet_sim.predictors import load_predictor

    model = load_predictor("scalenet").model
    for scene in (_mixed_batch(rng), _tensors([highway_scene(rng, 30, spread=45.0)])):
        with torch.no_grad():
            expected = _reference_forward(model, scene)
        with torch.inference_mode():
            got = model(scene)
        torch.testing.assert_close(got, expected, rtol=0, atol=2e-5)  # metres
        with torch.inference_mode():
            torch.testing.assert_close(
                model.interaction(scene), _reference_interaction(model, scene), rtol=0, atol=1e-5
            )


@pytest.mark.parametrize("model_type", MODELS)
def test_inference_cell_loop_equals_the_training_lstm_path(model_type, rng) -> None:
    # Autograd on: nn.LSTM (packed for short histories); off: the cell loop of run_encoder /
    # run_decoder with the decoder's input projected once.
    model = build_model(model_type).eval()
    scene = _mixed_batch(rng)
    with torch.enable_grad():
        expected = model(scene).detach()
    with torch.inference_mode():
        got = model(scene)
    torch.testing.assert_close(got, expected, rtol=0, atol=2e-5)


def test_cell_loop_of_a_decoder_from_zeros_and_without_input(rng) -> None:
    config = VLSTMConfig(decoder_hidden=64, decoder_input="none")
    model = VLSTM(config).eval()
    scene = _mixed_batch(rng)
    with torch.enable_grad():
        expected = model(scene).detach()
    with torch.no_grad():
        got = model(scene)
    torch.testing.assert_close(got, expected, rtol=0, atol=2e-5)


def test_proximity_edges_weigh_the_nearest_vehicles_most_and_keep_eq5s_diagonal() -> None:
    from scalenet_sim.graph import build_scene_graph
    from scalenet_sim.models.scalenet import proximity_edges

    states = np.zeros((8, 4, 5))
    states[..., 0] = np.arange(8)[:, None] * 12.0 + np.array([0.0, 15.0, 30.0, 45.0])
    states[..., 1] = [0.0, 4.0, 0.0, 8.0]
    states[..., 2] = 25.0
    valid = np.ones((8, 4), bool)
    valid[:, 3] = False
    edges = torch.as_tensor(build_scene_graph(states, valid, ego=0).edges)
    near = proximity_edges(edges, (20.0, 4.0, 5.0, 1.0))[-1]
    # vehicle 1 (15 m behind vehicle 2's x... ) sees the ego at |dx| 15 m and vehicle 2 at 15 m:
    assert near[1, 0, 0] == pytest.approx(np.exp(-15.0 / 20.0))
    assert near[2, 0, 0] == pytest.approx(np.exp(-30.0 / 20.0))  # farther: weighs less
    assert near[2, 1, 1] == pytest.approx(np.exp(-4.0 / 4.0))  # one lane apart laterally
    assert near[1, 2, 2] == pytest.approx(1.0)  # same speed: closing speed 0 weighs most
    for i in (1, 2):  # eq. 5: the diagonal is the row's sum over the others
        others = [j for j in range(4) if j != i]
        assert torch.allclose(near[i, i], near[i, others].sum(dim=0))
    assert torch.equal(near[0], torch.tensor([[1.0] * 4, [0.0] * 4, [0.0] * 4, [0.0] * 4]))
    assert near[:3, 3].abs().sum() == 0 and near[3, :3].abs().sum() == 0  # invalid: no edges


def test_proximity_edges_change_what_scalenet_predicts_with_the_same_weights(rng) -> None:
    scene = _tensors([highway_scene(rng, 5)])
    paper = ScaleNet().eval()
    near = ScaleNet(ScaleNetConfig(edge_features="proximity")).eval()
    near.load_state_dict(paper.state_dict())
    a, b = paper(scene), near(scene)
    assert torch.isfinite(b).all() and not torch.allclose(a, b)


def test_signed_edges_are_the_papers_with_the_sign_of_the_difference_by_hand(rng) -> None:
    from scalenet_sim.graph import normalize_edges
    from scalenet_sim.models.scalenet import _receiver_rows, signed_rows

    scene = _tensors([highway_scene(rng, 6)])
    nodes, edges, valid = scene.nodes[0, -1], scene.edges[0, -1], scene.valid[0, -1]
    got = signed_rows(_receiver_rows(edges[None], valid[None], "row_sum"), nodes[None])[0]
    normed = normalize_edges(edges, valid)  # Ê[l, i, k]: from i to receiver l
    n = len(nodes)
    for i in range(n):
        for r in range(n):  # r: the receiver
            for k in range(4):
                sign = -1.0 if i != r and nodes[i, k] < nodes[r, k] else 1.0
                assert got[i, r, k] == pytest.approx(sign * float(normed[r, i, k]), abs=1e-6)
    # a receiver's absolute weights per channel still sum to 1, half of it its own (eq. 5)
    receiver = int(torch.nonzero(valid & (torch.arange(n) != int(scene.ego[0])))[0])
    torch.testing.assert_close(got[:, receiver].abs().sum(0), torch.ones(4))
    torch.testing.assert_close(got[receiver, receiver], torch.full((4,), 0.5))


def test_signed_edges_tell_a_leader_from_a_follower_where_the_papers_cannot() -> None:
    from scalenet_sim.models.scalenet import _receiver_rows, signed_rows

    def scene(other_dx: float) -> object:  # the ego, a target 30 m ahead, a car at target + dx
        states = np.zeros((8, 3, 5))
        states[..., 0] = np.arange(8)[:, None] * 12.5 + np.array([0.0, 30.0, 30.0 + other_dx])
        states[..., 1] = [0.0, 4.0, 4.0]
        states[..., 2] = 25.0
        return _tensors([(states, np.ones((8, 3), bool))])

    ahead, behind = scene(12.0), scene(-12.0)
    # the weight from the car to the target (vehicle 1), every step, channel x
    cases = (("ahead", ahead), ("behind", behind))
    rows = {k: _receiver_rows(s.edges[0], s.valid[0], "row_sum") for k, s in cases}
    paper = {k: rows[k][:, 2, 1, 0] for k, _ in cases}
    signed = {k: signed_rows(rows[k], s.nodes[0])[:, 2, 1, 0] for k, s in cases}
    assert torch.equal(paper["ahead"], paper["behind"])  # |Δx| alike: the edges cannot tell
    assert (signed["ahead"] > 0).all() and torch.equal(signed["behind"], -signed["ahead"])
    torch.manual_seed(0)
    model = ScaleNet().eval()
    signed_model = ScaleNet(ScaleNetConfig(edge_features="signed")).eval()
    signed_model.load_state_dict(model.state_dict())
    assert not torch.allclose(signed_model.interaction(ahead), model.interaction(ahead))


def test_node_velocity_change_feeds_each_vehicles_last_second_to_the_first_layer(rng) -> None:
    from scalenet_sim.models.scalenet import velocity_change

    states, valid = highway_scene(rng, 5)
    states = states.copy()
    states[:, 2, 2] -= 0.8 * np.arange(len(states))  # vehicle 2 brakes at 1.6 m/s²
    scene = _tensors([(states, valid), highway_scene(rng, 3)])
    assert scene.nodes[0, :, 2, 2].diff().abs().min() > 0.5
    valid = scene.valid.clone()
    valid[0, 4, 1] = False  # vehicle 1 of scene 0 unseen at step 4
    change = velocity_change(scene.nodes, valid)
    assert change.shape == (*scene.nodes.shape[:3], 2)
    for b, t, i in ((0, 7, 2), (1, 3, 1), (0, 5, 0)):
        expected = scene.nodes[b, t, i, 2:4] - scene.nodes[b, t - 2, i, 2:4]
        torch.testing.assert_close(change[b, t, i], expected * valid[b, t, i] * valid[b, t - 2, i])
    assert not change[:, :2].any()  # nothing to compare with in the first second
    assert not change[0, 6, 1].any() and not change[0, 4, 1].any()  # unseen at step 4
    model = ScaleNet(ScaleNetConfig(node_velocity_change=True)).eval()
    first = model.egcn_layers(scene)[0]
    assert first.shape[-1] == 7
    b, t, n, _ = scene.nodes.shape
    torch.testing.assert_close(
        first.reshape(b, t, n, 7)[..., 5:], velocity_change(scene.nodes, scene.valid) * 0.1
    )
    # the feature reaches the prediction: the same weights without it predict otherwise
    plain = ScaleNet(ScaleNetConfig(node_velocity_change=True)).eval()
    plain.load_state_dict(model.state_dict())
    with torch.no_grad():
        assert plain.egcn[0].w_gcn.shape == (7, 32)
        plain.egcn[0].w_gcn[5:] = 0.0  # the two new rows of W_gcn read the velocity change
        assert not torch.allclose(plain(scene), model(scene))


def _lane_scene(xs, ys, steps=8):
    """Vehicles at 25 m/s, lateral offsets ``ys``; the first is the ego (a graph of all of them)."""
    states = np.zeros((steps, len(xs), 5))
    states[..., 0] = np.arange(steps)[:, None] * 12.5 + np.array(xs, float)
    states[..., 1] = ys
    states[..., 2] = 25.0 + np.arange(len(xs)) * 0.5  # distinct speeds: every vx channel nonzero
    return states, np.ones((steps, len(xs)), bool)


def test_lane_neighbours_are_the_nearest_ahead_and_behind_in_own_and_adjacent_lanes() -> None:
    from scalenet_sim.models.scalenet import lane_neighbour_edges, lane_neighbours

    # 0 the ego (lane 0); lane 1 (y 4): 1 at x 20, 2 at 40, 3 at −10; lane 2: 4 at 30;
    # lane 0: 5 at 15, 7 at 25; 6 at 60 is outside the 50 m radius
    xs, ys = [0, 20, 40, -10, 30, 15, 60, 25], [0, 4, 4, 4, 8, 0, 0, 0.3]
    scene = _tensors([_lane_scene(xs, ys)])
    nodes, edges, valid = scene.nodes[0, -1], scene.edges[0, -1], scene.valid[0, -1]
    keep = lane_neighbours(nodes, edges)
    got = {i: [j for j in range(len(xs)) if keep[i, j]] for i in range(len(xs))}
    assert got == {
        0: [],  # the ego: nothing is predicted for it, its row of E is empty
        1: [2, 3, 4, 5, 7],  # own lane 2 ahead, 3 behind; lane 2 ahead 4; lane 0 7 ahead, 5 behind
        2: [1, 4, 7],  # nothing ahead anywhere; behind: 1, 4, and 7 (25 m, nearer than 15 m's 5)
        3: [0, 1, 4],  # everything is ahead: 1 in its lane, 4 one lane left, 0 one lane right
        4: [1, 2],  # lane 1 behind 1, ahead 2; lane 3 empty
        5: [0, 1, 3, 7],  # own lane ahead 7, behind 0; lane 1 ahead 1, behind 3
        6: [],  # outside the radius: not in the graph
        7: [1, 2, 5],  # own lane behind 5 (nothing ahead in range); lane 1 ahead 2, behind 1
    }
    out = lane_neighbour_edges(edges, nodes, valid)
    off = ~torch.eye(len(xs), dtype=torch.bool)
    torch.testing.assert_close(out[off], (edges * keep[..., None])[off])
    for i in (1, 2, 3, 4, 5, 7):  # eq. 5 over the kept pairs (1 where a channel's sum is 0: vy)
        row = out[i, got[i]].sum(dim=0)
        torch.testing.assert_close(out[i, i], torch.where(row != 0, row, 1.0))
        assert row[0] > 0 and row[3] == 0
    assert torch.equal(out[0], edges[0]) and not out[6].any()
    # a car exactly alongside counts as behind (x_j ≤ x_i): the nearest there, hiding the ego
    side = _tensors([_lane_scene([0, 20, 20], [0, 0, 4])])
    keep = lane_neighbours(side.nodes[0, -1], side.edges[0, -1])
    assert keep[1].tolist() == [True, False, True] and keep[2].tolist() == [False, True, False]


def test_lanes_neighbourhood_changes_predictions_only_where_it_drops_pairs() -> None:
    torch.manual_seed(0)
    paper = ScaleNet().eval()
    lanes = ScaleNet(ScaleNetConfig(neighbourhood="lanes")).eval()
    lanes.load_state_dict(paper.state_dict())
    # ego, a car ahead one lane left, a car ahead in the ego's lane: every pair is a neighbour
    small = _tensors([_lane_scene([0, 20, 30], [0, 4, 0])])
    torch.testing.assert_close(lanes(small), paper(small), rtol=0, atol=0)
    # add a car two lanes away from the ego's lane: the ego-lane car no longer sees it
    wide = _tensors([_lane_scene([0, 20, 30, 10], [0, 4, 0, 8])])
    assert not torch.allclose(lanes(wide)[0, 2], paper(wide)[0, 2])
    cfg = ScaleNetConfig(neighbourhood="lanes")
    assert ScaleNetConfig.from_dict(cfg.to_dict()) == cfg
    older = ScaleNetConfig().to_dict()
    del older["neighbourhood"]  # checkpoints written before the option: the paper's graph
    assert ScaleNetConfig.from_dict(older, complete=True).neighbourhood == "all"
    with pytest.raises(ValueError, match=r"ScaleNetConfig.neighbourhood must be one of"):
        ScaleNetConfig(neighbourhood="lane")  # type: ignore[arg-type]


def test_separate_channels_with_equal_blocks_predict_as_the_papers_sum(rng) -> None:
    scene = _tensors([highway_scene(rng, 6), highway_scene(rng, 4)])
    torch.manual_seed(1)
    paper = ScaleNet().eval()
    separate = ScaleNet(ScaleNetConfig(channel_aggregation="separate")).eval()
    state = paper.state_dict()
    for key, value in list(state.items()):
        if key.endswith("w_gcn"):
            state[key] = value.repeat(1, 4)  # W_gcn^k = W_gcn for every channel k
    separate.load_state_dict(state)
    torch.testing.assert_close(separate(scene), paper(scene), rtol=1e-5, atol=1e-5)
    # distinct blocks: the channels now reach the embedding separately
    with torch.no_grad():
        separate.egcn[0].w_gcn[:, :32].mul_(-1.0)
    assert not torch.allclose(separate.interaction(scene), paper.interaction(scene), atol=1e-4)
    older = ScaleNetConfig().to_dict()
    del older["channel_aggregation"]
    assert ScaleNetConfig.from_dict(older, complete=True).channel_aggregation == "sum"
    with pytest.raises(ValueError, match=r"ScaleNetConfig.channel_aggregation must be one of"):
        ScaleNetConfig(channel_aggregation="concat")  # type: ignore[arg-type]


def test_lane_slots_by_hand_and_the_slot_diagnostic_model() -> None:
    from scalenet_sim.models.scalenet import SLOT_FEATURES, lane_slots, slot_features

    xs, ys = [0, 20, 40, -10, 30, 15, 60, 25], [0, 4, 4, 4, 8, 0, 0, 0.3]
    scene = _tensors([_lane_scene(xs, ys)])
    nodes, edges = scene.nodes[0, -1], scene.edges[0, -1]
    index, found = lane_slots(nodes, edges)
    # receiver 1 (lane at y 4): own lane ahead 2, behind 3; +y lane ahead 4, behind nobody;
    # −y lane (the ego's) ahead 7 (25 m), behind 5 (15 m, nearer than the ego)
    assert found[1].tolist() == [True, True, True, False, True, True]
    assert [int(index[1, s]) for s in (0, 1, 2, 4, 5)] == [2, 3, 4, 7, 5]
    assert not found[0].any() and not found[6].any()  # the ego; outside the radius
    config = ScaleNetConfig(interaction="lane_slots")
    features = slot_features(nodes, edges, config).view(len(xs), 6, 5)
    scale = torch.tensor([config.position_scale] * 2 + [config.velocity_scale] * 2)
    for s, j in ((0, 2), (1, 3), (2, 4), (4, 7), (5, 5)):
        assert features[1, s, 0] == 1.0
        torch.testing.assert_close(features[1, s, 1:], (nodes[j, :4] - nodes[1, :4]) * scale)
    assert not features[1, 3].any() and not features[0].any()
    # the diagnostic model: no EGCN, the 30 slot features join the encoder's input
    model = ScaleNet(config).eval()
    assert len(model.egcn) == 0 and model.norm is None
    assert model.encoder.input_size == 5 + SLOT_FEATURES
    interaction = model.interaction(scene)
    assert interaction.shape == (1, 8, len(xs), SLOT_FEATURES)
    expected = features.flatten(-2) * scene.valid[0, -1, :, None]
    torch.testing.assert_close(interaction[0, -1], expected)
    out = model(scene)
    assert out.shape == (1, len(xs), 8, 2) and torch.isfinite(out).all()
    # the neighbours reach the prediction: move the leader of vehicle 1, its prediction changes
    moved = _lane_scene(xs, ys)
    moved[0][:, 2, 2] -= 3.0  # vehicle 2 drives 3 m/s slower
    assert not torch.allclose(model(_tensors([moved]))[0, 1], out[0, 1])


def test_lane_slot_relations_by_hand_and_equal_blocks_are_the_lanes_graph() -> None:
    from scalenet_sim.models.scalenet import RELATIONS, lane_slots, relation_masks

    xs, ys = [0, 20, 40, -10, 30, 15, 60, 25], [0, 4, 4, 4, 8, 0, 0, 0.3]
    scene = _tensors([_lane_scene(xs, ys), _lane_scene([0, 20, 30, 10], [0, 4, 0, 8])])
    nodes, edges, valid = scene.nodes[0, -1], scene.edges[0, -1], scene.valid[0, -1]
    masks = relation_masks(*lane_slots(nodes, edges), valid)
    assert masks.shape == (len(xs), RELATIONS, len(xs))
    ones = {(r, j) for r in range(RELATIONS) for j in range(len(xs)) if masks[1, r, j]}
    assert ones == {(0, 2), (1, 3), (2, 4), (4, 7), (5, 5), (6, 1)}  # slot 3 (+y behind) empty
    assert masks[0].tolist() == [[0.0] * len(xs)] * 6 + [[1.0] + [0.0] * (len(xs) - 1)]
    assert not masks[6].any()  # outside the radius
    torch.manual_seed(2)
    config = ScaleNetConfig(neighbourhood="lanes", relations="lane_slots")
    relational = ScaleNet(config).eval()
    assert relational.egcn[0].w_gcn.shape == (5, RELATIONS * 32)
    lanes = ScaleNet(ScaleNetConfig(neighbourhood="lanes")).eval()
    state = relational.state_dict()
    for key in state:
        if key.endswith("w_gcn"):  # one block for every relation: the lanes graph's layer
            state[key] = state[key][:, :32].repeat(1, RELATIONS)
    lanes.load_state_dict({k: (v[:, :32] if k.endswith("w_gcn") else v) for k, v in state.items()})
    relational.load_state_dict(state)
    torch.testing.assert_close(relational(scene), lanes(scene), rtol=1e-5, atol=1e-5)
    with torch.no_grad():  # the leader's block alone changed: the embeddings change
        relational.egcn[0].w_gcn[:, :32].mul_(-1.0)
    assert not torch.allclose(relational.interaction(scene), lanes.interaction(scene), atol=1e-4)
    assert ScaleNetConfig.from_dict(config.to_dict()) == config
    older = ScaleNetConfig().to_dict()
    del older["relations"]
    assert ScaleNetConfig.from_dict(older, complete=True).relations == "none"
    with pytest.raises(ValueError, match=r"relations must be 'none' unless neighbourhood"):
        ScaleNetConfig(relations="lane_slots")
    with pytest.raises(ValueError, match=r"relative_messages must be a bool, True only with"):
        ScaleNetConfig(relative_messages=True)
    relative = ScaleNetConfig(neighbourhood="lanes", relations="lane_slots", relative_messages=True)
    model = ScaleNet(relative).eval()
    assert model.egcn[0].relative and torch.isfinite(model(scene)).all()
    with pytest.raises(ValueError, match=r"relation_attention must be a bool, False only with"):
        ScaleNetConfig(relation_attention=False)
    unit = ScaleNet(
        ScaleNetConfig(
            neighbourhood="lanes",
            relations="lane_slots",
            relative_messages=True,
            relation_attention=False,
        )
    ).eval()
    assert all(layer.w_att is None for layer in unit.egcn)
    assert torch.isfinite(unit(scene)).all()
    # unit weights: receiver 1's first layer reads its six slots' state differences linearly
    first = unit.egcn[0]
    h0 = unit.egcn_layers(scene)[0][7]  # scene 0, last step
    w = first.w_gcn.detach()
    total = h0[1] @ w[:, 6 * 32 :]  # the self relation
    for r, j in ((0, 2), (1, 3), (2, 4), (4, 7), (5, 5)):
        total = total + (h0[j] - h0[1]) @ w[:, r * 32 : (r + 1) * 32]
    torch.testing.assert_close(unit.egcn_layers(scene)[1][7, 1], torch.tanh(total))
    with pytest.raises(ValueError, match=r"relations must be 'none' unless neighbourhood"):
        ScaleNetConfig(
            relations="lane_slots", neighbourhood="lanes", channel_aggregation="separate"
        )
