"""agents.lattice: the committed trajectory planner, its audit protocol; IDM on a free road."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle

import agents
import scalenet_sim  # noqa: F401  (registers the ids)
from agents.lattice import CV_RMSE, LatticeConfig, TrajectoryPlanner, score_plans
from envs.wrapper import find_wrapper
from scalenet_sim.evaluation.audit import Decision, audit_decision, is_auditable

PREDICTORS = ("cv", "vlstm", "cslstm", "scalenet", "oracle")


def _env(agent: agents.Agent, **config) -> gym.Env:
    env = gym.make(
        "scalenet_sim/highway-v0",
        predictor=agent.predictor or "cv",
        config={**agent.env_config, **config},
    )
    agent.attach(env)
    return env


def _scene(
    agent: agents.Agent,
    speed: float,
    lanes: int = 1,
    lane: int = 0,
    others: tuple[tuple[int, float, float], ...] = (),
    policy_frequency: int = 1,
) -> tuple[gym.Env, dict, dict]:
    """The ego alone at ``speed`` in ``lane`` (s = 100 m); ``others``: (lane, gap [m], speed)."""
    env = _env(
        agent,
        lanes_count=lanes,
        vehicles_count=1,
        duration=20,
        policy_frequency=policy_frequency,
    )
    env.reset(seed=0)
    agent.reset(0)
    base = env.unwrapped
    ego, road = base.vehicle, base.road
    road.vehicles[:] = [ego]
    start = road.network.get_lane(("0", "1", lane))
    ego.position = start.position(100.0, 0.0)
    ego.heading = start.heading_at(100.0)
    ego.speed = speed
    ego.lane_index, ego.lane = ("0", "1", lane), start
    if hasattr(ego, "target_speed"):
        ego.target_speed = speed
        ego.target_lane_index = ego.lane_index
    for other_lane, gap, other_speed in others:
        where = road.network.get_lane(("0", "1", other_lane))
        road.vehicles.append(
            Vehicle(road, where.position(100.0 + gap, 0.0), where.heading_at(100.0), other_speed)
        )
    obs, info = find_wrapper(env).resync()
    return env, obs, info


# ---------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"comfort_brake": -1.0}, r"comfort_brake must be finite and >= 0; got -1.0"),
        ({"horizon": float("nan")}, r"horizon must be finite"),
        ({"horizon": 0.0}, r"horizon must be > 0"),
        ({"emergency_brake": 3.0}, r"emergency_brake \(3.0\) must exceed comfort_brake \(3.5\)"),
        ({"accelerations": (-5.0, 0.0)}, r"must not brake harder than comfort_brake"),
        ({"accelerations": ()}, r"accelerations must be a non-empty tuple"),
        ({"latency": 5.0}, r"latency \(5.0 s\) must be shorter than the horizon"),
        ({"rmse": (1.0, 2.0)}, r"rmse must be None or 4 finite values"),
        ({"rmse_gain": True}, r"rmse_gain must be a number"),
    ],
)
def test_config_refuses_bad_values_naming_the_field(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LatticeConfig(**kwargs)


def test_lattice_agents_are_registered_with_their_predictor_and_continuous_actions() -> None:
    for predictor in PREDICTORS:
        agent = agents.load(f"lattice-{predictor}")
        assert isinstance(agent, TrajectoryPlanner)
        assert agent.name == f"lattice-{predictor}" and agent.predictor == predictor
        action = agent.env_config["action"]
        assert action["type"] == "ContinuousAction"
        assert action["acceleration_range"][0] <= -agent.config.emergency_brake
        assert is_auditable(agent)
    config = LatticeConfig(comfort_brake=3.0)
    assert agents.load("lattice-cv", config=config).config.comfort_brake == 3.0


def test_planner_refuses_an_env_with_meta_actions() -> None:
    env = gym.make("scalenet_sim/highway-v0", predictor="cv")
    with pytest.raises(TypeError, match="ContinuousAction"):
        TrajectoryPlanner("cv").attach(env)
    env.close()


# ---------------------------------------------------------------------- margins


def test_margins_grow_with_the_predictors_recorded_rmse_and_k_zero_equalises_them() -> None:
    times = np.array([0.0, 1.0, 2.5, 4.0])
    margins = {}
    for predictor in ("cv", "scalenet", "oracle"):
        agent = TrajectoryPlanner(predictor)
        env = _env(agent, vehicles_count=1, duration=2)
        margins[predictor] = agent.margins(times)[0]
        if predictor == "scalenet":  # the checkpoint's validation RMSE, per horizon
            rmse = find_wrapper(env).predictor.info.metadata["val"]["rmse"]
            assert agent.rmse == pytest.approx([rmse[f"{h}s"] for h in (1, 2, 3, 4)])
            base_only = agent.margins(times, gain=0.0)[0]
            base = LatticeConfig().base_length_margin
            assert base_only == pytest.approx(np.full(times.size, base))
        env.close()
    base = LatticeConfig().base_length_margin
    np.testing.assert_allclose(margins["oracle"], base)
    np.testing.assert_allclose(
        margins["cv"], base + np.array([0.0, CV_RMSE[0], (CV_RMSE[1] + CV_RMSE[2]) / 2, CV_RMSE[3]])
    )
    assert np.all(margins["cv"][1:] > margins["scalenet"][1:])
    assert np.all(margins["scalenet"][1:] > margins["oracle"][1:])
    flat = TrajectoryPlanner("cv", LatticeConfig(rmse_gain=0.0))
    assert flat.margins(times)[0] == pytest.approx(margins["oracle"])


def test_a_larger_rmse_makes_a_tight_plan_unsafe() -> None:
    """A plan ending 8 m (centres) behind a vehicle: safe with 1 m margins, not with CV's."""
    times = np.arange(41) * 0.1
    plan = np.zeros((1, times.size, 4))
    plan[0, :, 0] = 20.0 * times
    plan[0, :, 3] = 20.0
    other = np.zeros((1, times.size, 2))
    other[0, :, 0] = 88.0 + 0.0 * times  # stopped; the plan ends at x = 80
    config = LatticeConfig()
    verdicts = []
    for rmse in ((0.0,) * 4, CV_RMSE):
        agent = TrajectoryPlanner("cv", LatticeConfig(rmse=rmse))
        safe, cost, first = score_plans(
            plan, times, other, np.ones((1, times.size), bool), np.zeros(1),
            agent.margins(times), (5.0, 2.0), config,
        )  # fmt: skip
        verdicts.append((bool(safe[0]), float(cost[0]), float(first[0])))
    assert verdicts[0][0] and not verdicts[1][0]
    assert 3.0 < verdicts[1][2] <= 4.0 and verdicts[1][1] > verdicts[0][1] + config.w_conflict


# ---------------------------------------------------------------------- episodes and audits


def test_lattice_cv_drives_a_short_episode_and_records_auditable_decisions() -> None:
    agent = agents.load("lattice-cv")
    env = _env(agent, vehicles_count=10, duration=6)
    obs, info = env.reset(seed=3)
    agent.reset(3)
    assert type(env.unwrapped.vehicle) is Vehicle  # the ego follows the commands as they are
    steps = 0
    done = False
    while not done:
        action = agent.act(obs, info)
        assert env.action_space.contains(action)
        decisions = agent.pop_decisions()
        assert len(decisions) == 1 and agent.pop_decisions() == []
        decision = decisions[0]
        assert isinstance(decision, Decision)
        present = obs["node_mask"][1:].astype(bool)
        np.testing.assert_array_equal(decision.ids, info["slot_vehicle_ids"][1:][present])
        assert decision.times[0] == pytest.approx(decision.time)
        assert decision.times[-1] == pytest.approx(decision.time + 4.0)
        assert any(label.startswith("keep/") for label in decision.plans)
        assert "keep/-3.5" in decision.plans and "keep/-7.0" in decision.plans
        # the plans start at the ego, in the world frame
        ego = env.unwrapped.vehicle
        for plan in decision.plans.values():
            np.testing.assert_allclose(plan[0, :2], ego.position, atol=1e-9)
        # rescoring against the same predicted trajectories reproduces the decision's verdicts
        others, valid, _ = agent.others(obs, info, decision.times - decision.time)
        rescored = agent.rescore(decision, others, valid, rmse_gain=None)
        assert rescored.keys() == decision.predicted.keys()
        for label, score in decision.predicted.items():
            assert rescored[label].safe == score.safe, label
            assert rescored[label].cost == pytest.approx(score.cost, rel=1e-12), label
        assert audit_decision(decision, rescored).regret == pytest.approx(0.0, abs=1e-12) or (
            not decision.predicted[decision.chosen].safe
        )
        # the audit's default judges with the base margins, which are never wider
        judged = agent.rescore(decision, others, valid)
        for label, score in decision.predicted.items():
            assert judged[label].safe or not score.safe, label
        # an invalid point never conflicts
        blind = agent.rescore(decision, others, np.zeros_like(valid))
        assert all(score.safe for score in blind.values())
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        done = terminated or truncated
    assert steps >= 3
    agent.act(obs, info)
    agent.reset(0)
    assert agent.pop_decisions() == []
    env.close()


def test_a_committed_plan_is_what_the_ego_does() -> None:
    """On a free road the plan of the first decision is followed within 0.2 m for 2 s."""
    agent = TrajectoryPlanner("cv")
    env, obs, info = _scene(agent, speed=25.0, lanes=3, lane=1)
    action = agent.act(obs, info)
    first = agent.pop_decisions()[0]
    plan = first.plans[first.chosen]
    assert first.chosen.startswith("right/")  # keep right on a free road: a lane change
    base = env.unwrapped
    for _ in range(2):
        obs, _, _, _, info = env.step(action)
        action = agent.act(obs, info)
        k = int(np.argmin(np.abs(first.times - base.time - first.time)))
        error = np.linalg.norm(base.vehicle.position - plan[k, :2])
        assert error < 0.2, (base.time, error)
        assert abs(base.vehicle.speed - plan[k, 3]) < 0.05
    env.close()


def test_a_started_lane_change_is_not_aborted() -> None:
    agent = TrajectoryPlanner("cv")
    env, obs, info = _scene(agent, speed=25.0, lanes=2, lane=0)
    action = agent.act(obs, info)
    assert agent.pop_decisions()[0].chosen.startswith("right/")
    target = ("0", "1", 1)
    # a slow car appears ahead in the target lane: aborting would be the easy way out
    base = env.unwrapped
    lane = base.road.network.get_lane(target)
    obs, _, _, _, info = env.step(action)
    s, _ = lane.local_coordinates(base.vehicle.position)
    base.road.vehicles.append(Vehicle(base.road, lane.position(s + 45.0, 0.0), 0.0, 15.0))
    obs, info = find_wrapper(env).resync()
    changing_steps = 0
    for _ in range(8):
        _, offset = lane.local_coordinates(base.vehicle.position)
        if abs(offset) <= agent.config.lane_tolerance:
            break  # the change is over: a new one may start
        action = agent.act(obs, info)
        decision = agent.pop_decisions()[0]
        changing_steps += 1
        assert all(label.startswith("keep/") for label in decision.plans), decision.plans
        assert agent.last_choice["changing_lane"] and agent._target == target
        obs, _, terminated, _, info = env.step(action)
        assert not terminated
    assert changing_steps >= 1
    assert base.vehicle.lane_index == target
    assert abs(lane.local_coordinates(base.vehicle.position)[1]) <= agent.config.lane_tolerance
    env.close()


def test_comfort_braking_suffices_for_a_slower_leader() -> None:
    agent = TrajectoryPlanner("cv")
    env, obs, info = _scene(agent, speed=25.0, others=((0, 40.0, 15.0),))
    braked = False
    for _ in range(6):
        action = agent.act(obs, info)
        decision = agent.pop_decisions()[0]
        choice = agent.last_choice
        assert choice["safe"] and not choice["emergency"]
        assert decision.predicted["keep/-7.0"].safe  # emergency was safe too, and not needed
        accel = choice["commands"][0, 0]
        assert accel >= -agent.config.comfort_brake - 1e-9
        braked |= accel < -0.5
        obs, _, terminated, _, info = env.step(action)
        assert not terminated
    assert braked


def test_emergency_braking_only_when_no_comfort_plan_is_safe() -> None:
    agent = TrajectoryPlanner("cv")
    env, obs, info = _scene(agent, speed=20.0, others=((0, 45.0, 0.0),))  # a stopped car
    action = agent.act(obs, info)
    decision = agent.pop_decisions()[0]
    comfort = [label for label in decision.plans if not label.endswith("-7.0")]
    assert not any(decision.predicted[label].safe for label in comfort)
    assert decision.chosen == "keep/-7.0" and decision.predicted["keep/-7.0"].safe
    # latency: the first 0.2 s of the 1 s step still hold the committed plan's 0 m/s²
    assert agent.last_choice["commands"][0, 0] == pytest.approx(0.8 * -7.0)
    low, high = agent.env_config["action"]["acceleration_range"]
    assert low + (action[0] + 1.0) / 2.0 * (high - low) == pytest.approx(-5.6, abs=1e-5)
    for _ in range(4):
        obs, _, _, _, info = env.step(action)
        assert not env.unwrapped.vehicle.crashed
        action = agent.act(obs, info)
    assert env.unwrapped.vehicle.speed < 0.5
    env.close()


# ---------------------------------------------------------------------- IDM


@pytest.mark.parametrize("frequency", [1, 2])
def test_idm_reaches_the_top_set_point_on_a_free_road(frequency: int) -> None:
    agent = agents.load("idm")
    env, obs, info = _scene(agent, speed=20.0, lanes=3, lane=1, policy_frequency=frequency)
    base = env.unwrapped
    top = 0.0
    for _ in range(20 * frequency):
        obs, _, terminated, _, info = env.step(agent.act(obs, info))
        top = max(top, float(base.vehicle.speed))
        assert not terminated
    assert top >= 29.0, (frequency, top)
    env.close()


def test_lattice_agents_take_config_fields_as_parameters():
    agent = agents.load("lattice-cv", time_gap=0.8, comfort_brake=3.0)
    assert agent.config.time_gap == 0.8 and agent.config.comfort_brake == 3.0
    assert agent.config.emergency_brake == LatticeConfig().emergency_brake
    assert agent.predictor == "cv"
    with pytest.raises(ValueError, match=r"unknown parameter.*'time_gapp'.*time_gap"):
        agents.load("lattice-scalenet", time_gapp=1.0)
    with pytest.raises(ValueError, match="time_gap must be > 0"):
        agents.load("lattice-oracle", time_gap=0.0)
