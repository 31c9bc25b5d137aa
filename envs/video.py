"""Write short clips of a registered env with the predictions drawn (``scalenet-sim render``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["record_clip", "write_clip"]


def record_clip(
    env_id: str, steps: int = 30, predictor: Any = "cv", seed: int = 0, config: dict | None = None
) -> list[np.ndarray]:
    """Frames of ``steps`` idle steps of ``env_id`` (a ``scalenet_sim/...`` id) with predictions."""
    import gymnasium as gym

    import scalenet_sim  # noqa: F401  (registers the ids)

    env_id = env_id if env_id.startswith("scalenet_sim/") else f"scalenet_sim/{env_id}"
    env = gym.make(env_id, predictor=predictor, render_mode="rgb_array", config=config)
    env.reset(seed=seed)
    frames = [env.render()]
    idle = 1 if env.action_space.__class__.__name__ == "Discrete" else None
    for _ in range(steps):
        action = idle if idle is not None else env.action_space.sample()
        _, _, terminated, truncated, _ = env.step(action)
        frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    return frames


def write_clip(frames: list[np.ndarray], path: str | os.PathLike[str], fps: int = 4) -> Path:
    """Write frames as ``.gif`` (Pillow) or ``.mp4`` (imageio + ffmpeg); never overwrites."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; choose another file name")
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(
            path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
        )
    elif suffix == ".mp4":
        try:
            import imageio.v2 as imageio
        except ImportError:
            raise ValueError(
                "writing .mp4 needs the video extra: pip install 'scalenet-sim[video]'"
            ) from None
        imageio.mimwrite(path, frames, fps=fps, macro_block_size=1)
    else:
        raise ValueError(f"{path}: the clip must be a .gif or .mp4 file")
    return path
