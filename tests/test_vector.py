"""Batched prediction across vector envs: the same observations as the per-env wrapper."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import scalenet_sim  # noqa: F401  (registers the ids)
from envs import spec
from envs.highway import restore_vehicle_constants
from envs.vector import ScaleNetVecEnv, ScaleNetVectorObservation
from envs.wrapper import PENDING

# Tiny episodes (3 s at highway-v0's 1 Hz policy): ~10 steps cross several auto-resets.
CONFIG = {"vehicles_count": 6, "duration": 3, "lanes_count": 3}
STEPS = 10


@pytest.fixture(autouse=True)
def _fresh_vehicle_constants() -> None:
    """Subprocess envs start from highway-env's own class constants; so must in-process ones.

    highway-env's intersection envs rewrite IDMVehicle's constants for the whole process, so an
    earlier test in this process would otherwise make the in-process traffic differ.
    """
    restore_vehicle_constants()


def _make(predictor: str) -> gym.Env:
    return gym.make("scalenet_sim/highway-fast-v0", predictor=predictor, config=CONFIG)


def _assert_same(got: dict, expected: dict) -> None:
    assert got.keys() == expected.keys()
    for key in expected:
        if key == spec.PREDICTIONS:
            np.testing.assert_allclose(got[key], expected[key], rtol=1e-6, atol=1e-5)
        else:
            np.testing.assert_array_equal(got[key], expected[key], err_msg=key)


def _actions(n_envs: int) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 5, size=(STEPS, n_envs))


def _sb3_run(venv) -> list:
    venv.seed(3)
    out = [(venv.reset(), None)]
    for action in _actions(venv.num_envs):
        obs, _, dones, infos = venv.step(action)
        terminal = [info.get("terminal_observation") for info in infos]
        assert all(PENDING not in info for info in infos)
        out.append((obs, (dones.copy(), terminal)))
    venv.close()
    return out


def _compare_sb3(batched: list, per_env: list) -> int:
    ends = 0
    for (obs_b, extra_b), (obs_p, extra_p) in zip(batched, per_env, strict=True):
        _assert_same(obs_b, obs_p)
        if extra_b is None:
            continue
        np.testing.assert_array_equal(extra_b[0], extra_p[0])
        for terminal_b, terminal_p in zip(extra_b[1], extra_p[1], strict=True):
            if terminal_p is not None:
                ends += 1
                _assert_same(terminal_b, terminal_p)
    return ends


@pytest.mark.parametrize("predictor", ["cv", "scalenet"])
def test_sb3_dummy_vec_env_matches_the_per_env_wrapper(predictor: str) -> None:
    makers = [functools.partial(_make, predictor)] * 3
    per_env = _sb3_run(DummyVecEnv(makers))
    batched_env = ScaleNetVecEnv(DummyVecEnv(makers))
    batched = _sb3_run(batched_env)
    assert _compare_sb3(batched, per_env) >= 3  # auto-resets were crossed


def test_sb3_subproc_vec_env_matches_the_per_env_wrapper() -> None:
    makers = [functools.partial(_make, "scalenet")] * 2
    per_env = _sb3_run(DummyVecEnv(makers))
    batched = _sb3_run(ScaleNetVecEnv(SubprocVecEnv(makers)))
    assert _compare_sb3(batched, per_env) >= 2


def _gym_run(envs) -> list:
    obs, infos = envs.reset(seed=3)
    out = [(obs, None)]
    for action in _actions(envs.num_envs):
        obs, _, terminated, truncated, infos = envs.step(action)
        assert PENDING not in infos
        final = infos.get("final_obs")
        out.append((obs, (terminated | truncated, final)))
    envs.close()
    return out


@pytest.mark.parametrize("predictor", ["cv", "scalenet"])
@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_gymnasium_sync_vector_env_matches_the_per_env_wrapper(predictor: str, mode: str) -> None:
    makers = [functools.partial(_make, predictor)] * 2
    autoreset = gym.vector.AutoresetMode[mode.upper()]
    per_env = _gym_run(gym.vector.SyncVectorEnv(makers, autoreset_mode=autoreset))
    batched = _gym_run(
        ScaleNetVectorObservation(gym.vector.SyncVectorEnv(makers, autoreset_mode=autoreset))
    )
    ends = 0
    for (obs_b, extra_b), (obs_p, extra_p) in zip(batched, per_env, strict=True):
        _assert_same(obs_b, obs_p)
        if extra_b is None:
            continue
        np.testing.assert_array_equal(extra_b[0], extra_p[0])
        ends += int(extra_p[0].sum())
        if extra_p[1] is not None:
            for i in np.flatnonzero(extra_p[0]):
                _assert_same(extra_b[1][i], extra_p[1][i])
    assert ends >= 2


def test_oracle_cannot_be_deferred() -> None:
    with pytest.raises(ValueError, match="oracle"):
        ScaleNetVecEnv(DummyVecEnv([functools.partial(_make, "oracle")]))
