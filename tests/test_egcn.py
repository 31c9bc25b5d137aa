"""EGCN, eqs. 6–8: small cases computed by hand (explicit loops), the guard, masks, FLOPs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from scalenet_sim.models.egcn import (
    EGCN,
    edge_attention,
    normalize_attention,
    stacked_edge_attention,
)


def _edges(rng: np.random.Generator, n: int) -> np.ndarray:
    e = rng.uniform(0.0, 1.0, (n, n, 4))
    return e / e.sum(axis=1, keepdims=True)


def _eq6_by_loops(e_hat: np.ndarray, w: np.ndarray) -> np.ndarray:
    """A = Σ_l Ê_l W Wᵀ Ê_lᵀ written as the paper writes it: a loop over l, then over i, j."""
    n = e_hat.shape[0]
    a = np.zeros((n, n))
    for row in range(n):
        e_l = e_hat[row]  # Ê_l, N × 4
        for i in range(n):
            for j in range(n):
                a[i, j] += e_l[i] @ w @ w.T @ e_l[j]
    return a


@pytest.mark.parametrize("f_att", [1, 3, 4, 5, 8])
def test_eq6_one_matrix_product_equals_the_sum_over_l(f_att: int) -> None:
    rng = np.random.default_rng(f_att)
    e_hat = _edges(rng, 4)
    w = rng.normal(size=(4, f_att))
    got = edge_attention(torch.from_numpy(e_hat), torch.from_numpy(w)).numpy()
    np.testing.assert_allclose(got, _eq6_by_loops(e_hat, w), rtol=1e-10, atol=1e-12)


def test_eq6_batched_over_leading_axes() -> None:
    rng = np.random.default_rng(0)
    e_hat = np.stack([_edges(rng, 3) for _ in range(6)]).reshape(2, 3, 3, 3, 4)
    w = rng.normal(size=(4, 6))
    got = edge_attention(torch.from_numpy(e_hat), torch.from_numpy(w)).numpy()
    for index in np.ndindex(2, 3):
        np.testing.assert_allclose(got[index], _eq6_by_loops(e_hat[index], w), rtol=1e-10)


def test_eq7_row_normalisation_by_hand() -> None:
    a = torch.tensor([[1.0, 3.0, 4.0], [2.0, -1.0, 1.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    valid = torch.tensor([True, True, False])
    got = normalize_attention(a, valid, guard=0.0).numpy()
    np.testing.assert_allclose(got[0], [1 / 8, 3 / 8, 4 / 8])
    np.testing.assert_allclose(got[1], [1.0, -0.5, 0.5])
    np.testing.assert_array_equal(got[2], 0.0)  # invalid row


def test_eq7_guard_keeps_vanishing_row_sums_finite() -> None:
    # Row 0 sums to exactly 0, row 1 to 1e-12: both would explode without the guard.
    a = torch.tensor([[1.0, -1.0, 0.0], [0.5, -0.5, 1e-12], [1.0, 1.0, 2.0]], dtype=torch.float64)
    got = normalize_attention(a, torch.ones(3, dtype=torch.bool), guard=1e-2)
    assert torch.isfinite(got).all()
    # |Ã| ≤ 1 / guard near a cancellation, and eq. 7 is exact on the healthy row.
    assert got[:2].abs().max() <= 1 / 1e-2 + 1e-9
    np.testing.assert_allclose(got[2].numpy(), [0.25, 0.25, 0.5])
    # The sign of the denominator is kept.
    b = torch.tensor([[1.0, -1.0 - 1e-9]], dtype=torch.float64)
    assert normalize_attention(b, torch.ones(1, dtype=torch.bool))[0, 0] < 0


def test_eq7_no_nan_for_adversarial_weights() -> None:
    rng = np.random.default_rng(3)
    layer = EGCN(5, 8, 4).double()
    for _ in range(50):
        with torch.no_grad():
            layer.w_att.copy_(torch.from_numpy(rng.normal(size=(4, 4)) * 10))
        e_hat = torch.from_numpy(_edges(rng, 6))
        valid = torch.from_numpy(rng.random(6) < 0.7)
        out = layer(torch.from_numpy(rng.normal(size=(6, 5))), e_hat * valid[:, None, None], valid)
        assert torch.isfinite(out).all()


def test_eq8_layer_by_hand() -> None:
    rng = np.random.default_rng(7)
    n, f_in, f_out, f_att = 4, 5, 3, 2
    e_hat = _edges(rng, n)
    h = rng.normal(size=(n, f_in))
    layer = EGCN(f_in, f_out, f_att).double()
    w_gcn = layer.w_gcn.detach().numpy()
    w_att = layer.w_att.detach().numpy()
    # Eq. 6, eq. 7 (no cancellation here: all entries of A are positive with W_att ≥ 0).
    a = _eq6_by_loops(e_hat, w_att)
    a_tilde = a / a.sum(axis=1, keepdims=True)
    # A_adj = Ê ⊙ Ã, then eq. 8: tanh(Σ_k A_adj[:, :, k] H W).
    a_adj = e_hat * a_tilde[:, :, None]
    expected = np.tanh(sum(a_adj[:, :, k] @ h @ w_gcn for k in range(4)))
    got = layer(torch.from_numpy(h), torch.from_numpy(e_hat), torch.ones(n, dtype=torch.bool))
    np.testing.assert_allclose(got.detach().numpy(), expected, rtol=1e-10)


def test_masks_zero_invalid_rows_and_padding_changes_nothing() -> None:
    rng = np.random.default_rng(11)
    layer = EGCN(5, 6, 3).double()
    e_hat = torch.from_numpy(_edges(rng, 3))
    h = torch.from_numpy(rng.normal(size=(3, 5)))
    ones = torch.ones(3, dtype=torch.bool)
    base = layer(h, e_hat, ones)
    # Two padded slots with zero edges and garbage features.
    e_pad = torch.zeros(5, 5, 4, dtype=torch.float64)
    e_pad[:3, :3] = e_hat
    h_pad = torch.cat((h, torch.full((2, 5), 1e3, dtype=torch.float64)))
    valid = torch.tensor([True, True, True, False, False])
    padded = layer(h_pad, e_pad, valid)
    np.testing.assert_allclose(padded[:3].detach().numpy(), base.detach().numpy(), rtol=1e-12)
    np.testing.assert_array_equal(padded[3:].detach().numpy(), 0.0)


@pytest.mark.parametrize("separate", [False, True])
@pytest.mark.parametrize(("f_in", "f_out", "f_att"), [(5, 32, 8), (32, 16, 4), (16, 16, 2)])
def test_flop_count_matches_torch_counter(f_in: int, f_out: int, f_att: int, separate) -> None:
    n = 9
    layer = EGCN(f_in, f_out, f_att, separate_channels=separate)
    e_hat = torch.rand(n, n, 4)
    with FlopCounterMode(display=False) as counter:
        layer(torch.rand(n, f_in), e_hat, torch.ones(n, dtype=torch.bool))
    assert counter.get_total_flops() == layer.flops(n)


def test_stacked_attention_of_several_layers_equals_each_layer() -> None:
    rng = np.random.default_rng(5)
    e_hat = torch.from_numpy(np.stack([_edges(rng, 5) for _ in range(3)]))  # 3 graphs
    weights = [torch.from_numpy(rng.normal(size=(4, f))) for f in (2, 4, 7)]
    stacked = stacked_edge_attention(e_hat, weights)
    assert stacked.shape == (3, 3, 5, 5)
    for layer, w in enumerate(weights):
        for g in range(3):
            np.testing.assert_allclose(
                stacked[layer, g].numpy(), _eq6_by_loops(e_hat[g].numpy(), w.numpy()), rtol=1e-10
            )


def test_eq7_guard_in_float32_with_cancelling_attention() -> None:
    # W_att columns of opposite sign make A's rows cancel: A = Q Qᵀ with Q = Ê_l (w) summed.
    rng = np.random.default_rng(9)
    layer = EGCN(5, 4, 2)
    worst = 0.0
    for _ in range(200):
        with torch.no_grad():
            layer.w_att.copy_(torch.from_numpy(rng.normal(size=(4, 2)).astype(np.float32)) * 30)
        n = int(rng.integers(2, 7))
        e_hat = torch.from_numpy(_edges(rng, n).astype(np.float32))
        with torch.no_grad():
            attention = edge_attention(e_hat, layer.w_att)
            row = attention.sum(-1).abs() / attention.abs().sum(-1)
            worst = max(worst, 1.0 - float(row.min()))
            out = layer(torch.randn(n, 5), e_hat, torch.ones(n, dtype=torch.bool))
        assert torch.isfinite(out).all()
    # The draws did reach rows whose sum nearly cancels (|Σ A| < 1 % of Σ |A|).
    assert worst > 0.99


def test_eq8_with_one_weight_matrix_per_channel_by_hand() -> None:
    rng = np.random.default_rng(13)
    n, f_in, f_out, f_att = 5, 4, 3, 2
    e_hat = _edges(rng, n)
    h = rng.normal(size=(n, f_in))
    layer = EGCN(f_in, f_out, f_att, separate_channels=True).double()
    assert layer.w_gcn.shape == (f_in, 4 * f_out)
    w_gcn = layer.w_gcn.detach().numpy()
    a = _eq6_by_loops(e_hat, layer.w_att.detach().numpy())
    a_adj = e_hat * (a / a.sum(axis=1, keepdims=True))[:, :, None]
    blocks = [w_gcn[:, k * f_out : (k + 1) * f_out] for k in range(4)]
    expected = np.tanh(sum(a_adj[:, :, k] @ h @ blocks[k] for k in range(4)))
    ones = torch.ones(n, dtype=torch.bool)
    got = layer(torch.from_numpy(h), torch.from_numpy(e_hat), ones)
    np.testing.assert_allclose(got.detach().numpy(), expected, rtol=1e-10)
    # four equal blocks: the paper's layer with that block as W_gcn
    paper = EGCN(f_in, f_out, f_att).double()
    with torch.no_grad():
        paper.w_att.copy_(layer.w_att)
        paper.w_gcn.copy_(torch.from_numpy(blocks[1]))
        layer.w_gcn.copy_(torch.from_numpy(np.tile(blocks[1], (1, 4))))
    np.testing.assert_allclose(
        layer(torch.from_numpy(h), torch.from_numpy(e_hat), ones).detach().numpy(),
        paper(torch.from_numpy(h), torch.from_numpy(e_hat), ones).detach().numpy(),
        rtol=1e-12,
    )
    # masks as the paper's layer does: an invalid vehicle's row is 0
    valid = torch.tensor([True, True, False, True, True])
    masked = layer(torch.from_numpy(h), torch.from_numpy(e_hat) * valid[:, None, None], valid)
    assert not masked[2].any() and torch.isfinite(masked).all()


def test_relation_blocks_by_hand_their_flops_and_the_missing_adjacency() -> None:
    rng = np.random.default_rng(17)
    n, f_in, f_out, relations = 5, 4, 3, 3
    e_hat = torch.from_numpy(_edges(rng, n))
    h = torch.from_numpy(rng.normal(size=(n, f_in)))
    layer = EGCN(f_in, f_out, 2, relations=relations).double()
    assert layer.w_gcn.shape == (f_in, relations * f_out)
    adjacency = torch.from_numpy(rng.uniform(0.0, 1.0, (n, relations, n)))  # R_r[i, j]
    ones = torch.ones(n, dtype=torch.bool)
    got = layer(h, e_hat, ones, columns=adjacency.reshape(n, relations * n))
    a = torch.from_numpy(_eq6_by_loops(e_hat.numpy(), layer.w_att.detach().numpy()))
    w = layer.w_gcn.detach()
    total = sum(
        (a * adjacency[:, r]) @ h @ w[:, r * f_out : (r + 1) * f_out] for r in range(relations)
    )
    expected = torch.tanh(total / a.sum(dim=1, keepdim=True))
    torch.testing.assert_close(got.detach(), expected, rtol=1e-10, atol=1e-12)
    with FlopCounterMode(display=False) as counter:
        layer(h, e_hat, ones, columns=adjacency.reshape(n, relations * n))
    assert counter.get_total_flops() == layer.flops(n)
    with pytest.raises(ValueError, match=r"needs their adjacencies"):
        layer(h, e_hat, ones)
    with pytest.raises(ValueError, match=r"0 with separate_channels"):
        EGCN(f_in, f_out, 2, separate_channels=True, relations=3)


def test_relative_relation_messages_by_hand() -> None:
    rng = np.random.default_rng(19)
    n, f_in, f_out, relations = 4, 3, 2, 3
    e_hat = _edges(rng, n)
    h = rng.normal(size=(n, f_in))
    adjacency = rng.uniform(0.0, 1.0, (n, relations, n))
    layer = EGCN(f_in, f_out, 2, relations=relations, relative=True).double()
    a = _eq6_by_loops(e_hat, layer.w_att.detach().numpy())
    w = layer.w_gcn.detach().numpy()
    expected = np.zeros((n, f_out))
    for i in range(n):
        total = np.zeros(f_out)
        for r in range(relations):
            block = w[:, r * f_out : (r + 1) * f_out]
            for j in range(n):
                # the last relation (the self's) carries H_j, the others H_j − H_i
                message = h[j] if r == relations - 1 else h[j] - h[i]
                total += a[i, j] * adjacency[i, r, j] * message @ block
        expected[i] = np.tanh(total / a[i].sum())
    ones = torch.ones(n, dtype=torch.bool)
    columns = torch.from_numpy(adjacency.reshape(n, relations * n))
    got = layer(torch.from_numpy(h), torch.from_numpy(e_hat), ones, columns=columns)
    np.testing.assert_allclose(got.detach().numpy(), expected, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match=r"relative messages need relations ≥ 2"):
        EGCN(f_in, f_out, 2, relative=True)


def test_relations_without_attention_weigh_each_message_by_its_adjacency() -> None:
    rng = np.random.default_rng(23)
    n, f_in, f_out, relations = 4, 3, 2, 3
    h = torch.from_numpy(rng.normal(size=(n, f_in)))
    masks = torch.from_numpy((rng.random((n, relations, n)) < 0.5).astype(float))
    layer = EGCN(f_in, f_out, 4, relations=relations, relative=True, attention=False).double()
    assert layer.w_att is None and len(list(layer.parameters())) == 1
    w = layer.w_gcn.detach()
    valid = torch.tensor([True, True, True, False])
    got = layer(h, None, valid, columns=masks.reshape(n, relations * n))
    for i in range(3):
        total = torch.zeros(f_out, dtype=torch.float64)
        for r in range(relations):
            for j in range(n):
                message = h[j] if r == relations - 1 else h[j] - h[i]
                total += masks[i, r, j] * message @ w[:, r * f_out : (r + 1) * f_out]
        torch.testing.assert_close(got[i].detach(), torch.tanh(total), rtol=1e-10, atol=1e-12)
    assert not got[3].any()
    with FlopCounterMode(display=False) as counter:
        layer(h, None, valid, columns=masks.reshape(n, relations * n))
    assert counter.get_total_flops() == layer.flops(n)
    with pytest.raises(ValueError, match=r"without attention needs relations ≥ 1"):
        EGCN(f_in, f_out, 4, attention=False)


def test_a_single_relation_without_attention_is_its_adjacency_times_h_w() -> None:
    rng = np.random.default_rng(29)
    h = torch.from_numpy(rng.normal(size=(3, 2)))
    adjacency = torch.from_numpy(rng.uniform(0.0, 1.0, (3, 3)))
    layer = EGCN(2, 2, 4, relations=1, attention=False).double()
    got = layer(h, None, torch.ones(3, dtype=torch.bool), columns=adjacency)
    torch.testing.assert_close(got, torch.tanh(adjacency @ h @ layer.w_gcn))
