"""Registration: ids derived from the installed highway-env; frequencies that cannot freeze."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import pytest

import scalenet_sim  # noqa: F401
from envs.registration import fit_simulation_frequency
from scalenet_sim.gym_ids import REFUSED, SCENARIO_IDS, highway_env_scenarios


def test_the_source_reader_agrees_with_the_live_registry() -> None:
    from_source = highway_env_scenarios(live=False)
    live = highway_env_scenarios(live=True)
    assert from_source == live
    assert "highway-v0" in {s.id for s in live}


def test_registering_does_not_import_highway_env() -> None:
    code = (
        "import sys, gymnasium as gym, scalenet_sim.gym_ids as r; r.register_envs(); "
        "assert 'scalenet_sim/highway-v0' in gym.registry; "
        "print('highway_env' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_a_refused_scenario_says_why_at_make_and_in_sweeps() -> None:
    assert "parking-v0" in REFUSED and "intersection-multi-agent-v0" in REFUSED
    with pytest.raises(gym.error.Error, match=r"parking-v0 is not available.*no moving traffic"):
        gym.make("scalenet_sim/parking-v0")
    from scalenet_sim.evaluation.config import normalize_env_id

    with pytest.raises(ValueError, match=r"not wrapped.*multi-agent"):
        normalize_env_id("scalenet_sim/intersection-multi-agent-v1")
    with pytest.raises(ValueError, match=r"one of .*highway-v0") as error:
        normalize_env_id("no-such-v0")
    assert "parking-v0" not in str(error.value)


def test_a_new_release_scenario_is_wrapped(monkeypatch: pytest.MonkeyPatch) -> None:
    import scalenet_sim.gym_ids as registration

    fake = registration.HighwayScenario("brand-new-v0", "highway_env.envs.new_env:NewEnv", False)
    assert registration.scenario_refusal(fake) is None
    multi = registration.HighwayScenario("x-v0", "highway_env.envs.new_env:NewEnv", True)
    assert "multi-agent" in registration.scenario_refusal(multi)
    assert "highway-v0" in SCENARIO_IDS and "random-road-v0" not in SCENARIO_IDS


@pytest.mark.parametrize(
    ("policy", "user", "expected"),
    [
        (1, {}, 10),
        (2, {}, 10),
        (5, {}, 10),
        (10, {}, 10),
        (15, {}, 30),
        (4, {}, 12),
        (3, {}, 12),
        (0.5, {}, 10),
        (20, {}, 20),
    ],
)
def test_the_default_simulation_frequency_is_raised_to_whole_frames(
    policy: float, user: dict, expected: int
) -> None:
    config = fit_simulation_frequency(
        {"policy_frequency": policy, "simulation_frequency": 10}, {"policy_frequency": policy}
    )
    assert config["simulation_frequency"] == expected
    frames = config["simulation_frequency"] / policy
    assert frames == int(frames) >= 1


def test_a_chosen_simulation_frequency_that_cannot_fit_is_refused_with_the_numbers() -> None:
    with pytest.raises(ValueError, match=r"policy_frequency 15 Hz does not divide .* 10 Hz.*= 0"):
        fit_simulation_frequency(
            {"policy_frequency": 15, "simulation_frequency": 10}, {"simulation_frequency": 10}
        )
    with pytest.raises(ValueError, match=r"policy_frequency 0.3 Hz"):
        fit_simulation_frequency({"policy_frequency": 0.3, "simulation_frequency": 10}, {})
    with pytest.raises(ValueError, match=r"policy_frequency must be a positive number"):
        fit_simulation_frequency({"policy_frequency": 0, "simulation_frequency": 10}, {})


@pytest.mark.slow
def test_a_fast_policy_moves_the_ego_instead_of_freezing_the_world() -> None:
    env = gym.make(
        "scalenet_sim/highway-v0",
        predictor="cv",
        config={"policy_frequency": 15, "vehicles_count": 5},
    )
    assert env.unwrapped.config["simulation_frequency"] == 30
    env.reset(seed=0)
    start = float(env.unwrapped.vehicle.position[0])
    for _ in range(5):
        env.step(1)
    assert float(env.unwrapped.vehicle.position[0]) > start + 5 * 20 / 15 * 0.5
    env.close()
    with pytest.raises(ValueError, match=r"does not divide"):
        gym.make(
            "scalenet_sim/highway-v0",
            config={"policy_frequency": 15, "simulation_frequency": 10},
        )
    # a config changed after make is checked at reset
    env = gym.make("scalenet_sim/highway-v0", predictor="cv", config={"vehicles_count": 5})
    env.unwrapped.configure({"policy_frequency": 15})
    with pytest.raises(ValueError, match=r"policy_frequency 15 Hz does not divide"):
        env.reset(seed=0)
    env.close()
