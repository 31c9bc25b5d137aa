"""Property tests: permutation, rigid motion and padding invariances; batch == per scene."""

from __future__ import annotations

import functools
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from scalenet_sim.graph import build_scene_graph, build_scene_graph_batch
from scalenet_sim.predictors import Predictor, load_predictor

PREDICTORS = ("cv", "vlstm", "cslstm", "scalenet")
settings.register_profile("scalenet", deadline=None, max_examples=30, derandomize=True)
settings.load_profile("scalenet")


@functools.cache
def predictor(name: str) -> Predictor:
    import torch

    torch.manual_seed(0)
    return load_predictor(name, pretrained=False, radius=60.0)


@st.composite
def scenes(draw, min_vehicles: int = 1, max_vehicles: int = 7):
    """A random scene on a road: some vehicles with partial histories, some out of range."""
    n = draw(st.integers(min_vehicles, max_vehicles))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    t = np.arange(8) * 0.5
    x0 = rng.uniform(-70, 70, n)
    y0 = rng.uniform(-8, 8, n)
    vx = rng.uniform(0, 30, n)
    vy = rng.uniform(-2, 2, n)
    ax = rng.uniform(-2, 2, n)
    states = np.zeros((8, n, 5))
    states[..., 0] = x0 + vx * t[:, None] + 0.5 * ax * t[:, None] ** 2
    states[..., 1] = y0 + vy * t[:, None]
    states[..., 2] = vx + ax * t[:, None]
    states[..., 3] = vy
    states[..., 4] = np.arctan2(vy, np.maximum(vx, 1.0)) + rng.uniform(-0.2, 0.2, n)
    valid = rng.random((8, n)) < 0.9
    ego = int(draw(st.integers(0, n - 1)))
    valid[:, ego] = True
    return states, valid, ego


def _rigid(states: np.ndarray, angle: float, shift: np.ndarray) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    out = states.copy()
    out[..., :2] = states[..., :2] @ rotation.T + shift
    out[..., 2:4] = states[..., 2:4] @ rotation.T
    out[..., 4] = states[..., 4] + angle
    return out


def _heading_close(a: np.ndarray, b: np.ndarray, atol: float) -> None:
    np.testing.assert_allclose(np.angle(np.exp(1j * (a - b))), 0.0, atol=atol)


@given(scenes(min_vehicles=2), st.randoms(use_true_random=False))
def test_permuting_other_vehicles_permutes_everything(scene, random) -> None:
    states, valid, ego = scene
    n = states.shape[1]
    others = [i for i in range(n) if i != ego]
    shuffled = others.copy()
    random.shuffle(shuffled)
    perm = np.arange(n)
    perm[others] = shuffled  # new slot k holds old vehicle perm[k]
    a = build_scene_graph(states, valid, ego, radius=60.0)
    b = build_scene_graph(states[:, perm], valid[:, perm], ego, radius=60.0)
    np.testing.assert_array_equal(b.valid, a.valid[:, perm])
    np.testing.assert_allclose(b.nodes, a.nodes[:, perm], atol=1e-5)
    np.testing.assert_allclose(b.edges, a.edges[:, perm][:, :, perm], atol=1e-4)
    np.testing.assert_allclose(
        b.edges_normalized, a.edges_normalized[:, perm][:, :, perm], atol=1e-6
    )
    for name in PREDICTORS:
        pa = predictor(name).predict(states, valid, ego)
        pb = predictor(name).predict(states[:, perm], valid[:, perm], ego)
        np.testing.assert_array_equal(pb.valid, pa.valid[perm])
        np.testing.assert_allclose(pb.future, pa.future[perm], atol=2e-4, err_msg=name)


@given(
    scenes(),
    st.floats(-math.pi, math.pi),
    st.tuples(st.floats(-5e3, 5e3), st.floats(-5e3, 5e3)),
)
def test_rigid_motion_of_the_world_changes_nothing(scene, angle, shift) -> None:
    states, valid, ego = scene
    moved = _rigid(states, angle, np.array(shift))
    a = build_scene_graph(states, valid, ego, radius=60.0)
    b = build_scene_graph(moved, valid, ego, radius=60.0)
    np.testing.assert_array_equal(b.valid, a.valid)
    np.testing.assert_allclose(b.nodes[..., :4], a.nodes[..., :4], atol=1e-4)
    _heading_close(b.nodes[..., 4], a.nodes[..., 4], atol=1e-5)
    np.testing.assert_allclose(b.edges, a.edges, atol=5e-4)
    np.testing.assert_allclose(b.edges_normalized, a.edges_normalized, atol=1e-5)
    for name in PREDICTORS:
        pa = predictor(name).predict(states, valid, ego)
        pb = predictor(name).predict(moved, valid, ego)
        np.testing.assert_array_equal(pb.valid, pa.valid)
        np.testing.assert_allclose(pb.future, pa.future, atol=2e-3, err_msg=name)


@given(scenes(), st.integers(1, 6))
def test_invalid_padding_slots_change_nothing(scene, extra) -> None:
    states, valid, ego = scene
    n = states.shape[1]
    padded_states = np.concatenate([states, np.full((8, extra, 5), np.nan)], axis=1)
    padded_valid = np.concatenate([valid, np.zeros((8, extra), bool)], axis=1)
    a = build_scene_graph(states, valid, ego, radius=60.0)
    b = build_scene_graph(padded_states, padded_valid, ego, radius=60.0)
    np.testing.assert_array_equal(b.edges[:, :n, :n], a.edges)
    np.testing.assert_array_equal(b.nodes[:, :n], a.nodes)
    assert not b.valid[:, n:].any() and not b.edges[:, n:].any() and not b.edges[:, :, n:].any()
    for name in PREDICTORS:
        pa = predictor(name).predict(states, valid, ego)
        pb = predictor(name).predict(padded_states, padded_valid, ego)
        assert not pb.valid[n:].any()
        np.testing.assert_allclose(pb.future[:n], pa.future, atol=1e-5, err_msg=name)


@given(st.lists(scenes(), min_size=1, max_size=4))
def test_batch_equals_per_scene(batch) -> None:
    graphs = build_scene_graph_batch(
        [s for s, _, _ in batch], [v for _, v, _ in batch], [e for _, _, e in batch], radius=60.0
    )
    for b, (states, valid, ego) in enumerate(batch):
        single = build_scene_graph(states, valid, ego, radius=60.0)
        np.testing.assert_array_equal(graphs.scene(b).edges_normalized, single.edges_normalized)
    for name in PREDICTORS:
        predictions = predictor(name).predict_batch(
            [s for s, _, _ in batch], [v for _, v, _ in batch], [e for _, _, e in batch]
        )
        for (states, valid, ego), got in zip(batch, predictions, strict=True):
            single = predictor(name).predict(states, valid, ego)
            np.testing.assert_array_equal(got.valid, single.valid)
            np.testing.assert_allclose(got.future, single.future, atol=1e-5, err_msg=name)
