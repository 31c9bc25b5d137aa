"""Generation with the real highway-env: the 0.5 s grid, determinism, splits, resuming."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scalenet_sim.data import load_rollout, scene_windows
from scalenet_sim.data.generate import GenerationConfig, generate_dataset, rollout_highway

pytestmark = pytest.mark.slow

SMALL = dict(duration=8.0, vehicles_count=(8, 12), vehicles_density=(1.0, 2.0), lanes_count=(2, 3))


def test_rollout_frames_lie_on_the_simulators_half_second_grid() -> None:
    for frequency in (10, 20):
        rollout = rollout_highway(GenerationConfig(simulation_frequency=frequency, **SMALL), 0)
        # The simulator's own clock (frames / simulation_frequency) at every recorded frame.
        np.testing.assert_allclose(rollout.time, np.arange(17) * 0.5)
        # Recorded velocities agree with the displacement between frames (IDM accelerations are
        # at most a few m/s², so the mismatch over 0.5 s stays well under a metre).
        both = rollout.valid[1:] & rollout.valid[:-1] & ~rollout.crashed[1:]
        step = rollout.states[1:, :, :2] - rollout.states[:-1, :, :2]
        mean_velocity = 0.5 * (rollout.states[1:, :, 2:4] + rollout.states[:-1, :, 2:4])
        mismatch = np.linalg.norm(step - 0.5 * mean_velocity, axis=-1)[both]
        assert np.percentile(mismatch, 95) < 0.3
        assert len(scene_windows(rollout)) > 0


def test_congested_rollouts_are_slow() -> None:
    config = GenerationConfig(congested_fraction=1.0, congested_speed=(4.0, 8.0), **SMALL)
    rollout = rollout_highway(config, 1)
    speeds = np.linalg.norm(rollout.states[-1, :, 2:4], axis=-1)[rollout.valid[-1]]
    assert rollout.source["traffic"]["congested"] and np.median(speeds) < 9.0


def test_dataset_is_deterministic_split_by_seed_and_resumable(tmp_path) -> None:
    import gymnasium as gym
    from highway_env.vehicle.behavior import IDMVehicle

    # Building an intersection env changes IDMVehicle's class constants in this process (a
    # highway-env side effect); generation must not depend on it.
    gym.make("intersection-v0").reset(seed=0)
    assert IDMVehicle.DISTANCE_WANTED == 7
    config = GenerationConfig(rollouts=5, seed=100, **SMALL)
    one = generate_dataset(config, tmp_path / "one", workers=1, progress=False)
    two = generate_dataset(config, tmp_path / "two", workers=2, progress=False)
    seeds = [s for split in one["splits"].values() for s in split["seeds"]]
    assert sorted(seeds) == list(range(100, 105))  # every rollout in exactly one split
    assert [one["splits"][s]["seeds"] for s in one["splits"]] == [[100, 101, 102, 103], [], [104]]
    for path in sorted((tmp_path / "one" / "rollouts").rglob("*.npz")):
        a = load_rollout(path)
        b = load_rollout(tmp_path / "two" / path.relative_to(tmp_path / "one"))
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.valid, b.valid)
    assert one["splits"] == two["splits"]
    manifest = json.loads((tmp_path / "one" / "manifest.json").read_text())
    assert manifest["versions"]["highway-env"] and manifest["config"]["rollouts"] == 5
    # Resuming: a missing rollout is simulated again, the others are kept as they are.
    victim = tmp_path / "one" / "rollouts" / "train" / "0000101.npz"
    kept = tmp_path / "one" / "rollouts" / "train" / "0000100.npz"
    before = kept.stat().st_mtime_ns
    victim.unlink()
    generate_dataset(config, tmp_path / "one", workers=1, progress=False)
    assert victim.exists() and kept.stat().st_mtime_ns == before
    # A different config in the same directory is refused, not mixed in.
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(GenerationConfig(rollouts=6, seed=100, **SMALL), tmp_path / "one")


def test_rollouts_draw_a_driver_population_from_the_mixture(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"traffic must name presets of envs.traffic"):
        GenerationConfig(traffic=("calm",), **SMALL)
    config = GenerationConfig(rollouts=4, seed=7, traffic=("default", "aggressive"), **SMALL)
    drawn = [rollout_highway(config, i).source["traffic"]["population"] for i in range(4)]
    assert set(drawn) <= {"default", "aggressive"} and len(set(drawn)) == 2
    # the same seed with highway-env's own drivers only: the population changes the traffic
    index = drawn.index("aggressive")
    plain = GenerationConfig(rollouts=4, seed=7, **SMALL)
    mixed_rollout, plain_rollout = rollout_highway(config, index), rollout_highway(plain, index)
    assert plain_rollout.source["traffic"]["population"] == "default"
    assert not np.array_equal(mixed_rollout.states, plain_rollout.states)
    manifest = generate_dataset(config, tmp_path / "mixed", progress=False)
    populations = {}
    for split in manifest["splits"].values():
        for name, count in split["populations"].items():
            populations[name] = populations.get(name, 0) + count
    assert populations == {name: drawn.count(name) for name in set(drawn)}
    assert manifest["populations"]["default"] is None  # highway-env's own drivers
    assert tuple(manifest["populations"]["aggressive"]["max_imposed_braking"]) == (3.0, 6.0)
    assert set(manifest["populations"]["aggressive"]) >= {"time_gap", "reaction_time", "name"}


def test_warm_up_drives_the_traffic_unrecorded_before_the_first_frame() -> None:
    # the same rollout with and without a warm-up: highway-v0 spawns nobody after the reset, so
    # the warmed-up rollout is the plain one's frames from the end of the warm-up on, exactly
    long = dict(SMALL, duration=10.0)
    plain = rollout_highway(GenerationConfig(**long), 2)
    warm = rollout_highway(GenerationConfig(warmup_s=2.0, **long), 2)
    assert warm.source["traffic"] == plain.source["traffic"]
    assert "warmup" not in plain.source
    assert warm.source["warmup"] == {"frames": 20, "removed_crashed_vehicles": 0}  # 2 s, 10 Hz
    assert not plain.crashed[4].any()  # nobody crashed in it (wrecks would leave the road)
    np.testing.assert_allclose(warm.time, 2.0 + np.arange(21) * 0.5)
    np.testing.assert_array_equal(warm.states[:17], plain.states[4:])
    np.testing.assert_array_equal(warm.valid[:17], plain.valid[4:])
    np.testing.assert_array_equal(warm.crashed[:17], plain.crashed[4:])
    # congested: the spawn transient crashes cars in the first 2 s; they leave with it, and the
    # others start where the plain rollout had them then
    plain = rollout_highway(GenerationConfig(congested_fraction=1.0, **long), 2)
    warm = rollout_highway(GenerationConfig(congested_fraction=1.0, warmup_s=2.0, **long), 2)
    wrecks = plain.crashed[4]
    assert wrecks.any() and warm.source["warmup"]["removed_crashed_vehicles"] == wrecks.sum()
    np.testing.assert_array_equal(warm.states[0], plain.states[4][~wrecks])
    assert not warm.crashed[0].any()


def test_vehicles_crashed_in_the_warm_up_leave_the_road(monkeypatch) -> None:
    import envs.highway

    plain = rollout_highway(GenerationConfig(**SMALL), 2)
    simulate = envs.highway.simulate_frames
    wrecked = []

    def crash_one(base, frames):  # the warm-up, then a crash of the second vehicle
        simulate(base, frames)
        if frames:
            base.road.vehicles[1].crashed = True
            wrecked.append(base.road.vehicles[1])

    monkeypatch.setattr(envs.highway, "simulate_frames", crash_one)
    warm = rollout_highway(GenerationConfig(warmup_s=1.0, **SMALL), 2)
    assert len(wrecked) == 1 and warm.source["warmup"]["removed_crashed_vehicles"] == 1
    assert warm.n_vehicles == plain.n_vehicles - 1  # every other vehicle is recorded
    assert not warm.crashed[0].any()


def test_warm_up_is_checked_and_old_manifests_resume_without_it(tmp_path) -> None:
    for bad in (-1.0, float("nan"), float("inf"), True, "5"):
        with pytest.raises(ValueError, match=r"warmup_s must be a number of seconds >= 0"):
            GenerationConfig(warmup_s=bad, **SMALL)
    config = GenerationConfig(rollouts=1, seed=3, **SMALL)
    generate_dataset(config, tmp_path, progress=False)
    # a manifest written before warmup_s existed: the same config, resumable
    manifest_path = tmp_path / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    del manifest["config"]["warmup_s"]
    manifest_path.write_text(json.dumps(manifest))
    generate_dataset(config, tmp_path, progress=False)
    assert json.loads(manifest_path.read_text())["config"]["warmup_s"] == 0.0
    # ... but not with a warm-up, which would mix two kinds of rollout in one dataset
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(GenerationConfig(rollouts=1, seed=3, warmup_s=5.0, **SMALL), tmp_path)
