"""Driver populations, braking waves, the warm-up, and the interacting-traffic ids."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import scalenet_sim  # noqa: F401
from envs.traffic import PRESETS, DriverPopulation, Population, population
from scalenet_sim.gym_ids import TRAFFIC_IDS


def _highway(vehicles: int = 12, **config) -> gym.Env:
    import highway_env  # noqa: F401

    env = gym.make("highway-v0")
    env.unwrapped.configure({"vehicles_count": vehicles, "simulation_frequency": 10, **config})
    return env


def _drivers(env: gym.Env) -> list[tuple[float, ...]]:
    base = env.unwrapped
    fields = ("target_speed", "TIME_WANTED", "DISTANCE_WANTED", "COMFORT_ACC_MAX",
              "COMFORT_ACC_MIN", "POLITENESS", "LANE_CHANGE_MIN_ACC_GAIN", "LANE_CHANGE_DELAY",
              "LANE_CHANGE_MAX_BRAKING_IMPOSED")  # fmt: skip
    return [
        tuple(float(getattr(v, f)) for f in fields)
        for v in base.road.vehicles
        if v is not base.vehicle
    ]


def test_presets_and_tables_are_validated_by_name() -> None:
    assert PRESETS["default"] is None and {"heterogeneous", "aggressive"} <= set(PRESETS)
    assert population("aggressive").max_imposed_braking == (3.0, 6.0)
    custom = population({"time_gap": [1.0, 1.2], "name": "mine"})
    assert custom.time_gap == (1.0, 1.2) and custom.name == "mine"
    with pytest.raises(ValueError, match=r"traffic must be one of \['aggressive', 'default'"):
        population("calm")
    with pytest.raises(ValueError, match=r"unknown traffic field\(s\) \['time_headway'\]"):
        population({"time_headway": (1, 2)})
    with pytest.raises(ValueError, match=r"Population.politeness must lie in \[0, 1\]"):
        Population("x", politeness=(0.0, 2.0))
    with pytest.raises(ValueError, match=r"time_gap must be a range 0 <= lo <= hi"):
        Population("x", time_gap=(2.0, 1.0))


def test_every_npc_gets_its_own_driver_within_the_preset_and_the_seed_decides() -> None:
    preset = PRESETS["heterogeneous"]
    env = DriverPopulation(_highway(), "heterogeneous")
    env.reset(seed=3)
    drivers = _drivers(env)
    assert len(drivers) == 12 and len(set(drivers)) == 12  # all different
    for speed, gap, distance, acc, brake, polite, gain, delay, imposed in drivers:
        assert preset.desired_speed[0] <= speed <= preset.desired_speed[1]
        assert preset.comfort_acc[0] <= acc <= preset.comfort_acc[1]
        assert preset.lane_change_gain[0] <= gain <= preset.lane_change_gain[1]
        assert preset.lane_change_delay[0] <= delay <= preset.lane_change_delay[1]
        assert preset.time_gap[0] <= gap <= preset.time_gap[1]
        assert preset.min_gap[0] + 5.0 <= distance <= preset.min_gap[1] + 5.0
        assert preset.comfort_brake[0] <= -brake <= preset.comfort_brake[1]
        assert preset.politeness[0] <= polite <= preset.politeness[1]
        assert preset.max_imposed_braking[0] <= imposed <= preset.max_imposed_braking[1]
    env.reset(seed=3)
    assert _drivers(env) == drivers
    env.reset(seed=4)
    assert _drivers(env) != drivers
    _, info = env.reset(seed=3)
    assert info["traffic"] == "heterogeneous"


def test_the_default_preset_is_highway_envs_own_traffic_exactly() -> None:
    plain, wrapped = _highway(), DriverPopulation(_highway(), "default")
    plain.reset(seed=5)
    _, info = wrapped.reset(seed=5)
    assert info["traffic"] == "default"
    for _ in range(4):
        plain.step(1)
        wrapped.step(1)
    a = [tuple(v.position) for v in plain.unwrapped.road.vehicles]
    b = [tuple(v.position) for v in wrapped.unwrapped.road.vehicles]
    assert a == b


def test_a_braker_brakes_hard_in_its_window_then_resumes() -> None:
    table = {"name": "brakers", "braking_fraction": 1.0, "braking_window": (0.5, 0.5),
             "braking_duration": (1.0, 1.0), "braking_speed_factor": (0.2, 0.2),
             "desired_speed": (25.0, 25.0)}  # fmt: skip
    env = DriverPopulation(_highway(vehicles=3, policy_frequency=2), table)
    env.reset(seed=0)
    npcs = [v for v in env.unwrapped.road.vehicles if v is not env.unwrapped.vehicle]
    _, _, _, _, info = env.step(1)  # t = 0.5 s: braking starts
    assert info["braking_now"] == 3
    assert all(v.target_speed < 10.0 for v in npcs)
    speeds = [v.speed for v in npcs]
    _, _, _, _, info = env.step(1)
    assert all(v.speed < s - 2.0 for v, s in zip(npcs, speeds, strict=True))  # > 4 m/s² braking
    _, _, _, _, info = env.step(1)  # t = 1.5 s: over
    assert info["braking_now"] == 0 and all(v.target_speed == 25.0 for v in npcs)


@pytest.mark.slow
def test_the_warm_up_fills_every_history_and_the_duration_counts_after_it() -> None:
    env = gym.make(
        "scalenet_sim/highway-interactive-v0",
        predictor="cv",
        config={"vehicles_count": 15, "vehicles_density": 1.0, "duration": 3},
    )
    obs, info = env.reset(seed=1)
    assert info["warmup_s"] == 5.0 and info["warmup_crashed"] is False
    assert env.unwrapped.config["vehicles_count"] == 15  # fixed by the config, not drawn
    assert obs["history_mask"][:, 0].all()  # the ego: the full 3.5 s already
    present = obs["node_mask"][1:].astype(bool)
    assert present.any() and obs["history_mask"][:, 1:][:, present].all()
    base = env.unwrapped
    assert base.time == 0.0 and base.steps == 50  # 5 s of 10 Hz frames
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, info = env.step(1)
        steps, done = steps + 1, terminated or truncated
    assert steps == 3 or terminated  # 3 s at highway-v0's 1 Hz policy, after the warm-up
    env.close()
    with pytest.raises(ValueError, match="warmup_s must be a number of seconds >= 0"):
        gym.make("scalenet_sim/highway-v0", predictor="cv", warmup_s=-1)


#: An episode of study-rl (density 2.0, episode 9: its seed) whose 5 s warm-up crashes the ego
#: (highway-env 1.12.2): every agent of that sweep "collided" at t = 0, before its first decision.
WARMUP_CRASH = {"seed": 3443909322, "vehicles_count": 40, "vehicles_density": 2.0}


@pytest.mark.slow
def test_a_scene_whose_warm_up_crashes_the_ego_is_drawn_anew() -> None:
    config = {k: WARMUP_CRASH[k] for k in ("vehicles_count", "vehicles_density")}
    config.update(policy_frequency=1, duration=30)
    kept = gym.make(
        "scalenet_sim/highway-interactive-v0", predictor="cv", config=config, warmup_redraws=0
    )
    _, info = kept.reset(seed=WARMUP_CRASH["seed"])
    assert info["warmup_crashed"] is True and info["warmup_redraws"] == 0
    assert kept.unwrapped.vehicle.crashed
    observations = []
    for _ in range(2):  # twice: the redrawn episode is still a function of the seed
        env = gym.make("scalenet_sim/highway-interactive-v0", predictor="cv", config=config)
        obs, info = env.reset(seed=WARMUP_CRASH["seed"])
        assert info["warmup_crashed"] is False and info["warmup_redraws"] >= 1
        assert not env.unwrapped.vehicle.crashed and env.unwrapped.time == 0.0
        assert env.unwrapped.config["vehicles_density"] == 2.0  # the sweep's setting kept
        assert obs["history_mask"][:, 0].all()  # the new scene's full warm-up history
        observations.append(obs)
    for key, value in observations[0].items():
        np.testing.assert_array_equal(value, observations[1][key], err_msg=key)


def test_warm_up_redraws_stop_at_the_limit_and_are_checked(monkeypatch) -> None:
    import envs.wrapper as wrapper

    real, calls = wrapper.warm_up, []

    def crashing(base, seconds, on_stand_in=None):  # every warm-up "crashes" the ego
        frames = real(base, seconds, on_stand_in)
        base.vehicle.crashed = True
        calls.append(base.steps)
        return frames

    monkeypatch.setattr(wrapper, "warm_up", crashing)
    env = gym.make("scalenet_sim/highway-v0", predictor="cv", warmup_s=0.5, warmup_redraws=2,
                   config={"vehicles_count": 5})  # fmt: skip
    _, info = env.reset(seed=0)
    assert len(calls) == 3 and info["warmup_redraws"] == 2 and info["warmup_crashed"] is True
    _, info = gym.make(
        "scalenet_sim/highway-v0", predictor="cv", config={"vehicles_count": 5}
    ).reset(seed=0)
    assert "warmup_redraws" not in info and len(calls) == 3  # no warm-up, nothing redrawn
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="warmup_redraws must be an integer >= 0"):
            gym.make("scalenet_sim/highway-v0", predictor="cv", warmup_redraws=bad)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", sorted(TRAFFIC_IDS))
def test_the_traffic_ids_pass_the_checkers(env_id: str) -> None:
    import warnings

    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(f"scalenet_sim/{env_id}", predictor="cv", vehicles_count=(10, 15))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)
    _, info = env.reset(seed=0)
    assert info["traffic"] == TRAFFIC_IDS[env_id]["traffic"]
    env.close()


@pytest.mark.slow
def test_the_fast_traffic_id_runs_in_spawned_vector_envs() -> None:
    envs = gym.make_vec(
        "scalenet_sim/highway-interactive-fast-v0",
        num_envs=2,
        vectorization_mode="async",
        vector_kwargs={"context": "spawn"},
        predictor="cv",
        vehicles_count=(10, 12),
    )
    obs, _ = envs.reset(seed=0)
    assert np.asarray(obs["history_mask"])[:, :, 0].all()
    obs, *_ = envs.step(envs.action_space.sample())
    assert envs.single_observation_space.contains({k: v[0] for k, v in obs.items()})
    envs.close()


# ------------------------------------------------------------------ reactive drivers


def _lane_road(*cars: tuple[float, float, bool]):
    """A straight one-lane road with IDM cars at (x, speed, lane changes?), front car last."""
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.behavior import IDMVehicle

    road = Road(network=RoadNetwork.straight_road_network(1), np_random=np.random.default_rng(0))
    lane = road.network.get_lane(("0", "1", 0))
    for x, speed, changes in cars:
        car = IDMVehicle(road, lane.position(x, 0.0), speed=speed, target_speed=speed)
        car.enable_lane_change = changes
        # highway-env's defaults, set on the car: other tests' intersection envs rewrite the
        # class constants for the whole process (envs.highway.restore_vehicle_constants)
        car.ACC_MAX, car.COMFORT_ACC_MAX, car.COMFORT_ACC_MIN = 6.0, 3.0, -5.0
        car.DISTANCE_WANTED, car.TIME_WANTED, car.DELTA = 5.0 + car.LENGTH, 1.5, 4.0
        road.vehicles.append(car)
    return road


def _idm_command(car, front, clip: bool = True) -> float:
    """What plain IDM would command ``car`` now (highway-env's formula, and its clip)."""
    from highway_env.vehicle.behavior import IDMVehicle

    value = float(IDMVehicle.acceleration(car, ego_vehicle=car, front_vehicle=front))
    return float(np.clip(value, -car.ACC_MAX, car.ACC_MAX)) if clip else value


def test_a_reactive_driver_applies_each_command_its_reaction_time_later() -> None:
    from envs.highway import make_reactive_driver

    road = _lane_road((0.0, 28.0, False), (40.0, 20.0, False))
    follower, leader = road.vehicles
    follower.target_speed = 30.0
    make_reactive_driver(follower, reaction_frames=5, leaders=1)
    assert type(follower).__name__ == "ReactiveIDMVehicle" and follower.target_speed == 30.0
    commanded, applied = [], []
    for _ in range(30):
        commanded.append(_idm_command(follower, leader))
        road.act()
        applied.append(float(follower.action["acceleration"]))
        road.step(0.1)
    assert min(commanded) < -1.0  # it closes in on the slower leader and has to brake
    assert applied[:5] == [commanded[0]] * 5  # the first command held until the queue fills
    assert applied[5:] == pytest.approx(commanded[:-5])


def test_hard_braking_skips_the_delay_and_a_held_command_does_not_reverse_the_car() -> None:
    from envs.highway import make_reactive_driver

    road = _lane_road((0.0, 25.0, False), (20.0, 5.0, False))  # closing at 20 m/s, 15 m apart
    follower, leader = road.vehicles
    make_reactive_driver(follower, reaction_frames=8, leaders=1, emergency_braking=3.0)
    command = _idm_command(follower, leader)
    road.act()
    assert command < -3.0 and follower.action["acceleration"] == pytest.approx(command)

    road = _lane_road((0.0, 0.3, False), (6.5, 0.0, False))  # stopped too close behind
    follower, leader = road.vehicles
    make_reactive_driver(follower, reaction_frames=8, leaders=1, frame_dt=0.1)
    for _ in range(12):
        road.act()
        road.step(0.1)
        assert follower.speed >= -1e-9


def test_anticipation_keeps_idms_equilibrium_and_adds_caution_for_a_braking_car_further_ahead() -> (
    None
):
    from envs.highway import make_reactive_driver

    gap = 40.0  # centre to centre, all at 25 m/s: IDM's interaction term is the same for each
    road = _lane_road((0.0, 25.0, False), (gap, 25.0, False), (2 * gap, 25.0, False))
    follower, middle, front = road.vehicles
    plain = _idm_command(follower, middle, clip=False)
    make_reactive_driver(follower, reaction_frames=0, leaders=3)
    anticipating = follower.acceleration(follower, middle)
    assert anticipating == pytest.approx(plain, abs=0.02)  # the platoon's gaps sum up
    front.speed = 5.0  # the car two ahead brakes hard; the one in front has not yet
    assert follower.acceleration(follower, middle) < plain - 0.3
    front.speed, front.position = 25.0, front.position + np.array([500.0, 0.0])  # far away
    assert follower.acceleration(follower, middle) == pytest.approx(plain)  # never less caution
    assert follower.acceleration(middle, front) == pytest.approx(
        _idm_command(middle, front, clip=False)
    )  # its estimate of another driver stays IDM's


def test_make_reactive_driver_checks_its_arguments() -> None:
    from highway_env.vehicle.kinematics import Vehicle

    from envs.highway import make_reactive_driver

    road = _lane_road((0.0, 25.0, False))
    with pytest.raises(ValueError, match="needs an IDMVehicle NPC"):
        make_reactive_driver(Vehicle(road, np.zeros(2)), 3, 1)
    with pytest.raises(ValueError, match="reaction_frames must be >= 0, leaders >= 1"):
        make_reactive_driver(road.vehicles[0], -1, 1)
    with pytest.raises(ValueError, match="got 2, 0"):
        make_reactive_driver(road.vehicles[0], 2, 0)
    with pytest.raises(ValueError, match=r"Population\.anticipation must be an integer >= 1"):
        Population("x", anticipation=2.5)
    with pytest.raises(ValueError, match=r"Population\.anticipation must be >= 1"):
        Population("x", anticipation=0)


def test_the_reactive_preset_draws_a_reaction_time_per_npc_and_copies_keep_it() -> None:
    import copy
    import pickle

    from highway_env.vehicle.behavior import IDMVehicle

    preset = PRESETS["reactive"]
    env = DriverPopulation(_highway(), "reactive")
    env.reset(seed=3)
    base = env.unwrapped
    npcs = [v for v in base.road.vehicles if v is not base.vehicle]
    frames = [v.REACTION_FRAMES for v in npcs]
    assert all(type(v).__name__ == "ReactiveIDMVehicle" and isinstance(v, IDMVehicle) for v in npcs)
    assert all(round(preset.reaction_time[0] * 10) <= f <= round(preset.reaction_time[1] * 10)
               for f in frames)  # fmt: skip
    assert len(set(frames)) > 1 and {v.ANTICIPATED_LEADERS for v in npcs} == {preset.anticipation}
    assert all(preset.emergency_braking[0] <= v.EMERGENCY_BRAKING <= preset.emergency_braking[1]
               for v in npcs)  # fmt: skip
    for _ in range(3):
        env.step(1)
    road_copy = copy.deepcopy(base.road)
    pickled = pickle.loads(pickle.dumps(base.road))
    for road in (road_copy, pickled):
        twins = [v for v in road.vehicles if type(v).__name__ == "ReactiveIDMVehicle"]
        assert [v.REACTION_FRAMES for v in twins] == frames
        assert [v._commands for v in twins] == [v._commands for v in npcs]
    env.reset(seed=3)
    assert [v.REACTION_FRAMES for v in base.road.vehicles if v is not base.vehicle] == frames
    _, info = env.reset(seed=4)
    assert info["traffic"] == "reactive"
    plain = DriverPopulation(_highway(), "heterogeneous")
    plain.reset(seed=3)
    assert all(type(v) is IDMVehicle for v in plain.unwrapped.road.vehicles[1:])
