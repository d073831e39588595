"""Videos of a policy acting in a (filtered) env, from the env's ``rgb_array`` frames.

``.mp4`` is written with imageio's FFmpeg plugin (imageio-ffmpeg brings the encoder, in the
``training`` extra), ``.gif`` with Pillow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .envs import make_env
from .evaluation import episode_steps
from .extras import require
from .policies import PolicySource

FORMATS = (".mp4", ".gif")


def check_video_path(path: str | Path) -> Path:
    out = Path(path)
    if out.suffix.lower() not in FORMATS:
        raise ValueError(f"video must end in one of {', '.join(FORMATS)}, got {str(out)!r}")
    return out


def record_video(
    source: PolicySource,
    path: str | Path,
    filter_name: str | None = None,
    episodes: int = 1,
    seed: int = 0,
    env_kwargs: dict | None = None,
    filter_kwargs: dict | None = None,
    max_steps: int | None = None,
    deterministic: bool = True,
) -> dict:
    """Render ``episodes`` episodes of ``source`` into ``path``; returns frames, fps, path.

    Filter and options default as in :func:`~safe_envs.agents.evaluation.evaluate`.
    """
    out = check_video_path(path)
    filter_name, env_kwargs, filter_kwargs = source.deployment(
        filter_name, env_kwargs, filter_kwargs
    )
    env = make_env(
        source.env_id,
        filter_name,
        env_kwargs,
        filter_kwargs,
        render_mode="rgb_array",
        goal_observation=source.goal_observation,
    )
    frames: list[np.ndarray] = []
    try:
        policy = source.bind(env, seed)
        fps = int(env.metadata.get("render_fps", 30))

        def frame() -> None:
            frames.append(np.asarray(env.render()))

        with source.acting():
            for k in range(int(episodes)):
                for _ in episode_steps(env, policy, seed + k, deterministic, max_steps, frame):
                    frame()
    finally:
        env.close()
    write_video(frames, out, fps)
    return {"path": str(out), "frames": len(frames), "fps": fps}


def write_video(frames: list[np.ndarray], path: Path, fps: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = [np.ascontiguousarray(f[..., :3], dtype=np.uint8) for f in frames]
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=1000 / fps, loop=0)
        return
    require("imageio", "writing .mp4 (or write a .gif)")
    require("imageio_ffmpeg", "writing .mp4 (or write a .gif)")
    import imageio.v2 as imageio

    imageio.mimwrite(path, frames, fps=fps, macro_block_size=1)
