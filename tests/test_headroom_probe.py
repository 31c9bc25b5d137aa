"""benchmarks/interaction_headroom.py: its neighbour slots hold the vehicles IDM/MOBIL react to."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "interaction_headroom.py"


def _probe_module():
    spec = importlib.util.spec_from_file_location("interaction_headroom", PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_neighbour_slots_hold_the_nearest_vehicle_per_lane_and_side() -> None:
    probe = _probe_module()
    t = 8
    # slot: 0 ego, 1 target, 2 leader, 3 far leader, 4 left ahead, 5 right behind, 6 two lanes off
    positions = [(-30, 0), (0, 0), (20, 0), (40, 0), (10, -4), (-15, 4), (5, 8)]
    states = torch.zeros(1, t, len(positions), 5, dtype=torch.float64)
    for j, (x, y) in enumerate(positions):
        states[0, :, j, 0] = x + torch.arange(t) * 2.0 - 0.1 * j * (t - 1 - torch.arange(t))
        states[0, :, j, 1] = y
        states[0, :, j, 2] = 4.0 + 2 * j
    valid = torch.ones(1, t, len(positions), dtype=torch.bool)
    valid[0, 3, 5] = False  # the right follower is unseen at history step 3
    out = probe.neighbour_features(states, valid, torch.tensor([0]), torch.tensor([1]))[0]
    per_slot = 1 + 4 * len(probe.PROBE_STEPS)
    slots = out.reshape(6, per_slot).numpy()
    present = slots[:, 0]
    # (own ahead, own behind, left ahead, left behind, right ahead, right behind)
    np.testing.assert_array_equal(present, [1, 1, 1, 0, 0, 1])
    last = states[0, -1]
    np.testing.assert_allclose(slots[0, 1:5], (last[2, :4] - last[1, :4]).numpy())  # not slot 3
    np.testing.assert_allclose(slots[1, 1:5], (last[0, :4] - last[1, :4]).numpy())  # the ego
    np.testing.assert_allclose(slots[2, 1:5], (last[4, :4] - last[1, :4]).numpy())
    np.testing.assert_allclose(slots[5, 1:5], (last[5, :4] - last[1, :4]).numpy())
    assert not slots[[3, 4]].any()  # absent slots are zero; slot 6 (two lanes off) is ignored
    step3 = 1 + 4 * probe.PROBE_STEPS.index(3)
    assert not slots[5, step3 : step3 + 4].any()  # unseen at that step: zero
    step5 = 1 + 4 * probe.PROBE_STEPS.index(5)
    s5 = states[0, 5]
    np.testing.assert_allclose(slots[5, step5 : step5 + 4], (s5[5, :4] - s5[1, :4]).numpy())


def test_test_data_takes_name_equals_directory() -> None:
    probe = _probe_module()
    assert probe.named_dataset("aggressive=data/heldout-aggressive") == (
        "aggressive",
        Path("data/heldout-aggressive"),
    )
    for bad in ("data/heldout-aggressive", "=data/x", "aggressive="):
        with pytest.raises(argparse.ArgumentTypeError, match="expected NAME=DIR"):
            probe.named_dataset(bad)


def test_bad_test_data_is_refused_before_any_work(monkeypatch, tmp_path) -> None:
    probe = _probe_module()
    out = tmp_path / "report.json"
    argv = ["interaction_headroom.py", "--data", str(tmp_path), "--out", str(out)]
    cases = {
        "no such dataset directory": ["--test-data", f"x={tmp_path / 'missing'}"],
        "must be distinct": ["--test-data", f"x={tmp_path}", "--test-data", f"x={tmp_path}"],
        "not 'test'": ["--test-data", f"test={tmp_path}"],
    }
    for message, extra in cases.items():
        monkeypatch.setattr(sys, "argv", argv + extra)
        with pytest.raises(SystemExit, match=message):
            probe.main()
    assert not out.exists()
