"""``RandomDensity``: draw highway-env's traffic configuration at every reset."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["RandomDensity"]


def _range(name: str, value: tuple[float, float] | None, integer: bool) -> tuple | None:
    if value is None:
        return None
    if not isinstance(value, tuple | list) or len(value) != 2:
        raise ValueError(f"{name} must be a (lo, hi) pair; got {value!r}")
    lo, hi = value
    kind = int if integer else float
    if integer and not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{name} must be a pair of integers; got {value!r}")
    if not (0 < lo <= hi):
        raise ValueError(f"{name} must satisfy 0 < lo <= hi; got {value!r}")
    return kind(lo), kind(hi)


class RandomDensity(gym.Wrapper):
    """Draw ``vehicles_count`` and ``vehicles_density`` at every reset, before the scene is built.

    The draw uses the environment's own generator (``env.unwrapped.np_random``), seeded by
    ``reset(seed=...)``, so a seeded reset reproduces both the traffic draw and the scene. The
    drawn values are reported in ``info`` under the same keys.

    Args:
        env: a highway-env environment whose config has the keys being drawn.
        vehicles_count: inclusive integer range, or None to leave it alone.
        vehicles_density: float range, or None to leave it alone.
    """

    def __init__(
        self,
        env: gym.Env,
        vehicles_count: tuple[int, int] | None = (20, 60),
        vehicles_density: tuple[float, float] | None = (0.5, 2.5),
    ) -> None:
        super().__init__(env)
        self.vehicles_count = _range("vehicles_count", vehicles_count, integer=True)
        self.vehicles_density = _range("vehicles_density", vehicles_density, integer=False)
        config = getattr(env.unwrapped, "config", None)
        for key in ("vehicles_count", "vehicles_density"):
            if getattr(self, key) is not None and (config is None or key not in config):
                raise ValueError(
                    f"{type(env.unwrapped).__name__} has no {key!r} setting to randomise; "
                    f"highway-env honours it in highway, highway-fast and exit environments"
                )

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        """Draw the traffic, configure it, then reset the wrapped env."""
        base = self.env.unwrapped
        if seed is not None:
            gym.Env.reset(base, seed=seed)  # seed the env's generator before the draw
        rng = base.np_random
        drawn: dict[str, Any] = {}
        if self.vehicles_count is not None:
            drawn["vehicles_count"] = int(
                rng.integers(self.vehicles_count[0], self.vehicles_count[1] + 1)
            )
        if self.vehicles_density is not None:
            drawn["vehicles_density"] = float(rng.uniform(*self.vehicles_density))
        base.configure(drawn)
        # The generator is seeded already; resetting without a seed continues its stream.
        obs, info = self.env.reset(options=options)
        return obs, {**info, **drawn}
