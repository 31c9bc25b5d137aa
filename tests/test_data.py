"""scalenet_sim.data: rollout format, windows and labels, NGSIM reader, generation config."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scalenet_sim.data import (
    LCL,
    LCR,
    LK,
    Rollout,
    extract_scene,
    load_rollout,
    save_rollout,
    scene_windows,
)
from scalenet_sim.data.generate import GenerationConfig
from scalenet_sim.data.ngsim import FEET, read_ngsim


def _rollout(n_frames: int = 20) -> Rollout:
    """Three vehicles on a 3-lane road; vehicle 1 changes left at frame 12, vehicle 2 right."""
    t = np.arange(n_frames) * 0.5
    states = np.zeros((n_frames, 4, 5), dtype=np.float32)
    lane = np.zeros((n_frames, 4), dtype=np.int16)
    for v, (x0, speed, lane0) in enumerate([(0, 20, 1), (10, 20, 1), (-10, 22, 1), (500, 20, 0)]):
        states[:, v, 0] = x0 + speed * t
        states[:, v, 2] = speed
        lane[:, v] = lane0
    lane[12:, 1] = 0  # left
    lane[12:, 2] = 2  # right
    states[..., 1] = lane * 4.0
    valid = np.ones((n_frames, 4), dtype=bool)
    return Rollout(states, valid, lane, np.zeros_like(valid), t, seed=7, source={"env": "x"})


def test_rollout_round_trip_and_no_overwrite(tmp_path) -> None:
    rollout = _rollout()
    path = save_rollout(rollout, tmp_path / "r.npz")
    loaded = load_rollout(path)
    for name in ("states", "valid", "lane", "crashed", "time"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(rollout, name))
    assert loaded.seed == 7 and loaded.source == {"env": "x"}
    with pytest.raises(FileExistsError, match="never overwritten"):
        save_rollout(rollout, path)
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(ValueError, match=r"bad\.npz: not a readable rollout"):
        load_rollout(tmp_path / "bad.npz")


def test_rollout_shapes_are_checked() -> None:
    r = _rollout()
    with pytest.raises(ValueError, match=r"Rollout.lane must have shape \(20, 4\)"):
        Rollout(r.states, r.valid, r.lane[:, :2], r.crashed, r.time)


def test_manoeuvre_labels_on_constructed_lane_changes() -> None:
    windows = scene_windows(_rollout(24), history=8, future=8, radius=50.0)
    by_key = {
        (int(s), int(c)): int(m)
        for s, c, m in zip(windows.start, windows.centre, windows.maneuver, strict=True)
    }
    # Window starting at 0: last history frame 7 (lane 1), last future frame 15 (after change).
    assert by_key[(0, 1)] == LCL and by_key[(0, 2)] == LCR and by_key[(0, 0)] == LK
    # Window starting at 4: history ends at 11, just before the change at 12 -> still a change.
    assert by_key[(4, 1)] == LCL and by_key[(4, 2)] == LCR and by_key[(4, 0)] == LK
    # Window starting at 5: history ends at 12, already in the new lane -> lane keeping.
    assert by_key[(5, 1)] == LK and by_key[(5, 2)] == LK
    assert not windows.crash.any()
    # The far vehicle (500 m ahead) is a centre of its own one-vehicle scenes.
    assert set(windows.n_vehicles[windows.centre == 3].tolist()) == {1}
    assert set(windows.n_vehicles[windows.centre == 0].tolist()) == {3}


def test_crash_windows_are_labelled() -> None:
    rollout = _rollout()
    crashed = rollout.crashed.copy()
    crashed[10:, 2] = True
    windows = scene_windows(
        Rollout(rollout.states, rollout.valid, rollout.lane, crashed, rollout.time)
    )
    assert 2 not in windows.centre[windows.start <= 10].tolist()  # a crashed vehicle is no centre
    # Windows of vehicle 0 that contain frame 10 and have vehicle 2 in the scene: crash.
    mask = windows.centre == 0
    assert windows.crash[mask].tolist() == [s + 15 >= 10 for s in windows.start[mask].tolist()]


def test_extract_scene() -> None:
    states, valid, ego = extract_scene(_rollout(), start=2, centre=1, radius=50.0)
    assert states.shape == (16, 3, 5) and valid.all() and ego == 1
    np.testing.assert_allclose(states[0, ego, 0], 10 + 20 * 1.0)


def _write_ngsim(path, rows, header=None) -> None:
    header = header or [
        "Vehicle_ID",
        "Frame_ID",
        "Total_Frames",
        "Global_Time",
        "Local_X",
        "Local_Y",
        "v_Length",
        "v_Width",
        "v_Vel",
        "v_Acc",
        "Lane_ID",
    ]
    lines = [",".join(header)] + [",".join(str(v) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")


def _ngsim_rows():
    rows = []
    for frame in range(100, 221):  # 12 s at 10 Hz
        t = (frame - 100) * 0.1
        # Vehicle 1: 40 ft/s straight in lane 2 (Local_X 18 ft). Vehicle 2: 30 ft/s, drifts right.
        rows.append([1, frame, 121, 0, 18.0, 100 + 40 * t, 15, 6, 40, 0, 2])
        lateral = 18.0 + (12.0 * min(max(t - 4.0, 0.0), 2.0) / 2.0)
        lane = 2 if lateral < 24 else 3
        rows.append([2, frame, 121, 0, lateral, 50 + 30 * t, 15, 6, 30, 0, lane])
    rows.append(rows[0])  # a duplicate row
    return rows


def test_ngsim_reader_converts_units_grid_and_velocities(tmp_path) -> None:
    path = tmp_path / "trajectories.csv"
    _write_ngsim(path, _ngsim_rows())
    (rollout,) = read_ngsim(path, segment=60.0)
    assert rollout.states.shape == (25, 2, 5)  # frames 100, 105, ..., 220
    np.testing.assert_allclose(np.diff(rollout.time), 0.5)
    assert rollout.valid.all()
    # Metres: x along the road from Local_Y, y across it from Local_X.
    np.testing.assert_allclose(rollout.states[0, 0, :2], [100 * FEET, 18 * FEET], rtol=1e-6)
    np.testing.assert_allclose(rollout.states[4, 0, 0], (100 + 40 * 2.0) * FEET, rtol=1e-6)
    # Velocity from positions, heading from velocity.
    np.testing.assert_allclose(rollout.states[:, 0, 2], 40 * FEET, rtol=1e-5)
    np.testing.assert_allclose(rollout.states[:, 0, 3:], 0.0, atol=1e-6)
    changing = rollout.states[10, 1]  # t = 5 s, mid lane change: 6 ft/s to the right
    np.testing.assert_allclose(changing[3], 6 * FEET, rtol=1e-4)
    np.testing.assert_allclose(changing[4], math.atan2(6, 30), rtol=1e-4)
    # Lane ids carried: vehicle 2 changes right.
    assert rollout.lane[0, 1] == 2 and rollout.lane[-1, 1] == 3
    windows = scene_windows(rollout)
    assert LCR in windows.maneuver[windows.centre == 1].tolist()


def test_ngsim_segments(tmp_path) -> None:
    path = tmp_path / "t.csv"
    _write_ngsim(path, _ngsim_rows())
    parts = read_ngsim(path, segment=8.0)
    assert [p.n_frames for p in parts] == [16, 9]
    assert parts[1].time[0] == pytest.approx(8.0)


def test_ngsim_bad_input_is_named(tmp_path) -> None:
    path = tmp_path / "t.csv"
    _write_ngsim(
        path,
        [[1, 100, 0, 0, 1.0, 2.0]],
        header=["Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y"],
    )
    with pytest.raises(ValueError, match=r"t.csv: missing NGSIM column\(s\) \['Lane_ID'\]"):
        read_ngsim(path)
    rows = _ngsim_rows()[:3]
    rows[1][5] = "abc"
    _write_ngsim(path, rows)
    with pytest.raises(ValueError, match=r"line 3, column 'Local_Y': expected a number, got 'abc'"):
        read_ngsim(path)
    path.write_text("")
    with pytest.raises(ValueError, match="empty file"):
        read_ngsim(path)


def test_generation_config_refuses_off_grid_timing() -> None:
    with pytest.raises(ValueError, match=r"simulation_frequency must be an even .* 7/15 s"):
        GenerationConfig(simulation_frequency=15)
    with pytest.raises(ValueError, match=r"env_id must be one of"):
        GenerationConfig(env_id="parking-v0")
    with pytest.raises(ValueError, match=r"split must be 3 fractions"):
        GenerationConfig(split=(0.5, 0.5, 0.5))


def test_splits_are_disjoint_and_cover_every_rollout() -> None:
    config = GenerationConfig(rollouts=23)
    splits = [config.split_of(i) for i in range(23)]
    assert splits.count("train") == 18 and splits.count("val") == 2 and splits.count("test") == 3
    assert splits == sorted(splits, key=["train", "val", "test"].index)


def test_import_ngsim_into_a_dataset_split_and_train_on_it(tmp_path) -> None:
    from scalenet_sim.cli import main
    from scalenet_sim.training import WindowDataset

    csv_path = tmp_path / "i80-3.csv"
    _write_ngsim(csv_path, _ngsim_rows())
    assert (
        main(
            [
                "import-ngsim",
                str(csv_path),
                "--out",
                str(tmp_path / "ds"),
                "--split",
                "test",
                "--segment",
                "60",
            ]
        )
        == 0
    )
    dataset = WindowDataset(tmp_path / "ds", "test")
    assert len(dataset) > 0 and dataset[0][0].shape[0] == 16
    # Importing the same file again is refused: nothing is overwritten.
    assert (
        main(["import-ngsim", str(csv_path), "--out", str(tmp_path / "ds"), "--split", "test"]) == 2
    )
