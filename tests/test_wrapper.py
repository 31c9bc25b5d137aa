"""envs: the history buffer, ScaleNetObservation, RandomDensity and registration."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import scalenet_sim  # noqa: F401  (registers the ids)
from envs.density import RandomDensity
from envs.history import VehicleHistory, vehicle_state
from envs.wrapper import ScaleNetObservation
from scalenet_sim.predictors import load_predictor


class _Car:
    def __init__(self, x: float, y: float = 0.0, speed: float = 10.0) -> None:
        self.position = np.array([x, y])
        self.velocity = np.array([speed, 0.0])
        self.heading = 0.0


def test_history_grid_takes_frames_and_interpolates_between_them() -> None:
    history = VehicleHistory(steps=3, dt=0.5)
    car = _Car(0.0)
    for frame in range(16):  # 15 Hz frames: 0.5 s lies between frames 7 and 8
        car.position = np.array([10.0 * frame / 15, 0.0])
        history.record(frame / 15, [car])
    (vid,) = history.record(15 / 15, [car])
    states, valid = history.grid([vid])
    assert valid.all()
    np.testing.assert_allclose(states[:, 0, 0], [0.0, 5.0, 10.0], atol=1e-9)


def test_history_ids_masks_and_bounded_memory() -> None:
    history = VehicleHistory(steps=8, dt=0.5)
    a, b, c = _Car(0.0), _Car(20.0), _Car(40.0)
    for frame in range(400):  # 40 s at 10 Hz; b leaves at 10 s, c arrives at 38 s
        t = frame / 10
        cars = [a] + ([b] if t < 10.0 else []) + ([c] if t >= 38.0 else [])
        history.record(t, cars)
    id_a, id_c = history.vehicle_id(a), history.vehicle_id(c)
    assert id_a != id_c and history.vehicle_id(a) == id_a  # stable
    states, valid = history.grid([id_a, id_c])
    assert valid[:, 0].all()
    # Grid times 36.4, 36.9, …, 39.9 s: c is observed from 38.4 s on.
    assert valid[:, 1].tolist() == [False] * 4 + [True] * 4
    assert not states[:4, 1].any()
    # b vanished 30 s ago: forgotten. Memory holds ~4 s of frames per vehicle, not 40 s.
    assert history.n_vehicles == 2 and history.n_frames <= 2 * 42


def _env(
    policy_frequency: int = 2,
    simulation_frequency: int = 10,
    vehicles: int = 20,
    predictor="cv",
    max_vehicles: int = 16,
    **config,
):
    return gym.make(
        "scalenet_sim/highway-v0",
        predictor=predictor,
        max_vehicles=max_vehicles,
        config={
            "policy_frequency": policy_frequency,
            "vehicles_count": vehicles,
            "simulation_frequency": simulation_frequency,
            **config,
        },
    )


def _install_truth(env) -> list[tuple[float, dict[int, np.ndarray]]]:
    """An independent recorder of every simulation frame, keyed by the history's ids."""
    wrapper = env.unwrapped_wrapper if hasattr(env, "unwrapped_wrapper") else _wrapper(env)
    base = env.unwrapped
    road = base.road
    hooked = road.step
    truth: list[tuple[float, dict[int, np.ndarray]]] = [
        (0.0, {wrapper.history.vehicle_id(v): vehicle_state(v) for v in road.vehicles})
    ]

    def step(dt: float) -> None:
        hooked(dt)
        t = (base.steps + 1) / base.config["simulation_frequency"]
        truth.append((t, {wrapper.history.vehicle_id(v): vehicle_state(v) for v in road.vehicles}))

    road.step = step
    return truth


def _wrapper(env) -> ScaleNetObservation:
    while not isinstance(env, ScaleNetObservation):
        env = env.env
    return env


@pytest.mark.slow
@pytest.mark.parametrize("policy_frequency", [1, 2, 5])
def test_history_on_the_grid_equals_the_recorded_truth(policy_frequency: int) -> None:
    env = _env(policy_frequency=policy_frequency)
    env.reset(seed=4)
    truth = _install_truth(env)
    for _ in range(int(5 * policy_frequency)):  # 5 s
        obs, *_, info = env.step(1)
    wrapper = _wrapper(env)
    now = truth[-1][0]
    ids = [int(v) for v in info["slot_vehicle_ids"] if v >= 0]
    for k in range(8):
        t = now - 0.5 * (7 - k)
        frame = min(truth, key=lambda item, t=t: abs(item[0] - t))
        assert abs(frame[0] - t) < 1e-9  # at 10 Hz every grid time is a frame
        for slot, vid in enumerate(ids):
            if vid in frame[1]:
                assert obs["history_mask"][k, slot] == 1
        states, _ = wrapper.history.grid(ids)
        for slot, vid in enumerate(ids):
            if vid in frame[1]:
                np.testing.assert_allclose(states[k, slot], frame[1][vid], atol=1e-9)


@pytest.mark.slow
def test_history_interpolates_when_frames_miss_the_grid() -> None:
    # Frames every 1/15 s: the 0.5 s grid falls between frames (0.5 s = 7.5 frames). (A 2 Hz
    # policy on it, 7 frames per 0.5 s step, is refused: see tests/test_registration.py.)
    env = _env(policy_frequency=3, simulation_frequency=15)  # steps of 5/15 s
    env.reset(seed=1)
    truth = _install_truth(env)
    for _ in range(15):
        env.step(1)
    wrapper = _wrapper(env)
    ego = wrapper.history.vehicle_id(env.unwrapped.vehicle)
    states, _ = wrapper.history.grid([ego])
    times = np.array([t for t, _ in truth])
    xs = np.array([frame[ego][0] for _, frame in truth])
    grid_times = truth[-1][0] - 0.5 * np.arange(7, -1, -1)
    np.testing.assert_allclose(states[:, 0, 0], np.interp(grid_times, times, xs), atol=1e-9)


@pytest.mark.slow
def test_predictions_equal_the_predictor_on_the_recorded_history() -> None:
    predictor = load_predictor("vlstm", pretrained=False)
    env = _env(predictor=predictor, vehicles=30)
    obs, info = env.reset(seed=2)
    for _ in range(6):
        obs, *_, info = env.step(1)
    wrapper = _wrapper(env)
    ego = wrapper.history.vehicle_id(env.unwrapped.vehicle)
    in_range = [int(v) for v in info["slot_vehicle_ids"][1:] if v >= 0]
    assert len(in_range) == info["vehicles_in_range"] >= 1
    states, valid = wrapper.history.grid([ego, *in_range])
    direct = predictor.predict(states, valid, ego=0)
    n = len(in_range)
    np.testing.assert_allclose(obs["predictions"][:n], direct.future[1:], atol=1e-5)
    np.testing.assert_array_equal(obs["prediction_mask"][:n], direct.valid[1:])
    assert not obs["prediction_mask"][n:].any()


@pytest.mark.slow
def test_more_vehicles_in_range_than_slots_keeps_the_nearest() -> None:
    env = _env(vehicles=300, max_vehicles=4, vehicles_density=3.0)
    obs, info = env.reset(seed=0)
    assert info["vehicles_in_range"] > 4
    assert info["vehicles_dropped"] == info["vehicles_in_range"] - 4
    distances = np.linalg.norm(obs["nodes"][1:, :2], axis=-1)
    assert obs["node_mask"].all() and np.all(np.diff(distances) >= -1e-5)
    base = env.unwrapped
    others = [
        np.linalg.norm(v.position - base.vehicle.position)
        for v in base.road.vehicles
        if v is not base.vehicle
    ]
    assert distances.max() <= sorted(others)[3] + 1e-4
    assert env.observation_space.contains(obs)


@pytest.mark.slow
def test_alone_on_the_road_and_vehicles_that_appear_and_vanish() -> None:
    env = _env(vehicles=10)
    obs, info = env.reset(seed=3)
    base = env.unwrapped
    others = [v for v in base.road.vehicles if v is not base.vehicle]
    base.road.vehicles[:] = [base.vehicle]  # everyone else leaves
    obs, *_, info = env.step(1)
    assert obs["node_mask"].tolist() == [1] + [0] * 16 and not obs["prediction_mask"].any()
    assert info["vehicles_in_range"] == 0 and env.observation_space.contains(obs)
    # One vehicle comes back 10 m ahead: a new object, so a new id, with a fresh history.
    newcomer = type(others[0]).create_from(others[0])
    newcomer.position = base.vehicle.position + np.array([10.0, 0.0])
    base.road.vehicles.append(newcomer)
    for _ in range(2):
        obs, *_, info = env.step(1)
    assert obs["node_mask"][:2].tolist() == [1, 1]
    new_id = int(info["slot_vehicle_ids"][1])
    assert new_id not in {_wrapper(env).history.vehicle_id(v) for v in others}
    # Added after the frame at t0 was recorded, so first seen at t0 + 0.1 s: of the grid
    # points t0 + 1.0 … t0 − 2.5 s only t0 + 0.5 and t0 + 1.0 hold it; the rest are masked.
    assert obs["history_mask"][:, 1].tolist() == [0] * 6 + [1] * 2
    assert obs["prediction_mask"][0] == 1


@pytest.mark.slow
def test_observations_stay_in_their_space_at_several_densities() -> None:
    for density, vehicles in ((0.5, 15), (1.5, 30), (3.0, 40)):
        env = _env(vehicles=vehicles, vehicles_density=density, duration=200)
        obs, _ = env.reset(seed=int(density * 10))
        for _ in range(200):
            assert env.observation_space.contains(obs)
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                obs, _ = env.reset()


@pytest.mark.slow
def test_same_seed_same_observations_and_random_density_draws() -> None:
    def rollout(seed):
        env = gym.make("scalenet_sim/highway-random-density-v0", predictor="cv")
        obs, info = env.reset(seed=seed)
        out = [obs["nodes"].copy()]
        for _ in range(3):
            obs, *_ = env.step(1)
            out.append(obs["nodes"].copy())
        return info, out

    info_a, a = rollout(7)
    info_b, b = rollout(7)
    info_c, _ = rollout(8)
    assert info_a["vehicles_count"] == info_b["vehicles_count"]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert (info_a["vehicles_count"], info_a["vehicles_density"]) != (
        info_c["vehicles_count"],
        info_c["vehicles_density"],
    )


@pytest.mark.slow
def test_oracle_predicts_the_true_future_when_the_ego_holds_its_action() -> None:
    env = _env(predictor="oracle", vehicles=20)
    obs, info = env.reset(seed=5)
    obs, *_, info = env.step(1)
    predicted, mask, ids = (
        obs["predictions"].copy(),
        obs["prediction_mask"].copy(),
        info["slot_vehicle_ids"].copy(),
    )
    base = env.unwrapped
    ego = base.vehicle
    origin = np.array([*ego.position, 0, 0, ego.heading])
    for _ in range(8):  # 4 s holding the same action
        env.step(1)
    wrapper = _wrapper(env)
    objects = {wrapper.history.vehicle_id(v): v for v in base.road.vehicles}
    checked = 0
    for slot in np.flatnonzero(mask):
        vid = int(ids[slot + 1])
        if vid in objects:
            p = objects[vid].position - origin[:2]
            c, s = np.cos(origin[4]), np.sin(origin[4])
            truth = np.array([c * p[0] + s * p[1], -s * p[0] + c * p[1]])
            np.testing.assert_allclose(predicted[slot, -1], truth, atol=1e-3)
            checked += 1
    assert checked >= 1


def test_non_highway_and_multi_agent_envs_are_refused() -> None:
    with pytest.raises(TypeError, match=r"wraps highway-env environments.*CartPole"):
        ScaleNetObservation(gym.make("CartPole-v1"), predictor="cv")
    import highway_env  # noqa: F401

    multi = gym.make(
        "highway-v0",
        config={
            "controlled_vehicles": 2,
            "observation": {
                "type": "MultiAgentObservation",
                "observation_config": {"type": "Kinematics"},
            },
            "action": {"type": "MultiAgentAction", "action_config": {"type": "DiscreteMetaAction"}},
        },
    )
    with pytest.raises(
        ValueError, match=r"single-agent highway-env configuration.*controlled_vehicles=2"
    ):
        ScaleNetObservation(multi, predictor="cv")
    with pytest.raises(ValueError, match="max_vehicles must be a positive integer"):
        ScaleNetObservation(gym.make("highway-v0"), predictor="cv", max_vehicles=0)


def test_random_density_refuses_what_highway_env_cannot_honour() -> None:
    import highway_env  # noqa: F401

    with pytest.raises(ValueError, match=r"vehicles_count must satisfy 0 < lo <= hi"):
        RandomDensity(gym.make("highway-v0"), vehicles_count=(30, 10))
    with pytest.raises(ValueError, match=r"pair of integers"):
        RandomDensity(gym.make("highway-v0"), vehicles_count=(10.5, 20))
    with pytest.raises(ValueError, match=r"has no 'vehicles_count' setting"):
        RandomDensity(gym.make("merge-v1"))


def test_every_scenario_is_registered_with_a_string_entry_point() -> None:
    from scalenet_sim.gym_ids import REFUSED, SCENARIO_IDS

    for base_id in SCENARIO_IDS:
        spec = gym.spec(f"scalenet_sim/{base_id}")
        assert isinstance(spec.entry_point, str) and spec.kwargs["base_id"] == base_id
    assert isinstance(gym.spec("scalenet_sim/highway-random-density-v0").entry_point, str)
    import highway_env  # noqa: F401

    # Every id the installed highway-env registers is wrapped or refused with a reason, and the
    # refused ones are exactly the multi-agent and traffic-free scenarios.
    registered = {
        k for k, spec in gym.registry.items() if str(spec.entry_point).startswith("highway_env")
    }
    assert set(SCENARIO_IDS) | set(REFUSED) == registered
    assert not set(SCENARIO_IDS) & set(REFUSED)
    excluded = ("multi-agent", "parking", "lane-keeping", "random-road")
    assert {k for k in registered if any(x in k for x in excluded)} == set(REFUSED)
    assert all(isinstance(r, str) and len(r) > 20 for r in REFUSED.values())


@pytest.mark.slow
def test_rendered_frames_show_the_predictions_and_clips_are_written(tmp_path) -> None:
    from envs.video import record_clip, write_clip
    from scalenet_sim.cli import main

    env = _env(vehicles=20)
    plain = gym.make(
        "highway-v0",
        render_mode="rgb_array",
        config={"policy_frequency": 2, "vehicles_count": 20, "simulation_frequency": 10},
    )
    drawn = gym.make(
        "scalenet_sim/highway-v0",
        predictor="cv",
        render_mode="rgb_array",
        config={"policy_frequency": 2, "vehicles_count": 20},
    )
    plain.reset(seed=1)
    obs, _ = drawn.reset(seed=1)
    for _ in range(3):
        plain.step(1)
        obs, *_ = drawn.step(1)
    a, b = plain.render(), drawn.render()
    assert a.shape == b.shape and obs["prediction_mask"].any()
    # The same scene; the only differences are the drawn trajectories, in green.
    differ = np.any(a != b, axis=-1)
    assert differ.sum() > 50
    assert np.mean(b[differ][:, 1] > b[differ][:, 0]) > 0.5
    env.close()
    frames = record_clip("highway-fast-v0", steps=3)
    assert len(frames) == 4 and frames[0].ndim == 3
    assert write_clip(frames, tmp_path / "clip.gif").stat().st_size > 0
    assert (
        main(
            [
                "render",
                "--env",
                "highway-fast-v0",
                "--steps",
                "2",
                "--out",
                str(tmp_path / "clip.mp4"),
            ]
        )
        == 0
    )
    assert (tmp_path / "clip.mp4").stat().st_size > 0
    assert main(["render", "--steps", "1", "--out", str(tmp_path / "clip.mp4")]) == 2  # exists
    # Gymnasium's RecordVideo on top.
    from gymnasium.wrappers import RecordVideo

    video = RecordVideo(
        gym.make("scalenet_sim/highway-fast-v0", predictor="cv", render_mode="rgb_array"),
        str(tmp_path / "videos"),
        episode_trigger=lambda episode: True,
    )
    video.reset(seed=0)
    for _ in range(3):
        video.step(1)
    video.close()
    assert list((tmp_path / "videos").glob("*.mp4"))


@pytest.mark.slow
def test_default_predictor_is_the_shipped_scalenet() -> None:
    env = gym.make("scalenet_sim/highway-v0", config={"vehicles_count": 20})
    wrapper = _wrapper(env)
    assert wrapper.predictor.name == "scalenet" and wrapper.predictor.info is not None
    obs, info = env.reset(seed=0)
    for _ in range(3):
        obs, *_, info = env.step(1)
    assert obs["prediction_mask"].any() and np.isfinite(obs["predictions"]).all()
    assert float(info["prediction_ms"]) > 0


def test_merge_ids_get_the_time_limit_highway_env_lacks() -> None:
    from scalenet_sim.gym_ids import UNTRUNCATED_MAX_STEPS

    assert gym.spec("scalenet_sim/merge-v1").max_episode_steps == UNTRUNCATED_MAX_STEPS
    assert gym.spec("scalenet_sim/highway-v0").max_episode_steps is None  # has its duration
    env = gym.make("scalenet_sim/merge-v1", predictor="cv", max_episode_steps=2)
    env.reset(seed=0)
    slower = env.unwrapped.action_type.actions_indexes["SLOWER"]
    assert env.step(slower)[3] is False
    assert env.step(slower)[3] is True  # truncated by the limit, not by highway-env
