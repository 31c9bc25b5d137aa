"""scalenet_sim.graph: eqs. 1–5 by hand, masks, radius, batching, and the promised errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scalenet_sim.graph import build_scene_graph, build_scene_graph_batch, pad_scenes
from tests.conftest import highway_scene


def _by_hand_scene() -> tuple[np.ndarray, np.ndarray]:
    """Two steps, four vehicles; the ego (slot 0) faces +y (heading π/2) at the last step."""
    states = np.array(
        [
            # t = 0: ego at (1, 2) heading 0
            [
                [1.0, 2.0, 10.0, 0.0, 0.0],
                [11.0, 2.0, 8.0, 0.0, 0.0],
                [1.0, 6.0, 12.0, 1.0, 0.1],
                [0.0, 0.0, 0.0, 0.0, 0.0],
            ],
            # t = 1: ego at (0, 0) heading π/2 (its x axis is the world's +y)
            [
                [0.0, 0.0, 0.0, 10.0, math.pi / 2],
                [0.0, 10.0, 0.0, 8.0, math.pi / 2],
                [-4.0, 0.0, -1.0, 12.0, math.pi / 2 + 0.1],
                [3.0, 4.0, 2.0, 0.0, 0.0],
            ],
        ]
    )
    valid = np.array([[True, True, True, False], [True, True, True, True]])
    return states, valid


def test_nodes_eq1_in_the_ego_frame_of_each_step() -> None:
    states, valid = _by_hand_scene()
    graph = build_scene_graph(states, valid, ego=0, radius=50.0)
    # t = 0: pure translation by (-1, -2).
    np.testing.assert_allclose(graph.nodes[0, 1], [10.0, 0.0, 8.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(graph.nodes[0, 2], [0.0, 4.0, 12.0, 1.0, 0.1], atol=1e-6)
    # t = 1: rotation by -π/2: world (x, y) -> ego (y, -x).
    np.testing.assert_allclose(graph.nodes[1, 0], [0.0, 0.0, 10.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(graph.nodes[1, 1], [10.0, 0.0, 8.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(graph.nodes[1, 2], [0.0, 4.0, 12.0, 1.0, 0.1], atol=1e-6)
    np.testing.assert_allclose(graph.nodes[1, 3], [4.0, -3.0, 0.0, -2.0, -math.pi / 2], atol=1e-6)
    # Invalid slot: zeros and a False mask.
    assert not graph.valid[0, 3] and graph.valid[1, 3]
    np.testing.assert_array_equal(graph.nodes[0, 3], 0.0)


def test_edges_eqs2_to_5_by_hand() -> None:
    states, valid = _by_hand_scene()
    graph = build_scene_graph(states, valid, ego=0, radius=50.0)
    e = graph.edges[0]  # vehicles 0, 1, 2 valid; 3 invalid
    x = {0: np.array([0, 0, 10, 0.0]), 1: np.array([10, 0, 8, 0.0]), 2: np.array([0, 4, 12, 1.0])}
    # Ego row: zero off the diagonal, eq. 5 gives 1 on the diagonal (sum of the row is 0).
    np.testing.assert_allclose(e[0, 1], 0.0)
    np.testing.assert_allclose(e[0, 2], 0.0)
    np.testing.assert_allclose(e[0, 0], 1.0)
    # Off-diagonal: |X̄_j − X̄_i| (eq. 3), interaction from j to i.
    np.testing.assert_allclose(e[1, 0], np.abs(x[0] - x[1]), atol=1e-6)  # [10, 0, 2, 0]
    np.testing.assert_allclose(e[1, 2], np.abs(x[2] - x[1]), atol=1e-6)  # [10, 4, 4, 1]
    np.testing.assert_allclose(e[2, 0], np.abs(x[0] - x[2]), atol=1e-6)  # [0, 4, 2, 1]
    np.testing.assert_allclose(e[2, 1], np.abs(x[1] - x[2]), atol=1e-6)  # [10, 4, 4, 1]
    # Diagonal, eq. 5: the row sum, or 1 where it is zero (channel by channel).
    np.testing.assert_allclose(e[1, 1], [20.0, 4.0, 6.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(e[2, 2], [10.0, 8.0, 6.0, 2.0], atol=1e-6)
    # The invalid vehicle's row and column are zero, diagonal included.
    np.testing.assert_array_equal(e[3], 0.0)
    np.testing.assert_array_equal(e[:, 3], 0.0)


def test_diagonal_is_one_where_a_channel_sums_to_zero() -> None:
    # Two vehicles with identical vy: channel 3 of the row sums to 0 -> diagonal 1 there.
    states = np.zeros((1, 2, 5))
    states[0, 1] = [5.0, 0.0, 3.0, 0.0, 0.0]
    graph = build_scene_graph(states, np.ones((1, 2), bool))
    np.testing.assert_allclose(graph.edges[0, 1, 1], [5.0, 1.0, 3.0, 1.0])


def test_row_normalisation_gives_self_and_others_equal_weight() -> None:
    states, valid = _by_hand_scene()
    graph = build_scene_graph(states, valid)
    e_hat = graph.edges_normalized[0]
    np.testing.assert_allclose(e_hat[1, 1], 0.5, atol=1e-6)  # every channel with a non-zero sum
    np.testing.assert_allclose(e_hat[1, 0] + e_hat[1, 2], 0.5, atol=1e-6)
    np.testing.assert_allclose(e_hat[1, 0], [0.25, 0.0, 2 / 12, 0.0], atol=1e-6)
    np.testing.assert_allclose(e_hat[0, 0], 1.0)  # the ego: the unit vector
    np.testing.assert_allclose(e_hat[0, 1:], 0.0)
    np.testing.assert_array_equal(e_hat[3], 0.0)  # invalid row stays 0
    # Row sums are 1 for every valid vehicle and channel.
    np.testing.assert_allclose(e_hat[:3].sum(axis=1), 1.0, atol=1e-6)


def test_radius_and_last_step_decide_membership() -> None:
    states = np.zeros((3, 4, 5))
    states[:, 1, 0] = 49.0  # inside 50 m
    states[:, 2, 0] = [10.0, 20.0, 51.0]  # leaves the radius at the last step
    states[:, 3, 0] = 5.0
    valid = np.ones((3, 4), bool)
    valid[-1, 3] = False  # vanished before the last step
    graph = build_scene_graph(states, valid, radius=50.0)
    np.testing.assert_array_equal(graph.valid[:, 1], True)
    np.testing.assert_array_equal(graph.valid[:, 2], False)
    np.testing.assert_array_equal(graph.valid[:, 3], False)
    assert np.all(graph.edges[:, :, 2] == 0) and np.all(graph.edges[:, 2] == 0)


def test_ego_alone_gives_an_empty_valid_set_and_no_nan() -> None:
    states = np.zeros((8, 1, 5))
    graph = build_scene_graph(states, np.ones((8, 1), bool))
    assert graph.edges.shape == (8, 1, 1, 4)
    np.testing.assert_array_equal(graph.edges, 1.0)
    assert np.isfinite(graph.edges_normalized).all() and np.isfinite(graph.nodes).all()


def test_two_hundred_vehicles(rng: np.random.Generator) -> None:
    states, valid = highway_scene(rng, 200, spread=45.0)
    graph = build_scene_graph(states, valid, radius=math.inf)
    assert graph.edges.shape == (8, 200, 200, 4)
    assert graph.valid.all() and np.isfinite(graph.edges_normalized).all()
    np.testing.assert_allclose(graph.edges_normalized[:, 1:].sum(axis=2), 1.0, atol=1e-4)


def test_batch_of_different_sizes_equals_each_scene(rng: np.random.Generator) -> None:
    scenes = [highway_scene(rng, n) for n in (1, 3, 7)]
    scenes[2][1][:3, 4] = False  # a partial history
    batch = build_scene_graph_batch([s for s, _ in scenes], [v for _, v in scenes], ego=[0, 1, 2])
    assert len(batch) == 3 and batch.nodes.shape[2] == 7
    for b, (states, valid) in enumerate(scenes):
        single = build_scene_graph(states, valid, ego=b)
        got = batch.scene(b)
        for name in ("nodes", "edges", "edges_normalized", "valid"):
            np.testing.assert_array_equal(getattr(got, name), getattr(single, name), err_msg=name)
        # The padding itself is invalid and zero.
        assert not batch.valid[b, :, states.shape[1] :].any()
        assert not batch.edges[b, :, states.shape[1] :].any()


def test_padded_array_form_equals_sequence_form(rng: np.random.Generator) -> None:
    scenes = [highway_scene(rng, n) for n in (2, 5)]
    states, valid = pad_scenes([s for s, _ in scenes], [v for _, v in scenes])
    from_arrays = build_scene_graph_batch(states, valid)
    from_lists = build_scene_graph_batch([s for s, _ in scenes], [v for _, v in scenes])
    np.testing.assert_array_equal(from_arrays.edges, from_lists.edges)


def test_nan_in_invalid_slot_is_ignored() -> None:
    states, valid = _by_hand_scene()
    states[0, 3] = np.nan
    graph = build_scene_graph(states, valid)
    assert np.isfinite(graph.edges).all() and np.isfinite(graph.nodes).all()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_in_valid_slot_names_vehicle_and_step(bad: float) -> None:
    states, valid = _by_hand_scene()
    states[1, 2, 3] = bad
    with pytest.raises(ValueError, match=r"non-finite value for vehicle 2 at time step 1"):
        build_scene_graph(states, valid)


def test_non_finite_in_a_batch_names_the_scene(rng: np.random.Generator) -> None:
    good, bad = highway_scene(rng, 3), highway_scene(rng, 4)
    bad[0][5, 3, 0] = np.nan
    with pytest.raises(ValueError, match=r"scene 1 of the batch.*vehicle 3 at time step 5"):
        build_scene_graph_batch([good[0], bad[0]], [good[1], bad[1]])


@pytest.mark.parametrize(
    ("states", "valid", "message"),
    [
        (np.zeros((8, 3, 4)), np.ones((8, 3), bool), r"shape \[T, N, 5\].*got shape \(8, 3, 4\)"),
        (np.zeros((8, 3)), np.ones((8, 3), bool), r"shape \[T, N, 5\]"),
        (np.zeros((8, 0, 5)), np.ones((8, 0), bool), r"N >= 1"),
        (np.zeros((8, 3, 5), dtype=np.int64), np.ones((8, 3), bool), r"floating-point.*int64"),
        ([[0.0] * 5], np.ones((1, 1), bool), r"floating-point numpy array.*list"),
        (np.zeros((8, 3, 5)), np.ones((8, 3), dtype=np.int64), r"bool array.*int64"),
        (np.zeros((8, 3, 5)), np.ones((8, 4), bool), r"shape \[T, N\] = \(8, 3\)"),
    ],
)
def test_wrong_shapes_and_dtypes_say_what_was_expected(states, valid, message) -> None:
    with pytest.raises(ValueError, match=message):
        build_scene_graph(states, valid)


def test_bad_ego_and_radius() -> None:
    states, valid = np.zeros((2, 3, 5)), np.ones((2, 3), bool)
    with pytest.raises(ValueError, match=r"ego must be in \[0, 3\)"):
        build_scene_graph(states, valid, ego=3)
    with pytest.raises(ValueError, match=r"integer vehicle index"):
        build_scene_graph(states, valid, ego=1.5)  # type: ignore[arg-type]
    valid[-1, 1] = False
    with pytest.raises(ValueError, match=r"ego vehicle 1 must be valid at the last time step"):
        build_scene_graph(states, valid, ego=1)
    for radius in (0.0, -3, True, "50"):
        with pytest.raises(ValueError, match=r"radius must be a positive"):
            build_scene_graph(states, valid, radius=radius)  # type: ignore[arg-type]
    assert build_scene_graph(states, valid, radius=np.int64(50)).radius == 50.0


def test_steps_without_the_ego_have_no_frame_and_no_vehicles(rng) -> None:
    states, valid = highway_scene(rng, 4, spread=20.0)
    valid[:3, 0] = False  # the episode started 2 s ago: no ego before step 3
    states[:3, 0] = np.nan
    graph = build_scene_graph(states, valid, ego=0, radius=math.inf)
    assert not graph.valid[:3].any() and graph.valid[3:].all()
    assert np.isfinite(graph.nodes).all() and not graph.edges[:3].any()
    full = build_scene_graph(states[3:], valid[3:], ego=0, radius=math.inf)
    np.testing.assert_array_equal(graph.edges[3:], full.edges)


def test_absurd_magnitudes_are_refused() -> None:
    states, valid = np.zeros((2, 2, 5)), np.ones((2, 2), bool)
    states[1, 1, 0] = 1e39
    with pytest.raises(ValueError, match=r"beyond ±1e\+09 for vehicle 1 at time step 1"):
        build_scene_graph(states, valid)
