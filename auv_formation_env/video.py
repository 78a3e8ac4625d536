"""Record one episode of ``auv_formation_v0`` to a GIF or an MP4 file.

```python
from auv_formation_env import auv_formation_v0
from auv_formation_env.video import record_episode

env = auv_formation_v0.parallel_env(render_mode="rgb_array", max_cycles=200)
record_episode(env, policy=None, path="episode.mp4", seed=0)  # None: zero actions
```

MP4 frames are streamed to ffmpeg (``imageio-ffmpeg``, H.264) as they are rendered; GIF frames are
palette-quantised as they come and written when the episode ends. Either way the writer is closed in a
``finally`` block, so an episode interrupted by an exception or Ctrl-C still leaves a valid, shorter file
(a process killed with SIGKILL leaves an unfinished MP4).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ALLOWED_SUFFIXES", "record_episode"]

ALLOWED_SUFFIXES = (".gif", ".mp4")

Policy = Callable[[dict[str, np.ndarray], dict[str, dict]], dict[str, Any]]


class _GifWriter:
    """Collects palette images (1 byte per pixel) and saves an animated, looping GIF on close."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path = path
        self.duration_ms = max(int(round(1000.0 / fps)), 20)  # browsers clamp below 20 ms
        self.frames: list = []

    def append(self, frame: np.ndarray) -> None:
        from PIL import Image

        self.frames.append(Image.fromarray(frame).quantize(colors=255, method=Image.Quantize.FASTOCTREE))

    def close(self) -> None:
        if not self.frames:
            return
        first, rest = self.frames[0], self.frames[1:]
        first.save(
            self.path,
            format="GIF",
            save_all=True,
            append_images=rest,
            duration=self.duration_ms,
            loop=0,
            optimize=False,
            disposal=1,
        )
        self.frames = []


class _Mp4Writer:
    """Streams RGB frames to ffmpeg through imageio-ffmpeg (H.264, yuv420p)."""

    def __init__(self, path: Path, fps: float) -> None:
        import imageio.v2 as imageio

        # macro_block_size=2: yuv420p needs even sizes; 2 keeps any even render_size as it is
        self._writer = imageio.get_writer(
            path,
            format="FFMPEG",
            mode="I",
            fps=fps,
            codec="libx264",
            quality=8,
            pixelformat="yuv420p",
            macro_block_size=2,
        )

    def append(self, frame: np.ndarray) -> None:
        self._writer.append_data(frame)

    def close(self) -> None:
        self._writer.close()


def _check_env(env: Any) -> None:
    from pettingzoo import AECEnv

    if isinstance(env, AECEnv) or not hasattr(env, "possible_agents"):
        raise ValueError(
            "record_episode needs a parallel env, e.g. auv_formation_v0.parallel_env(render_mode='rgb_array'); "
            f"got {type(env).__name__}"
        )
    mode = getattr(env, "render_mode", None)
    if mode != "rgb_array":
        raise ValueError(f"record_episode needs an env created with render_mode='rgb_array', got render_mode={mode!r}")


def _set_camera(env: Any, camera: str | None) -> None:
    """Point the env's renderer (built by a first render if needed) at ``camera``; None leaves it."""
    if camera is None:
        return
    if getattr(env, "_renderer", None) is None:
        env.render()
    renderer = getattr(env, "_renderer", None)
    if renderer is None or not hasattr(renderer, "camera"):
        raise ValueError(f"camera={camera!r} needs an auv_formation_v0 env; {type(env).__name__} has no camera")
    renderer.camera = camera


def _frame(env: Any) -> np.ndarray:
    frame = env.render()
    if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[2] not in (3, 4):
        raise RuntimeError(f"env.render() must return an (H, W, 3) array in rgb_array mode, got {type(frame)}")
    return np.ascontiguousarray(frame[..., :3], dtype=np.uint8)


def record_episode(
    env: Any,
    policy: Policy | None = None,
    path: str | os.PathLike = "episode.gif",
    max_steps: int | None = None,
    fps: float | None = None,
    seed: int | None = None,
    camera: str | None = None,
) -> Path:
    """Run one episode of the parallel ``env`` and write its frames to ``path``; returns the Path.

    ``env``: a PettingZoo parallel env created with ``render_mode="rgb_array"`` (else ``ValueError``).
    ``policy(observations, infos) -> {agent: action}`` is called every step; None sends zero actions.
    ``path``: ".gif" or ".mp4" (case-insensitive; else ``ValueError``); parent folders are created.
    ``max_steps``: stop after this many steps even if the episode goes on (None: until it ends).
    ``fps``: frames per second of the file (None: ``env.metadata["render_fps"]``, else 10).
    ``seed``: passed to ``env.reset``. ``camera``: the renderer's camera, one of
    :data:`~auv_formation_env.auv_formation.rendering.CAMERAS` (None: the env's default, which keeps the
    path in view). The file holds 1 + (number of steps taken) frames: the reset
    state, then the state after each step.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in ALLOWED_SUFFIXES:
        raise ValueError(f"unsupported video suffix {path.suffix!r} for {str(path)!r}; allowed: {ALLOWED_SUFFIXES}")
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 0
    ):
        raise ValueError(f"max_steps must be a non-negative integer or None, got {max_steps!r}")
    if fps is None:
        fps = float(getattr(env, "metadata", {}).get("render_fps", 10) or 10)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    if policy is not None and not callable(policy):
        raise ValueError(f"policy must be callable as policy(observations, infos) or None, got {policy!r}")
    if camera is not None:
        from .auv_formation.rendering import check_camera

        check_camera(camera)
    _check_env(env)

    observations, infos = env.reset(seed=seed)
    _set_camera(env, camera)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = _GifWriter(path, fps) if suffix == ".gif" else _Mp4Writer(path, fps)
    try:
        writer.append(_frame(env))
        steps = 0
        while env.agents and (max_steps is None or steps < max_steps):
            if policy is None:
                actions = {a: np.zeros(env.action_space(a).shape, dtype=env.action_space(a).dtype) for a in env.agents}
            else:
                actions = policy(observations, infos)
            observations, _, _, _, infos = env.step(actions)
            steps += 1
            writer.append(_frame(env))
    finally:
        writer.close()
    return path
