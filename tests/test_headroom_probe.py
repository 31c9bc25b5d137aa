"""benchmarks/interaction_headroom.py: its neighbour slots hold the vehicles IDM/MOBIL react to."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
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
