"""Synthetic clips shared by the video tests, rendered once per test process.

Each clip is a Go2 kinematic reference gait at a stride frequency off the GaitSpec defaults
(so nothing can pass by echoing the defaults), 4 s at 30 fps, 320x240. `clip(name)` renders
on first use into one temporary directory and returns (video path, ground truth dict).
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

# name: (gait, stride_hz, camera mode). bound_static runs at 2.5 Hz = 12 frames per stride at
# 30 fps, so uniform sampling with K=10 over its 120 frames hits one phase of every stride.
CLIPS = {
    "trot": ("trot", 2.8, "static"),
    "pace": ("pace", 2.2, "static"),
    "bound": ("bound", 2.5, "static"),
    "pronk": ("pronk", 2.1, "static"),
    "trot_pan": ("trot", 2.3, "pan"),
    "pace_pan": ("pace", 2.6, "pan"),
    "bound_pan": ("bound", 2.2, "pan"),
    "pronk_pan": ("pronk", 1.8, "pan"),
}
SECONDS = 4.0
FPS = 30.0


@functools.lru_cache(maxsize=1)
def clip_dir() -> Path:
    d = Path(tempfile.mkdtemp(prefix="maroesl_video_tests_"))
    atexit.register(shutil.rmtree, d, ignore_errors=True)
    return d


@functools.lru_cache(maxsize=None)
def clip(name: str) -> tuple[Path, dict]:
    from maroesl_jax.evaluation import demo_clips as dc

    gait, hz, mode = CLIPS[name]
    path = clip_dir() / f"{name}.mp4"
    truth = dc.render_demo_clip(
        dc.demo_spec(gait, stride_hz=hz),
        path,
        render=dc.RenderConfig(seconds=SECONDS, fps=FPS),
        camera=dc.CameraConfig(mode=mode),
        seed=len(name),
    )
    return path, truth


def write_frames(path: Path, frames, fps: float = 30.0, codec: str = "MJPG") -> Path:
    w = cv2.VideoWriter(
        str(path),
        cv2.VideoWriter_fourcc(*codec),
        fps,
        (frames[0].shape[1], frames[0].shape[0]),
        isColor=frames[0].ndim == 3,
    )
    assert w.isOpened()
    for f in frames:
        w.write(f)
    w.release()
    return path


def moving_square_frames(n: int = 40, size=(160, 120), step: float = 2.0, seed: int = 0):
    """A textured square sliding right over a textured background: flow has something to see."""
    rng = np.random.default_rng(seed)
    w, h = size
    bg = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (0, 0), 2)
    patch = cv2.GaussianBlur(rng.integers(0, 255, (30, 30, 3), dtype=np.uint8), (0, 0), 1.5)
    frames = []
    for i in range(n):
        f = bg.copy()
        x = int(10 + step * i) % (w - 30)
        f[40:70, x : x + 30] = patch
        frames.append(f)
    return frames
