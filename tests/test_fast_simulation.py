"""envs.highway's faster look-ups: the vectorised neighbour search and the ranged oracle.

The neighbour search must be a pure speed-up (the same vehicles, so the same traffic frame for
frame); the ranged oracle is an approximation whose error must stay small and which is exact
when its range covers the road.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import scalenet_sim  # noqa: F401  (registers the ids)
from agents.rl_config import TrainAgentConfig, rl_agent_config
from envs.highway import _NeighbourSearch, fast_neighbours, simulate_env_ahead
from envs.wrapper import ScaleNetObservation, find_wrapper

IDS = (
    "scalenet_sim/highway-interactive-fast-v0",
    "scalenet_sim/highway-aggressive-v0",
    "scalenet_sim/highway-v0",
    "scalenet_sim/merge-v0",
)


@pytest.mark.parametrize("env_id", IDS)
def test_neighbour_search_answers_as_highway_env_does(env_id: str) -> None:
    """Every vehicle, on its lane and its side lanes: highway-env's answer, vehicle for vehicle."""
    env = gym.make(env_id, predictor="cv")
    env.reset(seed=4)
    road = env.unwrapped.road
    search = road.__dict__["neighbour_vehicles"]
    assert isinstance(search, _NeighbourSearch)  # installed by the wrapper's reset
    queries = 0
    for step in range(8):
        env.step(step % 5)
        for vehicle in road.vehicles:
            lanes = [vehicle.lane_index, *road.network.side_lanes(vehicle.lane_index)]
            for lane_index in lanes:
                ours = search(vehicle, lane_index)
                theirs = search.original(vehicle, lane_index)
                assert ours[0] is theirs[0] and ours[1] is theirs[1], (env_id, step, lane_index)
                queries += 1
    assert queries >= 8 * len(road.vehicles)  # every vehicle, every step


def test_neighbour_search_breaks_ties_as_highway_env_does() -> None:
    """Two vehicles at the same longitudinal position: the same one of them is chosen."""
    env = gym.make("scalenet_sim/highway-v0", predictor="cv", config={"vehicles_count": 6})
    env.reset(seed=0)
    road = env.unwrapped.road
    ego, *others = road.vehicles
    lane = road.network.get_lane(ego.lane_index)
    x = float(ego.position[0])
    # two ahead at the same x (lateral offsets within the lane), two behind likewise
    offsets = ((20.0, 0.3), (20.0, -0.3), (-15.0, 0.2), (-15.0, -0.2))
    for vehicle, (dx, dy) in zip(others[:4], offsets, strict=True):
        vehicle.position = np.array([x + dx, lane.start[1] + dy])
    for vehicle in others[4:]:  # out of the way
        vehicle.position = np.array([x + 400.0, lane.start[1]])
    search = road.__dict__["neighbour_vehicles"]
    ours, theirs = search(ego, ego.lane_index), search.original(ego, ego.lane_index)
    assert ours[0] is theirs[0] and ours[1] is theirs[1]
    assert ours[0] is others[1] and ours[1] is others[2]  # highway-env: last ahead, first behind


def _trace(env_id: str, fast: bool, steps: int = 25) -> list[np.ndarray]:
    env = gym.make(env_id, predictor="cv")
    find_wrapper(env).fast_neighbours = fast
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    trace = []
    for _ in range(steps):
        _, reward, terminated, truncated, _ = env.step(int(rng.integers(5)))
        vehicles = env.unwrapped.road.vehicles
        trace.append(np.array([[*v.position, v.speed, reward] for v in vehicles]))
        if terminated or truncated:
            env.reset()
    return trace


@pytest.mark.parametrize("env_id", IDS[:2])
def test_fast_neighbours_leave_the_traffic_unchanged(env_id: str) -> None:
    """Same seed, same actions: bit-identical positions, speeds and rewards with and without."""
    fast, plain = _trace(env_id, True), _trace(env_id, False)
    assert len(fast) == len(plain)
    for a, b in zip(fast, plain, strict=True):
        np.testing.assert_array_equal(a, b)


def test_fast_neighbours_is_per_episode_and_survives_copies() -> None:
    env = gym.make("scalenet_sim/highway-v0", predictor="cv")
    env.reset(seed=1)
    base = env.unwrapped
    first = base.road.__dict__["neighbour_vehicles"]
    fast_neighbours(base)  # idempotent
    assert base.road.__dict__["neighbour_vehicles"] is first
    env.reset(seed=2)
    assert base.road.__dict__["neighbour_vehicles"] is not first  # the new road has its own
    plain = gym.make("scalenet_sim/highway-v0", predictor="cv")
    find_wrapper(plain).fast_neighbours = False
    plain.reset(seed=1)
    assert "neighbour_vehicles" not in plain.unwrapped.road.__dict__


def test_wrapper_refuses_bad_switches() -> None:
    with pytest.raises(ValueError, match="fast_neighbours must be True or False"):
        ScaleNetObservation(gym.make("highway-v0"), predictor="cv", fast_neighbours="yes")
    with pytest.raises(ValueError, match="oracle_range must be None"):
        gym.make("scalenet_sim/highway-v0", predictor="oracle", oracle_range=-5.0)
    with pytest.raises(ValueError, match="oracle_range must be None"):
        gym.make("scalenet_sim/highway-v0", predictor="oracle", oracle_range=True)


def test_ranged_oracle_is_exact_when_its_range_covers_the_road() -> None:
    env = gym.make("scalenet_sim/highway-interactive-fast-v0", predictor="oracle")
    env.reset(seed=3)
    base = env.unwrapped
    tracked = base.road.vehicles[:6]
    whole = simulate_env_ahead(base, tracked, None, 4.0)
    covered = simulate_env_ahead(base, tracked, None, 4.0, within=1e6)
    np.testing.assert_array_equal(whole[1], covered[1])


def test_ranged_oracle_errs_little_and_drops_far_vehicles() -> None:
    """150 m (the oracle recipe's range): futures within centimetres of the whole road's.

    Not exact: a vehicle dropped beyond the range can still reach a tracked one through a chain
    of leaders (IDM's interaction term falls off only with the square of the gap) or a MOBIL
    decision within 4 s. On these three seeded scenes the 95th percentile stays under 0.1 m and
    the worst is ≈ 1 m; ``benchmarks/results/oracle_range.json`` has the distribution over whole
    episodes (4 s: RMSE 0.17 m, 99th percentile 0.35 m, worst 3.5 m).
    """
    errors, dropped = [], []
    for seed in range(3):
        env = gym.make(
            "scalenet_sim/highway-interactive-fast-v0",
            predictor="oracle",
            vehicles_count=(40, 40),
            vehicles_density=(1.0, 1.0),
        )
        env.reset(seed=seed)
        for _ in range(3):
            env.step(1)
        base = env.unwrapped
        ego = base.vehicle
        near = [v for v in base.road.vehicles if abs(v.position[0] - ego.position[0]) < 50.0]
        _, exact = simulate_env_ahead(base, near, None, 4.0)
        _, ranged = simulate_env_ahead(base, near, None, 4.0, within=150.0)
        errors.append(np.linalg.norm(exact - ranged, axis=-1).ravel())
        anchors = np.array([v.position[0] for v in [*near, ego]])
        dropped.append(
            sum(np.abs(anchors - v.position[0]).min() > 150.0 for v in base.road.vehicles)
        )
    errors = np.concatenate(errors)
    assert np.percentile(errors, 95) < 0.1, np.percentile(errors, 95)
    assert errors.max() < 2.0, errors.max()
    assert min(dropped) > 0  # the ranged copy is smaller in every scene


def test_train_config_takes_the_oracle_range_only_for_the_oracle() -> None:
    config = rl_agent_config("dqn-pred-oracle-50k-g95rv")
    assert config.oracle_range == 150.0 and config.env_kwargs()["oracle_range"] == 150.0
    env = gym.make(config.env_id, **config.env_kwargs())
    assert find_wrapper(env).oracle_range == 150.0
    assert "oracle_range" not in rl_agent_config("dqn-pred-50k-g95rv").env_kwargs()
    with pytest.raises(ValueError, match="predictor 'oracle'"):
        TrainAgentConfig(
            algo="dqn", obs="graph+predictions", predictor="scalenet", oracle_range=150
        )
    with pytest.raises(ValueError, match="distance > 0"):
        TrainAgentConfig(algo="dqn", obs="graph+predictions", predictor="oracle", oracle_range=0)
    with pytest.raises(ValueError, match="finite"):
        TrainAgentConfig(
            algo="dqn", obs="graph+predictions", predictor="oracle", oracle_range=float("inf")
        )
    # a run recorded before the field: the whole road
    recorded = dict(rl_agent_config("dqn-pred-oracle-50k").__dict__)
    recorded.pop("oracle_range")
    assert TrainAgentConfig.from_dict(recorded).oracle_range is None
