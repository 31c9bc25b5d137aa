"""Shared fixtures: small synthetic scenes on a straight multi-lane road."""

from __future__ import annotations

import numpy as np
import pytest
import torch

T = 8
DT = 0.5


def highway_scene(
    rng: np.random.Generator, n: int, steps: int = T, spread: float = 40.0
) -> tuple[np.ndarray, np.ndarray]:
    """``states[T, n, 5]``, ``valid[T, n]``: n vehicles on 4 lanes at 15–30 m/s, ego in slot 0.

    Vehicles drive at constant velocity with small lateral drift; headings follow velocities.
    """
    x0 = rng.uniform(-spread, spread, n)
    x0[0] = 0.0
    y0 = rng.integers(0, 4, n) * 4.0
    vx = rng.uniform(15, 30, n)
    vy = rng.uniform(-0.5, 0.5, n)
    t = np.arange(steps) * DT
    states = np.zeros((steps, n, 5))
    states[..., 0] = x0 + vx * t[:, None]
    states[..., 1] = y0 + vy * t[:, None]
    states[..., 2] = vx
    states[..., 3] = vy
    states[..., 4] = np.arctan2(vy, vx)
    return states, np.ones((steps, n), dtype=bool)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(autouse=True)
def _seed_torch() -> None:
    torch.manual_seed(0)
